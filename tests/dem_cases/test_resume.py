"""Resume is identical (issue 14, item 1): a DEM run killed with SIGKILL at random points and rerun
each time gives a particles.h5 whose every dataset is bit-identical to an uninterrupted run's.

The run proceeds in restart-bounded segments, each a fresh LIGGGHTS (dem_cases.stage.segments), so
both paths cross the same restarts. Kill points: a random step of the run (the kill comes once
the live LIGGGHTS log has passed it), between segments, and during the ingest.
"""
from __future__ import annotations

import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.helpers.cli import ROOT, run_cli
from tests.helpers.dem import ISSUE14_CASE

pytestmark = pytest.mark.skipif(shutil.which("liggghts") is None, reason="LIGGGHTS not installed")

# the issue's case (284 grains, 6 cycles: 7 segments) and a smaller one for the default suite (4 segments)
ISSUE_CASE = ISSUE14_CASE
SMALL_CASE = ISSUE_CASE.replace("layers = 14", "layers = 6").replace("cycles = 6,", "cycles = 3,") \
    .replace("settle_time_s = 0.1", "settle_time_s = 0.02")
IGNORED_ATTRS = {"code_version", "dem_wall_time_s"}  # wall time, and the code's own version string


def datasets(path: Path) -> dict:
    """Every dataset (bytes and shape) and every root attribute but the wall time of a particles.h5."""
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, (obj.shape, obj[()].tobytes()))
                     if isinstance(obj, h5py.Dataset) else None)
        out["attrs"] = {k: str(v) for k, v in f.attrs.items() if k not in IGNORED_ATTRS}
    return out


def _live_step(dem: Path) -> int:
    """The newest thermo step in the running segment's log (0 if none yet)."""
    from dem_cases.runner import _THERMO

    try:
        lines = (dem / "log.liggghts").read_text(errors="replace").splitlines()[-40:]
    except OSError:
        return 0
    steps = [int(m.group(1)) for m in map(_THERMO.match, lines) if m]
    return max(steps, default=0)


def _segments_done(dem: Path) -> int:
    return len(list(dem.glob("log.*-*.liggghts")))


def run_killed(case: Path, out: Path, when) -> bool:
    """Start `granconv dem`; SIGKILL it once `when(dem)` holds. False if the run ended first."""
    proc = subprocess.Popen([sys.executable, "-m", "granconv.cli", "dem", str(case), "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    while proc.poll() is None:
        if when(out / "dem"):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            time.sleep(0.5)  # LIGGGHTS dies with its parent (PR_SET_PDEATHSIG)
            return True
        time.sleep(0.05)
    assert proc.returncode == 0
    return False


def kill_points(n: int, total_steps: int, n_segments: int, rng: random.Random) -> list:
    """n kill conditions, in run order: random steps of the run, plus (n >= 2) a segment boundary
    and (n >= 3) the ingest after LIGGGHTS finished."""
    n_steps = max(1, n - 2) if n >= 3 else max(1, n - 1)
    pts = [(lambda dem, s=s: _live_step(dem) >= s) for s in sorted(rng.sample(range(1, total_steps), n_steps))]
    if n >= 2:
        k = rng.randrange(1, n_segments)
        pts.insert(rng.randrange(len(pts) + 1), lambda dem, k=k: _segments_done(dem) >= k)
    if n >= 3:
        pts.append(lambda dem: (dem / "run.json").is_file() and '"liggghts_done"' in (dem / "run.json").read_text())
    return pts


def check_resume_identical(tmp_path: Path, text: str, n_kills: int, seed: int) -> None:
    from dem_cases.params import plan
    from dem_cases.stage import segments
    from granconv.case import load_case

    case = tmp_path / "case.toml"
    case.write_text(text)
    ref = tmp_path / "uninterrupted"  # runs beside the killed attempts: the same CPU, less wall time
    ref_run = subprocess.Popen([sys.executable, "-m", "granconv.cli", "dem", str(case), "--out", str(ref), "--quiet"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    p = plan(load_case(case))
    out = tmp_path / "killed"
    kills = 0
    for when in kill_points(n_kills, p.pre_steps + p.vib_steps, len(segments(p)), random.Random(seed)):
        kills += run_killed(case, out, when)
        assert not (out / "particles.h5").exists()
    r = run_cli("dem", case, "--out", out, "--quiet", timeout=900)
    assert r.returncode == 0, r.stderr
    assert ref_run.wait(timeout=900) == 0, ref_run.stderr.read()
    print(f"{kills} kills")
    assert kills >= n_kills - (n_kills >= 3), f"only {kills} of {n_kills} kill points were reached"  # the ingest may be too quick
    a, b = datasets(ref / "particles.h5"), datasets(out / "particles.h5")
    assert a.keys() == b.keys()
    differ = [k for k in a if a[k] != b[k]]
    assert not differ, f"after {kills} kills these differ from the uninterrupted run: {differ}"
    with h5py.File(out / "particles.h5") as f:
        steps = f["particles/all/position/step"][:]
        assert len(set(np.diff(steps).tolist())) == 1  # every frame exactly once


def test_resume_after_two_kills_is_identical(tmp_path):
    check_resume_identical(tmp_path, SMALL_CASE, n_kills=2, seed=14)


@pytest.mark.slow
def test_resume_after_ten_random_kills_is_identical(tmp_path):
    check_resume_identical(tmp_path, ISSUE_CASE, n_kills=12, seed=2026)
