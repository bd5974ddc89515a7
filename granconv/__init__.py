"""granconv: shared core of the granular-convection workbench.

The four stage packages (dem_cases, coarse_grain, continuum, compare) import the
pieces they share from here, and only from here: the case schema (`case`), the
unit conversion (`units`), the field layout written by coarse-graining and the
solvers alike (`fields`), hashes, provenance and the one atomic writer (`artifacts`),
the stage lifecycle every stage runs through (`stage`), and the error type that
becomes a one-line message with exit status 2 (`errors`).
"""

import functools

__version__ = "0.1.0"


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """Package version plus the git commit when run from a checkout (recorded in every artifact)."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, timeout=5, check=False,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{__version__}+g{rev}" if rev else __version__
