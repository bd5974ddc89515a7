"""The sweep on the real stages, killed with SIGKILL mid-stage and resumed.

Default suite: the cheapest real stage (model A on a tiny continuum box) through a real
LocalCluster, killed while the solver runs; the resumed result equals a direct run of the
stage. Slow (`make validate`): the whole chain with a tiny LIGGGHTS bed, killed twice at
random moments, equal to an uninterrupted sweep. Each is skipped until its stages land.
"""
from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from tests.helpers.cli import ROOT, run_cli
from tests.helpers.sweep import h5_numbers, tagged_pids

TINY = """
name = "tiny"
[drive]
gamma = 2.0
frequency_hz = 5.0     # one paper length unit = 9.9 mm: the 20 mm box is 2 x 2 units
[box]
width_mm = 20.0
height_mm = 20.0
gap_mm = 1.2
[grains]
diameter_mm = 1.0
[fill]
n_grains = 300         # settled bed about 15 mm: a few dense rows of CG cells
[run]
settle_time_s = 0.05
cycles = 6
transient_cycles = 1
phases_per_cycle = 8
[cg]
nx = 8
nz = 8
[continuum]
nx = 8
nz = 8
cycles = 3
average_cycles = 1
phase_bins = 8
"""


@pytest.fixture
def frozen_code(tmp_path):
    """A snapshot of the packages, first on PYTHONPATH for every process of the test: the tree is
    edited while tests run, and a reference computed by other code is not a reference. The numba
    disk caches are copied with the sources (copytree keeps mtimes, and numba serves a cached kernel
    only while its source file's mtime and size match), so the snapshot loads the kernels the tree
    compiled from the same source instead of compiling them all again."""
    snap = tmp_path / "code"
    for pkg in ("granconv", "dem_cases", "coarse_grain", "continuum", "compare"):
        if (ROOT / pkg).is_dir():
            shutil.copytree(ROOT / pkg, snap / pkg, ignore=shutil.ignore_patterns("*.pyc"))
    return {"PYTHONPATH": str(snap)}


def json_numbers(p: Path):
    """A JSON result without its wall-clock entries and code version (they differ between any two runs)."""
    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items()
                    if k != "code_version" and not any(w in k.lower() for w in ("wall", "time_s", "seconds", "elapsed", "created", "timestamp"))}
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o
    return strip(json.loads(p.read_text()))


def write_sweep(tmp: Path, stages: list[str], extra: str = "") -> Path:
    (tmp / "tiny.toml").write_text(TINY)
    p = tmp / "sweep.toml"
    p.write_text(f'name = "real"\nbase = "tiny.toml"\nstages = {json.dumps(stages)}\nreport = false\n{extra}')
    return p


def kill_when_started(cmd, out: Path, stage: str, delay: float, timeout: float = 240, env=None) -> bool:
    """Start the sweep, SIGKILL it `delay` s after `stage` started somewhere; False if it finished first."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                            env={**os.environ, **(env or {})})
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            return False
        if list(out.glob(f"*/.sweep/{stage}.started")):
            break
        time.sleep(0.05)
    time.sleep(delay)
    if proc.poll() is not None:
        return False
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    for _ in range(100):
        if not tagged_pids(out):
            break
        time.sleep(0.1)
    assert not tagged_pids(out), "stage processes outlived the killed sweep"
    return True


def test_real_solver_killed_mid_run_resumes_to_the_same_numbers(tmp_path, frozen_code):
    sweep = write_sweep(tmp_path, ["solve_A"])
    out = tmp_path / "out"
    names = [ln.split()[0] for ln in run_cli("sweep", sweep, "--dry-run").stdout.splitlines()[:-1]]
    assert len(names) == 1
    cmd = [sys.executable, "-m", "granconv.cli", "sweep", str(sweep), "--out", str(out), "--workers", "1"]
    killed = kill_when_started(cmd, out, "solve_A", delay=random.Random(3).uniform(0.5, 2.0), env=frozen_code)
    sol = out / names[0] / "solution_A.h5"
    if killed and sol.exists():  # whatever is visible is complete
        assert "input_hash" in h5py.File(sol, "r").attrs
    p = run_cli("sweep", sweep, "--out", out, "--workers", 1, timeout=400, env=frozen_code)
    assert p.returncode == 0, p.stdout + p.stderr
    # reference: the stage run directly (as the sweep runs it: on the grid its parameters need), no kill
    ref = tmp_path / "ref"
    r = run_cli("solve", "A", out / names[0] / "case.toml", "--out", ref, "--grid", "auto", timeout=400,
                env={**frozen_code, **{v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                                        "NUMBA_NUM_THREADS")}})
    assert r.returncode == 0, r.stderr
    assert h5_numbers(sol) == h5_numbers(ref / "solution_A.h5")


@pytest.mark.slow
def test_real_chain_sigkilled_twice_equals_uninterrupted(tmp_path, frozen_code):
    stages = ["dem", "cg", "solve_A", "solve_B", "fit_A", "fit_B", "compare"]
    sweep = write_sweep(tmp_path, stages, '[axes]\n"run.seed" = [1, 2]\n')
    ref, out = tmp_path / "ref", tmp_path / "killed"
    p = run_cli("sweep", sweep, "--out", ref, "--workers", 2, timeout=3000, env=frozen_code)
    assert p.returncode == 0, p.stdout + p.stderr
    rnd = random.Random(11)
    cmd = [sys.executable, "-m", "granconv.cli", "sweep", str(sweep), "--out", str(out), "--workers", "2"]
    kill_when_started(cmd, out, "dem", delay=rnd.uniform(1.0, 5.0), timeout=600, env=frozen_code)
    kill_when_started(cmd, out, "cg", delay=rnd.uniform(0.0, 1.0), timeout=1200, env=frozen_code)
    p = run_cli("sweep", sweep, "--out", out, "--workers", 2, timeout=3000, env=frozen_code)
    assert p.returncode == 0, p.stdout + p.stderr
    for cdir in sorted(d for d in ref.iterdir() if (d / "case.toml").is_file()):
        for a in ("particles.h5", "fields.h5", "solution_A.h5", "solution_B.h5"):
            assert h5_numbers(out / cdir.name / a) == h5_numbers(cdir / a), a
        for a in ("fit_A.json", "fit_B.json", "compare.json"):
            assert json_numbers(out / cdir.name / a) == json_numbers(cdir / a), a
