"""A killed sweep, rerun, gives exactly the uninterrupted sweep's artifacts (issue 14, item 1).

A tiny sweep of every stage a sweep runs (dem, cg, fit A and B, solve A and B at the fitted
parameters, compare, report) runs once uninterrupted. Then, in the same directory path (the
reference is moved aside first, so recorded paths agree), it is started again and again, each
attempt SIGKILLed as a whole process group at the next random kill point, until one attempt runs to
completion. Every artifact must then equal the reference's (tests/helpers/identical.py: HDF5 by
content, JSON by value, everything else byte for byte; the few clock readings it ignores are listed
there). Kill points: a random moment of each stage in turn, measured from when the stage's task
started (its `.sweep/STAGE.started` marker) or, for the DEM, from the live LIGGGHTS step; where each
kill landed is printed (the stages running at that moment).

Both slow (`make validate`): 2 kill points on a smaller bed and grids (about 100 s of CPU for the
uninterrupted sweep alone, too dear for the default suite), and the issue's tiny case with 12 kill
points over all stages. The sweep's kill-and-resume machinery at default-suite cost:
tests/compare/test_sweep_engine.py (stand-in stages).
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

import pytest

from tests.helpers.cli import ROOT
from tests.helpers.dem import ISSUE14_CASE
from tests.helpers.identical import differences, frozen_code
from tests.helpers.sweep import tagged_pids

pytestmark = pytest.mark.skipif(shutil.which("liggghts") is None, reason="LIGGGHTS not installed")

STAGES = ["dem", "cg", "fit_A", "fit_B", "solve_A", "solve_B", "compare"]
# the forward fit, its bootstrap and solves run to convergence are the dearest part of a sweep: a
# small budget, the same for both runs
OPTIONS = """[options]
fit_A = ["--max-solves", "4", "--boot", "20"]
fit_B = ["--max-solves", "4", "--boot", "20"]
solve_A = ["--converge", "off"]
solve_B = ["--converge", "off"]
"""
SMALL = (ISSUE14_CASE.replace("layers = 14", "layers = 6").replace("cycles = 6,", "cycles = 3,")
         .replace("settle_time_s = 0.1", "settle_time_s = 0.02").replace("nx = 28, nz = 40", "nx = 14, nz = 20"))
ONE_THREAD = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}


def write_sweep(d: Path, case: str) -> Path:
    (d / "tiny.toml").write_text(case)
    p = d / "sweep.toml"
    p.write_text(f'name = "kill"\nbase = "tiny.toml"\nstages = {json.dumps(STAGES)}\nreport = true\n{OPTIONS}')
    return p


def sweep_cmd(sweep: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "granconv.cli", "sweep", str(sweep), "--out", str(out), "--workers", "2"]


def running(out: Path) -> list[str]:
    """The stages whose task is running now (their .started markers; the report's is in OUT/.sweep)."""
    for _ in range(5):  # a directory may vanish between listing and looking (a case's scratch, dask's)
        try:
            found = [*out.glob(".sweep/*.started"), *out.glob("*/.sweep/*.started")]
            return sorted(p.name.removesuffix(".started") for p in found)
        except FileNotFoundError:
            continue
    return []


def _dem_step(out: Path) -> int:
    from dem_cases.runner import _THERMO

    steps = [0]  # the DEM works in CASE_DIR/dem/ on a resume, else in a hidden CASE_DIR/.dem.<hash12>.work/
    for log in [*out.glob("*/dem/log.liggghts"), *out.glob("*/.dem.*.work/log.liggghts")]:
        try:
            lines = log.read_text(errors="replace").splitlines()[-40:]
        except OSError:
            continue
        steps += [int(m.group(1)) for m in map(_THERMO.match, lines) if m]
    return max(steps)


def kill_points(n: int, total_steps: int, rng: random.Random) -> list[tuple[str, object]]:
    """n kill points in run order, spread over the stages: DEM points at random steps, each other stage
    (report included) a random delay after its task started; every stage once when n >= 9 (the DEM
    twice), the rest in random stages."""
    order = ["dem", *ORDER]
    extra = [rng.choice(order) for _ in range(n - len(order))]  # n > 9: more points in random stages
    picks = sorted(order + extra if n >= len(order) else rng.sample(order, n), key=order.index)
    dem_steps = iter(sorted(rng.sample(range(1, total_steps), picks.count("dem"))))
    return [(s, next(dem_steps) if s == "dem" else rng.uniform(0.0, 3.0)) for s in picks]


ORDER = ["dem", "cg", "fit_A", "fit_B", "solve_A", "solve_B", "compare", "report"]


def _reached(out: Path, stage: str, arg, since: dict) -> bool:
    """The kill point: the DEM past step `arg`; another stage `arg` s after it (or a stage after it in
    the chain: a quick one may come and go between two looks) was first seen running."""
    if stage == "dem":
        return _dem_step(out) >= arg
    if any(ORDER.index(s) >= ORDER.index(stage) for s in running(out) if s in ORDER):
        since.setdefault(stage, time.monotonic())
    return stage in since and time.monotonic() - since[stage] >= arg


def run_killed(cmd: list[str], out: Path, stage: str, arg, env: dict, timeout: float) -> list[str] | None:
    """Start the sweep; SIGKILL its whole process group at the kill point. The stages that were running
    when it was killed, or None if it finished first."""
    with open(out.parent / "attempts.log", "ab") as log:  # each attempt's own lines, for a failure's reason
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env, cwd=ROOT)
    since, t0 = {}, time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        if _reached(out, stage, arg, since):
            at = running(out)
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            for _ in range(200):  # stage processes and LIGGGHTS die with their parents
                if not tagged_pids(out):
                    break
                time.sleep(0.1)
            assert not tagged_pids(out), "stage processes outlived the killed sweep"
            return at or ["(between tasks)"]
        time.sleep(0.05)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError(f"the sweep neither reached kill point {stage} {arg} nor ended in {timeout} s")
    assert proc.returncode == 0, (out.parent / "attempts.log").read_text()[-3000:]
    return None


