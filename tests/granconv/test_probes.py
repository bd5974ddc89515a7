"""Probes beyond the bad-input catalogue (issue 14): each a fault that once gave a traceback, wrote
something, or was silently accepted. Same contract as tests/granconv/test_bad_inputs.py: exit 2,
one stderr line naming the field and the allowed range, no traceback, nothing outside the run
directory created, nothing that existed changed. The rules behind them: docs/reliability.md.
"""
from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

from granconv.case import load_case

from tests.helpers.cli import ROOT, run_cli
from tests.helpers.dem import ISSUE14_CASE
from tests.helpers.sandbox import DEFAULT, PatientSandbox, Sandbox, snapshot, tiny
from tests.helpers.sandbox import write_fields as _fields, write_run_dir as _run_dir

TINY = ISSUE14_CASE


@pytest.fixture
def sb(tmp_path):
    return PatientSandbox(tmp_path)


# ---------------------------------------------------------------- case values

def test_name_with_trailing_newline(sb):
    sb.check(["case", tiny(sb, replace=[('name = "tiny"', 'name = "abc\\n"')])], "name", "'abc\\n'")


def test_grain_cap_through_layers(sb):
    p = tiny(sb, replace=[("fill = {layers = 14}", "fill = {layers = 2000}"),
                          ("box = {width_mm = 20.0, height_mm = 30.0, gap_mm = 1.2}",
                           "box = {width_mm = 10000.0, height_mm = 10000.0, gap_mm = 10.0}")])
    sb.check(["case", p], "fill.layers", "2000000")


def test_description_control_character(sb):
    sb.check(["case", tiny(sb, extra='description = "bell \\u0007"\n')], "description", "printable")


def test_emoji_description_round_trips(sb):
    """An astral character (a surrogate pair in JSON) is written as itself: the sweep's case files read back."""
    from compare.sweep.engine import prepare
    from compare.sweep.file import load_sweep

    tiny(sb)
    p = sb.file("s.toml", 'base = "tiny.toml"\ndescription = "hot \U0001F525 sweep"\nstages = ["solve_A"]\n'
                          '[axes]\n"run.seed" = [1, 2]\n')
    sweep = load_sweep(p)
    for d, sc in zip(prepare(sweep, sb.run / "s"), sweep.cases):
        assert "\U0001F525" in load_case(d / "case.toml")["description"] == sc.case["description"]


# ---------------------------------------------------------------- sweep files and state

def test_axis_given_dotted_and_as_table(sb):
    tiny(sb)
    p = sb.file("bad_sweep.toml", 'base = "tiny.toml"\n[axes]\n"run.seed" = [1, 2]\n[axes.run]\nseed = [3, 4]\n')
    sb.check(["sweep", p, "--out", sb.run / "s"], "'run.seed'", "given twice")
    assert not (sb.run / "s").exists()


@pytest.mark.parametrize("state,frags", [
    ({"cases": {"a": 1}, "stages": ["dem"]}, ("cases.a", "1")),
    ({"cases": {"a": {"dem": "done"}}, "stages": ["dem"]}, ("cases.a.dem", "'done'")),
    ({"cases": {"a": {"dem": {"status": "done"}}}, "stages": ["dem"], "state": "running", "pid": "abc"},
     ("pid", "'abc'", "integer")),
    ({"cases": {"../x": {}}, "stages": ["dem"]}, ("case name", "'../x'")),
    ({"cases": {}, "stages": "dem"}, ("stages", "'dem'")),
])
def test_status_malformed_state(sb, state, frags):
    (sb.run / "sweep_state.json").write_text(json.dumps(state))
    sb.check(["sweep", "--status", sb.run], "sweep_state.json", *frags)


@pytest.mark.parametrize("address,frags", [
    ("tls://10.1.2.3:8786", ("tls://10.1.2.3:8786", "--tls-ca-file")),
    ("tcp://10.1.2.3:8786", ("10.1.2.3", "not a loopback", "--insecure-scheduler")),
    ("10.1.2.3:8786", ("10.1.2.3", "not a loopback")),
])
def test_scheduler_not_loopback_needs_tls(sb, address, frags):
    tiny(sb)
    p = sb.file("s.toml", 'base = "tiny.toml"\nstages = ["solve_A"]\n')
    sb.check(["sweep", p, "--out", sb.run / "s", "--scheduler", address], *frags)
    assert not (sb.run / "s").exists(), "checked before anything is written"


