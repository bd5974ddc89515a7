"""Run the CLI as a user would (in a subprocess) or in this process, check its one-line errors; repository paths."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "dem_cases" / "examples"


def run_cli(*args, cwd=None, env=None, timeout=600):
    """Run `granconv ARGS` in a subprocess; returns CompletedProcess with text output."""
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "granconv.cli", *map(str, args)], cwd=cwd,
                          env=e, capture_output=True, text=True, timeout=timeout)


def assert_one_line_error(proc, *fragments):
    """Bad input: exit 2, exactly one non-empty stderr line, no traceback, naming each fragment."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for frag in fragments:
        assert frag in lines[0], (frag, lines[0])


def run_cli_here(*args, env=None) -> subprocess.CompletedProcess:
    """`granconv ARGS` in this process (the same `granconv.cli.main`, no interpreter start-up): for
    tests that need a stage's result, not the process contract (exit status and stderr of a fresh
    interpreter: `run_cli`). `env` is set for the call and restored after it."""
    import contextlib
    import io

    from granconv.cli import main

    out, err = io.StringIO(), io.StringIO()
    saved = {k: os.environ.get(k) for k in (env or {})}
    argv0 = sys.argv
    try:
        os.environ.update({k: str(v) for k, v in (env or {}).items()})
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as e:  # argparse: --help, or a bad option (one line, exit 2)
                code = e.code if isinstance(e.code, int) else 1
    finally:
        sys.argv = argv0
        for k, v in saved.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
    return subprocess.CompletedProcess(["granconv", *map(str, args)], code, out.getvalue(), err.getvalue())
