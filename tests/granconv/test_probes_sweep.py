"""Sweep probes of issue 14: a sweep kills exactly its own leftovers (never another sweep's by path
prefix), and [options] never choose where a stage reads or writes. docs/reliability.md."""
from __future__ import annotations

import os
import subprocess
import time

import pytest

from compare.sweep.tasks import MARKER_ENV, SWEEP_DIR_ENV, SWEEP_RUN_ENV, kill_leftovers, kill_stale

from tests.helpers.cli import run_cli
from tests.helpers.sandbox import PatientSandbox, tiny


@pytest.fixture
def sb(tmp_path):
    return PatientSandbox(tmp_path)


def _sleeper(**env) -> subprocess.Popen:
    """A stand-in stage process tagged like the sweep tags its tasks."""
    return subprocess.Popen(["sleep", "60"], env={**os.environ, **env})


def _alive(p: subprocess.Popen) -> bool:
    time.sleep(0.2)
    return p.poll() is None


@pytest.fixture
def procs():
    started = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
        p.wait()


def test_leftovers_match_the_sweep_dir_exactly(tmp_path, procs):
    outer, inner = tmp_path / "outer", tmp_path / "outer" / "inner"
    other = _sleeper(**{SWEEP_DIR_ENV: str(inner), SWEEP_RUN_ENV: "a", MARKER_ENV: f"{inner}/c1::dem"})
    sibling = _sleeper(**{SWEEP_DIR_ENV: f"{outer}2", SWEEP_RUN_ENV: "x", MARKER_ENV: f"{outer}2/c1::dem"})
    mine_old = _sleeper(**{SWEEP_DIR_ENV: str(outer), SWEEP_RUN_ENV: "old", MARKER_ENV: f"{outer}/c1::dem"})
    mine_now = _sleeper(**{SWEEP_DIR_ENV: str(outer), SWEEP_RUN_ENV: "now", MARKER_ENV: f"{outer}/c2::dem"})
    procs += [other, sibling, mine_old, mine_now]
    killed = kill_leftovers({SWEEP_DIR_ENV: str(outer)}, {SWEEP_RUN_ENV: "now"})
    assert killed == [mine_old.pid]
    assert not _alive(mine_old) and _alive(other) and _alive(sibling) and _alive(mine_now)


def test_stage_marker_exact(tmp_path, procs):
    case = tmp_path / "outer" / "c1"
    longer = _sleeper(**{MARKER_ENV: f"{case}::dem_seed1"})
    deeper = _sleeper(**{MARKER_ENV: f"{case}/inner::dem"})
    same = _sleeper(**{MARKER_ENV: f"{case}::dem"})
    procs += [longer, deeper, same]
    assert kill_stale(f"{case}::dem") == [same.pid]
    assert _alive(longer) and _alive(deeper) and not _alive(same)


def test_sweep_spares_a_nested_sweeps_processes(sb, procs):
    """Issue 14 item 4 end to end: `granconv sweep B --out OUTER` while a sweep runs in OUTER/inner."""
    tiny(sb)
    outer = sb.run / "outer"
    inner = outer / "inner"
    inner.mkdir(parents=True)
    nested = _sleeper(**{SWEEP_DIR_ENV: str(inner), SWEEP_RUN_ENV: "1-1", MARKER_ENV: f"{inner}/case::dem"})
    killed_run = _sleeper(**{SWEEP_DIR_ENV: str(outer), SWEEP_RUN_ENV: "2-2", MARKER_ENV: f"{outer}/c::solve_A"})
    procs += [nested, killed_run]
    p = sb.file("b.toml", 'base = "tiny.toml"\nstages = ["solve_A"]\n')
    r = run_cli("sweep", p, "--out", outer, "--scheduler", "tcp://127.0.0.1:9",
                env={"DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "1s"}, timeout=900)
    assert r.returncode == 2 and "cannot connect" in r.stderr, r.stderr
    assert f"[{killed_run.pid}]" in r.stderr
    assert _alive(nested) and not _alive(killed_run)


@pytest.mark.parametrize("stage,words,frags", [
    ("report", '["--out=.."]', ("'--out=..'", "path")),
    ("report", '["--out", "x"]', ("'--out'", "file or directory")),
    ("report", '["--ou", "x"]', ("'--ou'", "file or directory")),     # argparse would take the abbreviation
    ("report", '["--docs", "x"]', ("'--docs'",)),
    ("dem", '["-o", "x"]', ("'-o'", "not an option")),
    ("cg", '["--out=fields2.h5"]', ("'--out'",)),
    ("solve_A", '["--fit", "fit_B.json"]', ("'--fit'",)),
    ("fit_A", '["--case=x.toml"]', ("'--case'",)),
    ("compare", '["x"]', ("not an option",)),
    ("stability_A", '["--out", "x"]', ("'--out'",)),
])
def test_options_never_choose_locations(sb, stage, words, frags):
    tiny(sb)
    p = sb.file("bad_sweep.toml", f'base = "tiny.toml"\n[options]\n{stage} = {words}\n')
    sb.check(["sweep", p, "--out", sb.run / "s"], f"options.{stage}", *frags)
    assert not (sb.run / "s").exists()


def test_options_that_choose_nothing_pass(sb):
    tiny(sb)
    p = sb.file("ok.toml", 'base = "tiny.toml"\n[options]\nfit_A = ["--nx", "8", "--free=T,R", "--boot", "10"]\n'
                           'dem = ["--np", "2"]\ncompare = ["--force"]\n')
    r = run_cli("sweep", p, "--dry-run", timeout=900)
    assert r.returncode == 0, r.stderr