def test_scheduler_tls_files_missing(sb):
    tiny(sb)
    p = sb.file("s.toml", 'base = "tiny.toml"\nstages = ["solve_A"]\n')
    sb.check(["sweep", p, "--out", sb.run / "s", "--scheduler", "tls://10.1.2.3:8786", "--tls-ca-file", "ca.pem",
              "--tls-cert", "c.pem", "--tls-key", "k.pem"], "ca.pem", "not found")


def _fake_jobqueue(d: Path) -> dict:
    """An importable dask_jobqueue (the real one is optional) whose SLURMCluster refuses to start:
    the sweep gets as far as configuring a cluster and no further."""
    (d / "dask_jobqueue").mkdir(parents=True)
    (d / "dask_jobqueue" / "__init__.py").write_text(
        "class SLURMCluster:\n    def __init__(self, **kw):\n        raise ValueError(f'fake, given {sorted(kw)}')\n")
    return {"PYTHONPATH": os.pathsep.join([str(d), os.environ.get("PYTHONPATH", "")])}


def test_scheduler_slurm_needs_tls_or_opt_in(sb, tmp_path):
    """SLURM's scheduler listens on this host's interface for the compute nodes: the same rule as a
    non-loopback tcp:// address, checked before anything is written."""
    env = _fake_jobqueue(tmp_path / "fake")
    tiny(sb)
    p = sb.file("s.toml", 'base = "tiny.toml"\nstages = ["solve_A"]\n')
    sb.check(["sweep", p, "--out", sb.run / "s", "--scheduler", "slurm"], "slurm", "--tls-ca-file",
             "--insecure-scheduler", env=env)
    assert not (sb.run / "s").exists()
    sb.check(["sweep", p, "--out", sb.run / "s", "--scheduler", "slurm", "--tls-cert", "c.pem"], "TLS needs",
             "--tls-ca-file", "--tls-key", env=env)
    assert not (sb.run / "s").exists()


def test_scheduler_slurm_tls_reaches_the_cluster(tmp_path, monkeypatch):
    """With the three files, SLURMCluster gets dask's Security (scheduler, workers, client) over tls://;
    with --insecure-scheduler it gets none, after one warning line."""
    import importlib.machinery
    import types

    from compare.sweep import engine
    from compare.sweep.file import load_sweep
    from granconv.errors import InputError

    given = []

    class Fake:
        def __init__(self, **kw):
            given.append(kw)
            raise ValueError("fake")

    mod = types.ModuleType("dask_jobqueue")
    mod.SLURMCluster, mod.__spec__ = Fake, importlib.machinery.ModuleSpec("dask_jobqueue", None)
    monkeypatch.setitem(sys.modules, "dask_jobqueue", mod)
    tls = {}
    for k in ("ca_file", "cert", "key"):
        tls[k] = str(tmp_path / f"{k}.pem")
        Path(tls[k]).write_text("x")
    (tmp_path / "tiny.toml").write_text(TINY)
    (tmp_path / "s.toml").write_text('base = "tiny.toml"\nstages = ["solve_A"]\n')
    sweep = load_sweep(tmp_path / "s.toml")
    sec = engine.scheduler_security("slurm", tls)
    assert sec.require_encryption and sec.tls_worker_cert == tls["cert"] and sec.tls_scheduler_key == tls["key"]
    with pytest.raises(InputError, match="cannot configure SLURMCluster"):
        engine.open_client("slurm", 1, sweep, tmp_path, sec)
    assert given[-1]["security"] is sec and given[-1]["protocol"] == "tls://"
    assert engine.scheduler_security("slurm", {}, insecure=True) is None
    with pytest.raises(InputError):
        engine.open_client("slurm", 1, sweep, tmp_path, None)
    assert "security" not in given[-1] and "protocol" not in given[-1]


# ---------------------------------------------------------------- flags with a range

def test_solve_nz_upper_bound(sb):
    sb.check(["solve", "A", tiny(sb), "--out", sb.run, "--nz", "1000000000"], "--nz", "[1, 4096]")


@pytest.mark.parametrize("args,frags", [
    (["cg", "x.h5", "--out", "f.h5", "--nx", "100000"], ("--nx", "4096")),
    (["cg", "x.h5", "--out", "f.h5", "--width-d", "nan"], ("--width-d", "nan", "(0, 50]")),
    (["dem", "x.toml", "--out", "d", "--np", "100000"], ("--np", "[1, 256]")),
    (["stability", "A", "--nz", "99999999"], ("--nz", "4096")),
    (["stability", "A", "--T", "-1"], ("--T", "(0, 1e+06]")),
    (["fit", "A", "f.h5", "--case", "c.toml", "--out", "x.json", "--boot", "-5"], ("--boot",)),
])
def test_numeric_flags_bounded(sb, args, frags):
    sb.check(args, *frags)