def _children_cpu() -> float:
    """CPU seconds (user + system) of every waited-for child process so far: the sweeps and all they started."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def check_killed_sweep_identical(tmp_path: Path, case: str, n_kills: int, seed: int, timeout: float) -> None:
    from dem_cases.params import plan
    from granconv.case import load_case

    sweep = write_sweep(tmp_path, case)
    cpu0 = _children_cpu()
    env = {**os.environ, **ONE_THREAD, **frozen_code(tmp_path / "code")}
    out, ref = tmp_path / "run", tmp_path / "reference"
    r = subprocess.run(sweep_cmd(sweep, out), env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout + r.stderr
    out.rename(ref)
    cpu_ref = _children_cpu() - cpu0
    p = plan(load_case(tmp_path / "tiny.toml"))
    landed = []
    for stage, arg in kill_points(n_kills, p.pre_steps + p.vib_steps, random.Random(seed)):
        at = run_killed(sweep_cmd(sweep, out), out, stage, arg, env, timeout)
        if at is not None:
            landed.append((stage, round(arg, 2), at))
    r = subprocess.run(sweep_cmd(sweep, out), env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout + r.stderr
    cpu = _children_cpu() - cpu0 - cpu_ref
    print(f"CPU: uninterrupted sweep {cpu_ref:.1f} s, {len(landed)} killed attempts and the final run {cpu:.1f} s "
          f"(ratio {cpu / cpu_ref:.2f}); load average {os.getloadavg()[0]:.1f}")
    print(f"{len(landed)} kills (kill point → stages running then):", *landed, sep="\n  ")
    assert len(landed) == n_kills, f"only {len(landed)} of {n_kills} kill points were reached: {landed}"
    diff = differences(ref, out)
    assert not diff, f"after {len(landed)} kills these differ from the uninterrupted sweep: {diff}"


@pytest.mark.slow  # a real sweep costs about 100 s of CPU before any kill (measured: docs/reliability.md)
def test_sweep_killed_twice_is_identical(tmp_path):
    check_killed_sweep_identical(tmp_path, SMALL, n_kills=2, seed=14, timeout=1800)


@pytest.mark.slow
def test_sweep_killed_at_twelve_points_is_identical(tmp_path):
    check_killed_sweep_identical(tmp_path, ISSUE14_CASE, n_kills=12, seed=2026, timeout=3600)
