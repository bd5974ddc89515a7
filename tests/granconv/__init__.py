"""Tests of the shared core and every CLI's bad-input handling."""