def test_every_numeric_flag_has_a_range():
    """The rule behind the --nz probe, for every subcommand: no flag is a bare int or float."""
    import argparse

    from granconv import cli

    os.environ["GRANCONV_ALL_ARGS"] = "1"
    try:
        parser = cli.build_parser()
    finally:
        del os.environ["GRANCONV_ALL_ARGS"]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    bare = [f"{name} {'/'.join(a.option_strings)}" for name, sp in sub.choices.items()
            for a in sp._actions if a.type in (int, float)]
    assert not bare, f"numeric flags without a range: {bare}"


def test_validation_patterns_full_match():
    """The rule behind the name probe: a validation pattern is never used with .match ('$' accepts a final newline)."""
    offenders = []
    for pkg in ("granconv", "dem_cases", "coarse_grain", "continuum", "compare"):
        for path in (ROOT / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Attribute) and node.attr == "match" and isinstance(node.value, ast.Name) \
                        and re.fullmatch(r"[A-Z_]+_RE|SEED_STAGE|_NAME", node.value.id):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders


# ---------------------------------------------------------------- solver extremes

def test_solve_b_tiny_tau(sb):
    sb.check(["solve", "B", tiny(sb, extra="model_b = {tau = 1e-9}\n"), "--out", sb.run], "model B", "tau = 1e-09",
             "allowed")
    assert not list(sb.run.glob("solution_*"))


def test_solve_a_subnormal_T(sb):
    sb.check(["solve", "A", tiny(sb, replace=[("T = 10.0", "T = 5e-324")]), "--out", sb.run], "model A", "T = ",
             "allowed")


def test_solve_fit_json_tiny_T(sb):
    fit = sb.file("fit_A.json", json.dumps({"model": "A", "best": {"T": {"value": 1e-300}, "R": {"value": 0.5}},
                                            "best_method": "equation", "methods": {"equation": {"converged": True}}}))
    sb.check(["solve", "A", tiny(sb), "--out", sb.run, "--fit", fit], "T = 1e-300", "allowed")


# ---------------------------------------------------------------- artifacts read

def test_fields_grid_without_width(sb):
    f = sb.inp / "fields.h5"
    _fields(f, load_case(DEFAULT))
    with h5py.File(f, "a") as h:
        del h["grid"].attrs["width"]
    sb.check(["fit", "A", f, "--case", DEFAULT, "--out", sb.run / "fit_A.json"], "fields.h5", "'width'",
             allowed=sb.run)


def test_fit_free_twice(sb):
    f = sb.inp / "fields.h5"
    _fields(f, load_case(DEFAULT))
    sb.check(["fit", "A", f, "--case", DEFAULT, "--free", "T,T", "--out", sb.run / "fit_A.json"], "--free", "T",
             "once", allowed=sb.run)


def test_compare_all_nan_fields(sb):
    d = _run_dir(sb)
    with h5py.File(d / "fields.h5", "a") as h:
        for v in ("rho", "jx", "jz"):
            h["cycle_mean"][v][...] = np.nan
    sb.check(["compare", d], "fields.h5", "cycle_mean/rho", "no finite value", allowed=sb.run)
    assert not (d / "compare.json").exists()


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """A synthetic case directory that `granconv compare` accepted (for the report probes)."""
    sb = Sandbox(tmp_path_factory.mktemp("compared"))
    d = _run_dir(sb)
    r = run_cli("compare", d, timeout=900)
    assert r.returncode == 0, r.stderr
    return d


def _copy(compared, sb) -> Path:
    d = sb.run / "case1"
    shutil.rmtree(d, ignore_errors=True)
    shutil.copytree(compared, d)
    return d


def test_report_unknown_roll_sense(sb, compared):
    d = _copy(compared, sb)
    cj = d / "compare.json"
    rec = json.loads(cj.read_text())
    rec["rolls"]["A"]["rolls"] = [{"sense": "sideways", "x": 1.0, "z": 1.0}]
    cj.write_text(json.dumps(rec))
    sb.check(["report", d, "--out", sb.run / "report"], "compare.json", "'sideways'", "'ccw', 'cw'", allowed=sb.run)


def test_report_out_is_a_file(sb, compared):
    d = _copy(compared, sb)
    sb.check(["report", d, "--out", sb.run / "earlier.txt"], "earlier.txt", allowed=sb.run)


def test_dem_out_is_a_file(sb):
    sb.check(["dem", tiny(sb), "--out", sb.run / "earlier.txt"], "earlier.txt", "not a directory")


