"""The sweep engine on a real Dask LocalCluster (loopback), with SIGKILL at arbitrary points.

Most tests drive the engine with a stand-in stage program (`STANDIN` below, run through
the documented hook GRANCONV_SWEEP_CLI) that follows the stage contract exactly: reads its
inputs with `open_artifact` (refusing partial files), prints its would-be input hash on
`--input-hash`, skips when up to date, writes atomically with that hash in its record, and computes deterministic numbers from the case seed
and its inputs, slowly, in chunks, so that a kill lands mid-stage and mid-write. That
isolates what the engine guarantees from the cost and the progress of the real stages
(tests/compare/test_sweep_real.py runs the real ones). The sweeps whose subject is not the
cluster's start-up run on one shared cluster (`--scheduler ADDRESS`, the `cluster` fixture);
the kill tests and the lock test start their own, as `granconv sweep` does by default.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.helpers.cli import ROOT, run_cli
from tests.helpers.sweep import h5_numbers, tagged_pids

STANDIN = r'''
"""Stand-in for `granconv STAGE ...`: the stage contract, cheap and deterministic."""
import json, os, sys, time
from pathlib import Path
import numpy as np
from granconv.artifacts import atomic_h5, config_hash, open_artifact, set_aside, stored_hash, up_to_date, write_json_atomic, atomic_path
from granconv.errors import InputError
import tomllib

def load_case(path):
    """The case file as written by the sweep (complete): read as TOML, not validated, so that a stage
    costs an interpreter with numpy and h5py (granconv.case loads every model, numba included)."""
    with open(path, "rb") as f:
        return tomllib.load(f)

case_config = dict


def setting(name, default):
    """A knob of the stand-in: OUT/../standin.json (a test on the shared cluster, whose workers'
    environment it cannot change), else the environment, else the default."""
    p = Path(os.environ.get("GRANCONV_SWEEP_DIR", "/nonexistent")).parent / "standin.json"
    if p.is_file():
        knobs = json.loads(p.read_text())
        if name in knobs:
            return knobs[name]
    return os.environ.get(name, default)

SLEEP = float(setting("STANDIN_SLEEP", "0.4"))
CG_VERSION = int(setting("STANDIN_CG_VERSION", "1"))  # the stage's code version: part of its hash

def slow_write(f, name, data):
    d = f.create_dataset(name, shape=data.shape, dtype=data.dtype)
    for i in range(4):  # written in chunks, with time in between: a kill lands mid-write
        sl = slice(i * len(data) // 4, (i + 1) * len(data) // 4)
        d[sl] = data[sl]
        f.flush()
        time.sleep(SLEEP / 4)

def h5_out(path, h, case, stage, data):
    if up_to_date(path, h):
        print(f"{path} up to date", file=sys.stderr); return
    if Path(path).exists():
        set_aside(path)
    with atomic_h5(path, input_hash=h, case=case_config(case), stage=stage) as f:
        slow_write(f, "value", data)

def read(path, what):
    with open_artifact(path, what) as f:
        return f.attrs["input_hash"], f["value"][()]

def ask(a, h):
    """`--input-hash`: print the hash the output would carry and run nothing (the stage contract)."""
    if "--input-hash" in a:
        print(h)
        return True
    return False

def main(a):
    stage = a[0]
    if stage in setting("STANDIN_UNAVAILABLE", "").split(","):
        print(f"granconv: error: stage {stage!r} is not available in this build", file=sys.stderr); return 2
    if stage == "dem":
        case = load_case(a[1]); out = Path(a[a.index("--out") + 1])
        h = config_hash("dem", case_config(case))
        if ask(a, h): return 0
        rng = np.random.default_rng(case["run"]["seed"])
        time.sleep(SLEEP)
        h5_out(out / "particles.h5", h, case, "dem", rng.normal(size=4000) * case["drive"]["gamma"])
    elif stage == "cg":
        hin, v = read(a[1], "particles")
        case = load_case(Path(a[1]).parent / "case.toml")
        h = config_hash("cg", CG_VERSION, hin)
        if ask(a, h): return 0
        crash = Path(a[1]).parent / "crash_once"
        if crash.exists():  # a transient crash: Dask must retry it
            crash.unlink(); os.kill(os.getpid(), 9)
        h5_out(Path(a[a.index("--out") + 1]), h, case, "cg", np.cumsum(v) + (CG_VERSION - 1))
    elif stage == "solve":
        model = a[1]; case = load_case(a[2]); out = Path(a[a.index("--out") + 1])
        h = config_hash("solve", model, case_config(case))
        if ask(a, h): return 0
        if case["continuum"]["T"] > 500:
            print(f"granconv: solver stopped: model {model} blew up at t = 3.2 (CFL limit)", file=sys.stderr); return 3
        rng = np.random.default_rng([case["run"]["seed"], ord(model)])
        time.sleep(SLEEP / 2)
        h5_out(out / f"solution_{model}.h5", h, case, "solve", rng.normal(size=2000) * case["continuum"]["T"])
    elif stage == "seeds":
        ins = a[1:a.index("--case")]; case = load_case(a[a.index("--case") + 1]); out = Path(a[a.index("--out") + 1])
        reads = [read(p, "fields") for p in ins]
        h = config_hash("seeds", [h for h, _ in reads])
        if ask(a, h): return 0
        h5_out(out, h, case, "cg", np.mean([v for _, v in reads], axis=0))
    elif stage == "fit":
        model = a[1]; hin, v = read(a[2], "fields"); case = load_case(a[a.index("--case") + 1])
        out = Path(a[a.index("--out") + 1])
        h = config_hash("fit", model, hin)
        if ask(a, h): return 0
        time.sleep(SLEEP / 2)
        write_json_atomic(out, {"input_hash": h, "model": model, "T": float(np.mean(v)), "R": float(np.std(v))})
    elif stage == "compare":
        d = Path(a[1]); case = load_case(d / "case.toml")
        hf, f = read(d / "fields.h5", "fields")
        ha, sa = read(d / "solution_A.h5", "solution A"); hb, sb = read(d / "solution_B.h5", "solution B")
        fits = {m: json.loads((d / f"fit_{m}.json").read_text()) for m in "AB"}
        h = config_hash("compare", hf, ha, hb, [fits[m]["input_hash"] for m in "AB"])
        if ask(a, h): return 0
        res = {"input_hash": h, "case": case["name"], "err_A": float(np.abs(f[:2000] - sa).mean()),
               "err_B": float(np.abs(f[:2000] - sb).mean()), "T_A": fits["A"]["T"]}
        time.sleep(SLEEP / 2)
        with atomic_path(d / "compare.csv") as tmp:
            tmp.write_text("case,err_A,err_B\n" + f"{res['case']},{res['err_A']:.17g},{res['err_B']:.17g}\n")
        write_json_atomic(d / "compare.json", res)
    elif stage == "report":
        out = Path(a[a.index("--out") + 1]); dirs = a[1:a.index("--out")]
        rows = [json.loads((Path(x) / "compare.json").read_text()) for x in dirs]
        h = config_hash("report", sorted(r["input_hash"] for r in rows))
        if ask(a, h): return 0
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "index.html") as tmp:
            tmp.write_text("<html><body>" + "".join(f"<p>{r['case']} {r['err_A']:.17g}</p>" for r in sorted(rows, key=str)) + "</body></html>")
        write_json_atomic(out / "report.json", {"input_hash": h})
    else:
        print(f"granconv: error: unknown stage {stage}", file=sys.stderr); return 2
    return 0

if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except InputError as e:
        print(f"granconv: error: {e}", file=sys.stderr); sys.exit(2)
'''

SWEEP = """
name = "tiny"
base = "{base}"
[set]
"run.cycles" = 20
"run.transient_cycles" = 2
[axes]
"run.seed" = [1, 2, 3]
[engine]
retries = 1
"""

ARTIFACTS = ("particles.h5", "fields.h5", "solution_A.h5", "solution_B.h5", "fit_A.json", "fit_B.json",
             "compare.json", "compare.csv")
STAGES = '["dem", "cg", "solve_A", "solve_B", "fit_A", "fit_B", "compare"]'


@pytest.fixture
def standin(tmp_path):
    p = tmp_path / "standin.py"
    p.write_text(STANDIN)
    return {"GRANCONV_SWEEP_CLI": f"{sys.executable} {p}", "STANDIN_SLEEP": "0.1"}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """One Dask cluster for the sweeps whose subject is not the cluster's start-up (`--scheduler ADDRESS`),
    configured as the engine configures its own (`open_client`); its workers start with the stand-in in
    their environment, and a test sets other knobs in OUT/../standin.json. Yields (address, environment)."""
    from compare.sweep.engine import open_client
    from compare.sweep.file import load_sweep

    d = tmp_path_factory.mktemp("cluster")
    script = d / "standin.py"
    script.write_text(STANDIN)
    env = {"GRANCONV_SWEEP_CLI": f"{sys.executable} {script}", "STANDIN_SLEEP": "0.1"}
    mp = pytest.MonkeyPatch()
    for k, v in env.items():
        mp.setenv(k, v)
    try:
        client, local, _ = open_client("local", 2, load_sweep(write_sweep(d / "in")), d)
    finally:
        mp.undo()
    client.close()
    yield local.scheduler_address, env
    local.close()


def knobs(out: Path, **values) -> None:
    """Stand-in settings for the sweep in `out` on the shared cluster."""
    (out.parent / "standin.json").write_text(json.dumps(values))


def write_sweep(d: Path, extra: str = "", stages: str = STAGES) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    p = d / "tiny.toml"
    base = ROOT / "dem_cases" / "examples" / "default.toml"
    p.write_text(f"stages = {stages}\n" + SWEEP.format(base=base) + extra)
    return p


def sweep_cmd(sweep: Path, out: Path, workers: int = 2):
    return [sys.executable, "-m", "granconv.cli", "sweep", str(sweep), "--out", str(out), "--workers", str(workers)]


def results(out: Path) -> dict:
    res = {}
    for cdir in sorted(d for d in out.iterdir() if d.is_dir() and (d / "case.toml").is_file()):
        for a in ARTIFACTS:
            p = cdir / a
            res[f"{cdir.name}/{a}"] = h5_numbers(p) if a.endswith(".h5") else p.read_bytes()
    res["report"] = (out / "report" / "index.html").read_bytes()
    return res


def assert_no_partial_visible(out: Path):
    """Every artifact under its real name is complete; partial data only ever in dot-temp files."""
    if not out.exists():  # killed before it made its output directory: nothing is visible
        return
    for cdir in (d for d in out.iterdir() if d.is_dir()):
        for a in ARTIFACTS:
            p = cdir / a
            if p.exists():
                if a.endswith(".h5"):
                    with h5py.File(p, "r") as f:
                        assert "input_hash" in f.attrs and f["value"].shape[0] > 0
                        assert np.all(np.isfinite(f["value"][()]))
                elif a.endswith(".json"):
                    json.loads(p.read_text())


def states(out: Path) -> dict:
    st = json.loads((out / "sweep_state.json").read_text())
    return {(c, s): v["status"] for c, cs in st["cases"].items() for s, v in cs.items()}


def test_sweep_runs_resumes_and_redoes_changed(tmp_path, cluster):
    addr, standin = cluster
    sweep = write_sweep(tmp_path / "in")
    sweep.write_text(sweep.read_text().replace("[1, 2, 3]", "[1, 2]"))
    out = tmp_path / "out"
    p = run_cli("sweep", sweep, "--out", out, "--scheduler", addr, env=standin, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    st = states(out)
    assert len(st) == 2 * 7 and set(st.values()) == {"done"}, st
    assert "no failures" in p.stdout and "report:" in p.stdout
    first = results(out)
    logs = sorted((out).glob("*/logs/cg.log"))
    assert len(logs) == 2 and "=== exit 0" in logs[0].read_text()

    # rerun: every stage skipped by its own rule (the would-be input hash it reports), nothing relaunched
    p = run_cli("sweep", sweep, "--out", out, "--scheduler", addr, env=standin, timeout=240)
    assert p.returncode == 0, p.stderr
    assert set(states(out).values()) == {"up-to-date"}
    assert logs[0].read_text().count("=== exit") == 1
    assert results(out) == first

    # a damaged artifact is rebuilt (the stage sets the odd one aside); the chain below it is unchanged
    case = logs[0].parent.parent
    with h5py.File(case / "particles.h5", "r+") as f:
        f.attrs["input_hash"] = "0" * 64
    p = run_cli("sweep", sweep, "--out", out, "--scheduler", addr, env=standin, timeout=240)
    assert p.returncode == 0, p.stderr
    st = states(out)
    assert st[(case.name, "dem")] == "done" and st[(case.name, "cg")] == "up-to-date", st
    assert list(case.glob("particles.superseded-*.h5")), "the odd particles.h5 is kept aside, not overwritten"
    assert results(out) == first

    # changed code in one stage: that stage and everything downstream is redone, the rest skipped
    knobs(out, STANDIN_CG_VERSION="2")
    p = run_cli("sweep", sweep, "--out", out, "--scheduler", addr, env=standin, timeout=240)
    assert p.returncode == 0, p.stderr
    st = states(out)
    assert all(st[(c, s)] == "done" for c, s in st if s in ("cg", "fit_A", "fit_B", "compare")), st
    assert all(st[(c, s)] == "up-to-date" for c, s in st if s in ("dem", "solve_A", "solve_B")), st
    assert list(case.glob("fields.superseded-*.h5")), "the old fields.h5 is kept aside, not overwritten"
    assert results(out)[f"{case.name}/fields.h5"] != first[f"{case.name}/fields.h5"]


def test_failures_are_contained_tabled_and_retried(tmp_path, cluster):
    # seed 2's case blows up in both solves (exit 3); seed 3's cg crashes once (SIGKILL) and is retried
    sweep = write_sweep(tmp_path / "in", extra='[[zip]]\n"continuum.T" = [10.0, 600.0, 10.0]\n"run.cycles" = [20, 21, 22]\n')
    sweep.write_text(sweep.read_text().replace('"run.seed" = [1, 2, 3]', '"run.seed" = [1]').replace(
        '[set]\n"run.cycles" = 20\n', '[set]\n'))
    out = tmp_path / "out"
    # plant the crash marker: the cases' names are known after a dry run
    names = [ln.split()[0] for ln in run_cli("sweep", sweep, "--dry-run").stdout.splitlines()[:-1]]
    assert len(names) == 3
    (out / names[2]).mkdir(parents=True)
    (out / names[2] / "crash_once").write_text("")
    addr, env = cluster
    p = run_cli("sweep", sweep, "--out", out, "--scheduler", addr, env=env, timeout=240)
    assert p.returncode == 1, p.stdout + p.stderr
    st = states(out)
    assert st[(names[1], "solve_A")] == "failed" and st[(names[1], "compare")] == "blocked"
    assert st[(names[1], "fit_A")] == "done"            # the failed case's other stages still ran
    assert all(st[(n, s)] == "done" for n in (names[0], names[2]) for s in ("cg", "compare")), st
    assert "solve_A: granconv: solver stopped: model A blew up at t = 3.2" in p.stdout
    assert "2 failure(s)" in p.stdout
    assert not (out / names[2] / "crash_once").exists()  # the crash happened, and the retry succeeded
    assert "killed by signal 9" not in p.stdout
    assert (out / names[2] / "logs" / "cg.log").read_text().count("=== exit") == 2
    # the report covers the complete cases only
    html = (out / "report" / "index.html").read_text()
    assert names[0] in html and names[2] in html and names[1] not in html
    # --status summarises the finished sweep the same way
    s = run_cli("sweep", "--status", out)
    assert s.returncode == 0 and "finished" in s.stdout and "2 failure(s)" in s.stdout


def test_unavailable_stage_is_skipped_not_failed(tmp_path, cluster):
    addr, env = cluster
    sweep = write_sweep(tmp_path / "in")
    sweep.write_text(sweep.read_text().replace('[1, 2, 3]', '[1]'))
    knobs(tmp_path / "out", STANDIN_UNAVAILABLE="fit,compare,report")
    p = run_cli("sweep", sweep, "--out", tmp_path / "out", "--scheduler", addr, env=env, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    st = states(tmp_path / "out")
    assert {st[k] for k in st if k[1] in ("fit_A", "fit_B")} == {"unavailable"}
    assert {st[k] for k in st if k[1] == "compare"} == {"blocked"}
    assert {st[k] for k in st if k[1] in ("dem", "cg")} == {"done"}
    assert {st[k] for k in st if k[1] in ("solve_A", "solve_B")} == {"blocked"}  # they are solved at the fits
    assert "not available in this build: fit_A, fit_B" in p.stdout


def test_sigkill_at_arbitrary_points_then_resume_gives_identical_results(tmp_path, standin):
    """Kill -9 the sweep (and, once, its whole process group) at random moments, rerun: the
    final artifacts equal an uninterrupted run's bit for bit, and no partial artifact is ever visible."""
    sweep = write_sweep(tmp_path / "in")
    ref = tmp_path / "ref"
    p = run_cli("sweep", sweep, "--out", ref, "--workers", 2, env={**standin, "STANDIN_SLEEP": "0"}, timeout=240)
    assert p.returncode == 0, p.stderr
    reference = results(ref)

    out = tmp_path / "killed"
    env = {**os.environ, **standin, "STANDIN_SLEEP": "0.4"}
    rnd = random.Random(7)
    kills = 0
    for attempt in range(3):
        proc = subprocess.Popen(sweep_cmd(sweep, out), env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        if attempt == 0:      # very early: while it reads the sweep file or starts the cluster
            time.sleep(rnd.uniform(0.3, 2.0))
        else:                 # once it has begun (the clock starts when the state file exists)
            t0 = time.time()
            while not (out / "sweep_state.json").exists() and time.time() - t0 < 60 and proc.poll() is None:
                time.sleep(0.05)
            time.sleep(rnd.uniform(0.5, 6.0))
        if proc.poll() is not None:
            break
        if attempt == 1:
            os.killpg(proc.pid, signal.SIGKILL)   # the whole job, as a batch system would
        else:
            proc.send_signal(signal.SIGKILL)      # the sweep process alone
        proc.wait()
        kills += 1
        for _ in range(50):                       # its workers and stage processes die with it
            if not tagged_pids(out):
                break
            time.sleep(0.1)
        assert not tagged_pids(out), "stage processes outlived the killed sweep"
        s = run_cli("sweep", "--status", out)
        if not out.exists():  # killed before it made its output directory (a slow start on a loaded machine)
            assert s.returncode == 2 and "not found" in s.stderr, s.stderr
            continue
        assert_no_partial_visible(out)
        if (out / "sweep_state.json").exists():
            assert s.returncode == 0 and "interrupted" in s.stdout, s.stdout
        else:                 # killed before it wrote anything but the case files
            assert s.returncode == 2 and "no sweep_state.json" in s.stderr
            assert not [p for a in ARTIFACTS for p in out.glob(f"*/{a}")]
    assert kills >= 2
    p = run_cli("sweep", sweep, "--out", out, "--workers", 2, env=standin, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    assert results(out) == reference
    assert not list(out.glob("*/.*.part")), "temp files of killed writers are cleaned up on resume"


def test_second_sweep_on_same_directory_refused(tmp_path, standin):
    sweep = write_sweep(tmp_path / "in")
    out = tmp_path / "out"
    env = {**os.environ, **standin, "STANDIN_SLEEP": "2"}
    proc = subprocess.Popen(sweep_cmd(sweep, out, 1), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        for _ in range(100):
            if (out / "sweep_state.json").is_file():
                break
            time.sleep(0.1)
        p = run_cli("sweep", sweep, "--out", out, env=standin, timeout=60)
        assert p.returncode == 2 and "another sweep is running" in p.stderr, p.stderr
        s = run_cli("sweep", "--status", out)
        assert s.returncode == 0 and ("running" in s.stdout or "starting" in s.stdout), s.stdout
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_existing_scheduler_by_address(tmp_path, standin, monkeypatch):
    """--scheduler ADDRESS: the sweep runs on a cluster it did not start, and checks its MPI resources."""
    from dask.distributed import LocalCluster

    for k, v in standin.items():
        monkeypatch.setenv(k, v)
    sweep = write_sweep(tmp_path / "in", stages='["dem", "cg", "solve_A"]')
    sweep.write_text(sweep.read_text().replace("[1, 2, 3]", "[1, 2]"))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", resources={"MPI": 1}) as cluster:
        addr = cluster.scheduler_address
        big = tmp_path / "in" / "big.toml"
        big.write_text(sweep.read_text().replace("retries = 1", "retries = 1\ndem_ranks = 2"))
        p = run_cli("sweep", big, "--out", tmp_path / "o1", "--scheduler", addr, env=standin)
        assert p.returncode == 2 and "no worker offers resource MPI>=2" in p.stderr, p.stderr
        p = run_cli("sweep", sweep, "--out", tmp_path / "o2", "--scheduler", addr, env=standin, timeout=240)
        assert p.returncode == 0, p.stdout + p.stderr
        assert set(states(tmp_path / "o2").values()) == {"done"}
        assert f"scheduler {addr}: 1 workers" in p.stderr


def test_disk_warning_and_keep_dumps_pass_through(tmp_path, cluster):
    """A sweep whose DEM output cannot fit warns before it starts; --keep-dumps reaches `granconv dem`."""
    from compare.sweep.engine import estimate_dem_bytes
    from compare.sweep.file import load_sweep

    sweep = write_sweep(tmp_path / "in", stages='["dem"]')
    sweep.write_text(sweep.read_text().replace('"run.cycles" = 20', '"run.cycles" = 200000')
                     + '[options]\ndem = ["--quiet"]\n')
    s = load_sweep(sweep)
    n, frames = s.cases[0].case["derived"]["n_grains"], 200000 * s.cases[0].case["run"]["phases_per_cycle"]
    assert estimate_dem_bytes(s, tmp_path / "none", False, 1) == 3 * n * frames * 56 + n * frames * 120
    assert estimate_dem_bytes(s, tmp_path / "none", True, 1) == 3 * n * frames * (56 + 120)
    need = estimate_dem_bytes(s, tmp_path / "none", True, 1)
    import shutil as _sh
    if need < _sh.disk_usage(tmp_path).free:
        pytest.skip("this disk is large enough for the test sweep")
    addr, standin = cluster
    p = run_cli("sweep", sweep, "--out", tmp_path / "out", "--scheduler", addr, "--keep-dumps", env=standin, timeout=240)
    assert p.returncode == 0, p.stderr
    warn = [ln for ln in p.stderr.splitlines() if "warning" in ln]
    assert warn and "GB" in warn[0] and "with raw dumps kept" in warn[0] and "free" in warn[0]
    log = next((tmp_path / "out").glob("*/logs/dem.log")).read_text()
    assert "--keep-dumps" in log and "--quiet" in log   # [options] reach the stage's CLI too


def test_seeds_run_dem_and_cg_per_seed_then_combine_the_fields(tmp_path, cluster):
    addr, standin = cluster
    sweep = write_sweep(tmp_path / "in")
    sweep.write_text("seeds = [3, 5]\n" + sweep.read_text().replace('[axes]\n"run.seed" = [1, 2, 3]\n', ""))
    out = tmp_path / "out"
    p = run_cli("sweep", sweep, "--out", out, "--scheduler", addr, env=standin, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    st = states(out)
    assert {s for _, s in st} == {"dem_seed3", "dem_seed5", "cg_seed3", "cg_seed5", "seeds", "fit_A", "fit_B",
                                  "solve_A", "solve_B", "compare"} and set(st.values()) == {"done"}, st
    (case,) = [d for d in out.iterdir() if (d / "case.toml").is_file()]
    seeds = [json.loads(h5py.File(case / f"seed_{k}" / "particles.h5").attrs["case_json"])["run"]["seed"] for k in (3, 5)]
    assert seeds == [3, 5]  # each seed's DEM ran its own seed
    with h5py.File(case / "fields.h5") as f, h5py.File(case / "seed_3" / "fields.h5") as a, \
            h5py.File(case / "seed_5" / "fields.h5") as b:
        assert np.array_equal(f["value"][()], (a["value"][()] + b["value"][()]) / 2)  # what fit and compare read


def test_prepare_removes_the_temporaries_a_killed_sweep_left(tmp_path):
    """A sweep killed while writing a case.toml or sweep.toml leaves `.NAME.*.part` beside it; the next
    sweep in that directory (it holds the lock) removes them as it writes the files again."""
    from compare.sweep.engine import prepare
    from compare.sweep.file import load_sweep

    sweep = load_sweep(write_sweep(tmp_path / "in"))
    out = tmp_path / "out"
    dirs = prepare(sweep, out)
    stale = [dirs[0] / ".case.toml.abc123.part", out / ".sweep.toml.def456.part"]
    for p in stale:
        p.write_text("half a file")
    (dirs[0] / "case.toml").unlink()           # killed before its rename
    again = prepare(sweep, out)
    assert again == dirs and (dirs[0] / "case.toml").is_file()
    assert not [p for p in stale if p.exists()], "stale temporaries kept"
