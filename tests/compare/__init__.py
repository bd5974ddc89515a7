"""Tests of fit, comparison, report, campaign and sweeps."""