@pytest.fixture
def read_only(sb, compared):
    """A case directory on a file system that refuses writes (a read-only tmpfs as root, chmod otherwise)."""
    d = _copy(compared, sb)
    if os.geteuid() != 0:
        for p in [d, *d.rglob("*")]:
            p.chmod(p.stat().st_mode & ~0o222)
        yield d
        for p in [d, *d.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o200)
        return
    mnt = sb.root / "ro"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        shutil.copytree(d, mnt / "case1")
        subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True, capture_output=True)
        yield mnt / "case1"
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_compare_force_read_only(sb, read_only):
    before = snapshot(read_only)
    sb.check(["compare", read_only, "--force"], str(read_only), "read-only", allowed=sb.root / "ro")
    assert snapshot(read_only) == before


def test_dem_read_only(sb, read_only):
    sb.check(["dem", read_only / "case.toml", "--out", read_only], str(read_only), "read-only",
             allowed=sb.root / "ro", status_prefix="granconv")


# ---------------------------------------------------------------- one line, whatever fails

def test_liggghts_failure_one_line_naming_log(sb, tmp_path):
    fake = tmp_path / "liggghts"
    fake.write_text("#!/bin/sh\nwhile [ $# -gt 0 ]; do [ \"$1\" = -log ] && log=$2; shift; done\n"
                    "printf 'LIGGGHTS (fake)\\nline one\\nERROR: Something exploded (fix_x.cpp:12)\\n"
                    "Last command: run 1000\\n' > \"$log\"\necho 'ERROR: Something exploded' \nexit 1\n")
    fake.chmod(0o755)
    p = sb.run / "out"
    r = run_cli("dem", tiny(sb), "--out", p, "--quiet", env={"GRANCONV_LIGGGHTS": str(fake)}, timeout=900)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("granconv dem:")]
    assert r.returncode == 3 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "Something exploded" in lines[0] and str(p / "dem" / "log.liggghts") in lines[0]
    assert not (p / "particles.h5").exists()


class _Mod:
    """A stand-in subcommand module: warns like numpy, then does what it is told."""

    def __init__(self, fail):
        self.fail = fail

    def main(self, args):
        with np.errstate(all="warn"):
            np.log(np.zeros(3))
            np.log(np.zeros(3))
        warnings.warn("overflow encountered in exp", RuntimeWarning)
        if self.fail:
            raise self.fail
        return 0


@pytest.mark.parametrize("fail,code,head", [
    (None, 0, None),
    ("input", 2, "granconv: error: T = 0"),
    ("blowup", 3, "granconv: solver stopped: nan at step 3"),
    (PermissionError(13, "Permission denied", "/x/y.h5"), 2, "granconv: error: /x/y.h5: permission denied"),
    (MemoryError(), 2, "granconv: error: out of memory"),
    (RuntimeError("bug\nmore"), 1, "granconv: internal error: RuntimeError: bug"),
])
def test_cli_one_line_and_held_warnings(capsys, fail, code, head):
    """Numerical warnings never precede the error line; on success each is shown once, as one line."""
    from argparse import Namespace

    from granconv import cli
    from granconv.errors import InputError, SolverBlowUp

    exc = {"input": InputError("T = 0 is invalid\n  detail"), "blowup": SolverBlowUp("nan at step 3\nmore")}.get(fail, fail)
    with warnings.catch_warnings(record=True) as held:
        warnings.simplefilter("default")
        got = cli._guarded(lambda m: _Mod(exc), Namespace(_module="x"))
    if got == 0:
        cli._show_warnings(held)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert got == code
    if head is None:
        assert len(err) == 2 and all(ln.startswith("granconv: warning: RuntimeWarning") for ln in err), err
    else:
        assert len(err) == 1 and err[0].startswith(head), err


def test_cli_drops_warnings_on_failure_end_to_end(sb):
    """The real entry point: a stage that fails after numpy warned prints exactly its one line."""
    helper = sb.inp / "warnmod.py"
    helper.write_text("import numpy as np\nfrom granconv.errors import InputError\n"
                      "def add_arguments(p):\n    pass\n"
                      "def main(args):\n    np.log(np.zeros(2))\n    np.exp(np.array([1e4]))\n"
                      "    raise InputError('continuum.T = 1e-300 is invalid; allowed: a number in (0, 1e+06]')\n")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from granconv import cli; "
            "cli.SUBCOMMANDS.append(('warnprobe', 'warnmod', 'probe')); sys.argv = ['granconv', 'warnprobe']; "
            "sys.exit(cli.main())")
    r = subprocess.run([sys.executable, "-c", code, str(sb.inp)], capture_output=True, text=True, cwd=sb.cwd,
                       timeout=900)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "continuum.T" in lines[0], r.stderr
