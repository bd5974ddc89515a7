"""Fixtures shared by every test package (functions: tests/helpers)."""
import pytest

from tests.helpers.cli import run_cli


@pytest.fixture
def cli():
    return run_cli
