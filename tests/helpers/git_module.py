"""A package module as it was at an earlier commit, loaded from git beside the current one (benches
run the old kernel next to the new in one process)."""
from __future__ import annotations

import importlib.util
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def module_at(commit: str, relpath: str, name: str):
    """Import `relpath` (e.g. "coarse_grain/kernels.py") as of `commit` under the module name `name`.

    The source is written to a new temporary directory, so its numba kernels compile (and cache) there,
    apart from the current module's."""
    text = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{relpath}"],
                          capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / f"{name}.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
