"""Process start-up of `granconv solve` and `granconv cg`, old tree against new, side by side in one run.

    python studies/startup/measure.py OLD_TREE NEW_TREE [--reps 7] [--out docs/bench/startup.json]

Each repetition runs every command once with each tree on PYTHONPATH (interleaved), so both see the
same load; reported: the least wall and CPU time (user + system of the child) over the repetitions,
their medians, and the load average before and after. The floor rows are what any such process pays:
the interpreter, numpy, h5py, numba, and one call of an on-disk-cached numba function.
Inputs are tiny (a 10 x 10 solve of 1 period, a 2-cycle coarse-graining of 300 grains), so the
times are start-up, not work. The numba caches are warmed by one untimed run of each command first.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CACHED = "import numba\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1.0\n"
FLOORS = {
    "python": "pass",
    "python + numpy": "import numpy",
    "python + numpy + h5py": "import numpy, h5py",
    "python + numpy + h5py + numba": "import numpy, h5py, numba",
    "... + one cached numba call": "import numpy, h5py, sys; sys.path.insert(0, sys.argv[1]); import cachedmod; cachedmod.f(1.0)",
    "... + one cached numba call, BLAS probe skipped": (   # what granconv.numba_import does, inline (either tree)
        "import numpy, h5py, sys; sys.modules['scipy.linalg.cython_blas'] = None; import numba.np.arraymath; "
        "del sys.modules['scipy.linalg.cython_blas']; sys.path.insert(0, sys.argv[1]); import cachedmod; cachedmod.f(1.0)"),
}


def inputs(tmp: Path):
    """A tiny solve case and a tiny particles file (made with the new tree's helpers)."""
    sys.path.insert(0, str(ROOT))
    from tests.helpers.cg import roll_particles
    from tests.helpers.synthetic_fields import twin_case, write_case_toml
    write_case_toml(tmp / "case.toml", twin_case(cycles=1, continuum={"average_cycles": 1}))
    roll_particles(tmp / "particles.h5", cycles=2, transient=0)
    (tmp / "cachedmod.py").write_text(CACHED)


def commands(tmp: Path) -> dict[str, list[str]]:
    py = [sys.executable]
    cmds = {"granconv solve A (10 x 10, 1 period)": py + ["-m", "granconv", "solve", "A", str(tmp / "case.toml"),
                                                          "--out", str(tmp / "solve"), "--force", "--no-progress"],
            "granconv cg (300 grains, 2 cycles)": py + ["-m", "granconv", "cg", str(tmp / "particles.h5"), "--out",
                                                      str(tmp / "cg" / "fields.h5"), "--force", "--no-progress"]}
    for name, code in FLOORS.items():
        cmds["floor: " + name] = py + ["-c", code, str(tmp)]
    return cmds


def run_once(cmd, tree: str) -> tuple[float, float]:
    env = dict(os.environ, PYTHONPATH=tree)
    t0, r0 = time.perf_counter(), os.times()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tree)
    wall, r1 = time.perf_counter() - t0, os.times()
    if p.returncode != 0:
        raise RuntimeError(f"{cmd[:4]} with {tree}: {p.stderr[-400:]}")
    return wall, (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system)


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def measure(trees: dict[str, str], reps: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        inputs(tmp)
        cmds = commands(tmp)
        for cmd in cmds.values():  # warm the numba caches of both trees
            for tree in trees.values():
                run_once(cmd, tree)
        res = {"load_before": load(), "reps": reps, "trees": trees, "rows": {}}
        times = {(c, t): [] for c in cmds for t in trees}
        for _ in range(reps):
            for c, cmd in cmds.items():
                for t, tree in trees.items():
                    times[(c, t)].append(run_once(cmd, tree))
        for (c, t), v in times.items():
            walls, cpus = [w for w, _ in v], [u for _, u in v]
            res["rows"].setdefault(c, {})[t] = {"wall_min_s": min(walls), "wall_median_s": statistics.median(walls),
                                                "cpu_min_s": min(cpus), "cpu_median_s": statistics.median(cpus)}
        res["load_after"] = load()
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--out", default=None)
    ap.add_argument("--key", default=None, help="store the run under this key of --out, keeping its other runs")
    a = ap.parse_args(argv)
    res = measure({"old": a.old, "new": a.new}, a.reps)
    print(f"load {res['load_before']} -> {res['load_after']}; least (median) of {a.reps}, wall / CPU s")
    for c, row in res["rows"].items():
        o, n = row["old"], row["new"]
        print(f"  {c:45s} old {o['wall_min_s']:.2f} ({o['wall_median_s']:.2f}) / {o['cpu_min_s']:.2f}   "
              f"new {n['wall_min_s']:.2f} ({n['wall_median_s']:.2f}) / {n['cpu_min_s']:.2f}   "
              f"new/old wall {n['wall_min_s'] / o['wall_min_s']:.2f} CPU {n['cpu_min_s'] / o['cpu_min_s']:.2f}")
    if a.out:
        out = Path(a.out)
        if a.key:
            res = {**(json.loads(out.read_text()) if out.exists() else {}), a.key: res}
        out.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
