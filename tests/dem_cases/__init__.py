"""Tests of the DEM stage (LIGGGHTS)."""
