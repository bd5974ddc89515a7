"""Tests of the continuum models, solver, Floquet stability and verification."""
