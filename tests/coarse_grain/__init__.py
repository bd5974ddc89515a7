"""Tests of the coarse-graining stage."""
