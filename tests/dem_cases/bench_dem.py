"""DEM stage benchmarks (`make bench`): ratios measured side by side in one run.

Writes docs/bench/dem.json and prints a table. Budget ≈ 10 minutes on 2 cores.
Measures: wrapper + ingest overhead against bare `liggghts -in`; the vectorised dump
reader against MDAnalysis; lab vs box frame at 1 and 2 MPI ranks at two bed sizes; the
largest stable step as a fraction of the Rayleigh time; how a softer Young's modulus
(larger step) changes the cycle-averaged drift field.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.cli import ROOT, run_cli

pytestmark = pytest.mark.bench

RESULTS: dict = {}
OUT = ROOT / "docs" / "bench" / "dem.json"

BASE = {
    "drive": {"gamma": 3.0, "frequency_hz": 25.0},
    "box": {"width_mm": 30.0, "height_mm": 45.0, "gap_mm": 1.2},
    "grains": {"diameter_mm": 1.0, "size_spread": 0.1},
    "fill": {"layers": 25},
    "run": {"settle_time_s": 0.05, "cycles": 3, "transient_cycles": 1, "phases_per_cycle": 16, "frame": "box",
            "record_contacts": False},  # the frame/MPI numbers compare primitive box walls with lab meshes
}


def toml(case: dict, name: str) -> str:
    lines = [f'name = "{name}"']
    for sec, kv in case.items():
        lines.append(f"[{sec}]")
        for k, v in kv.items():
            lines.append(f"{k} = " + (f'"{v}"' if isinstance(v, str) else ("true" if v is True else "false" if v is False else repr(v))))
    return "\n".join(lines) + "\n"


def make_case(tmp: Path, name: str, **over) -> Path:
    case = json.loads(json.dumps(BASE))
    for key, v in over.items():
        sec, k = key.split("__")
        case.setdefault(sec, {})[k] = v
    p = tmp / f"{name}.toml"
    p.write_text(toml(case, name))
    return p


def dem(case: Path, out: Path, *extra) -> tuple[float, dict, object]:
    t = time.time()
    proc = run_cli("dem", case, "--out", out, "--quiet", *extra, timeout=1800)
    wall = time.time() - t
    st = {}
    if (out / "dem" / "run.json").is_file():
        st = json.loads((out / "dem" / "run.json").read_text()).get("stats", {})
    return wall, st, proc


def vib_rate(out: Path, st: dict) -> float:
    """Particle-steps per second of the vibration run (LIGGGHTS' own loop time)."""
    import h5py

    with h5py.File(out / "particles.h5") as f:
        n = int(f.attrs["n_grains"])
        steps = int(f.attrs["steps_per_cycle"]) * int(f.attrs["cycles"])
    return n * steps / st["loop_times"][-1]


@pytest.fixture(autouse=True)
def _save_partial(request):
    before = os.getloadavg()[0]
    yield
    RESULTS.setdefault("load_avg_1min", {})[request.node.name] = [before, os.getloadavg()[0]]
    if request.node.name.startswith("test_zz"):
        return  # the final table is written; no partial file after it
    from granconv.artifacts import write_json_atomic

    OUT.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(OUT.with_name("dem.partial.json"), {k: v for k, v in RESULTS.items() if not k.startswith("_")})


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("bench_dem")


@pytest.fixture(scope="module")
def kept_dump_run(tmp):
    """One 8-cycle default-bed run with its LIGGGHTS dump kept: (wall time, output directory)."""
    case = make_case(tmp, "overhead", run__cycles=8)
    out = tmp / "overhead"
    wall, st, proc = dem(case, out, "--keep-dumps")
    assert proc.returncode == 0, proc.stderr
    return wall, out


def test_wrapper_overhead_vs_bare_liggghts(tmp, kept_dump_run):
    wall, out = kept_dump_run
    bare_dir = tmp / "bare"
    shutil.copytree(out / "dem", bare_dir)
    for f in ("dump.particles", "log.liggghts", "screen.txt"):
        (bare_dir / f).unlink(missing_ok=True)
    t = time.time()
    subprocess.run(["liggghts", "-in", "in.vibrated_bed", "-log", "log.bare"], cwd=bare_dir, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    bare = time.time() - t
    RESULTS["overhead"] = {"granconv_dem_wall_s": wall, "bare_liggghts_wall_s": bare,
                           "overhead_fraction": (wall - bare) / bare, "grains": 761, "cycles": 8}


def test_reader_vs_mdanalysis(kept_dump_run):
    from dem_cases.dumpread import read_dump, read_dump_mdanalysis

    dump = kept_dump_run[1] / "dem" / "dump.particles"
    # CPU time of this process: both readers are single-threaded, and the 2 cores are shared
    t, c = time.time(), time.process_time()
    d = read_dump(dump)
    ours, ours_cpu = time.time() - t, time.process_time() - c
    t, c = time.time(), time.process_time()
    steps, ids, pos, vel, rad = read_dump_mdanalysis(dump)
    mda_t, mda_cpu = time.time() - t, time.process_time() - c
    pf = d.data.shape[0] * d.data.shape[1]
    mine = (d.cols("x", "y", "z").astype(np.float32).astype(np.float64) - d.box_lo[:, None, :]).astype(np.float32)
    same = bool(np.array_equal(mine, pos) and np.array_equal(d.col("radius"), rad))
    RESULTS["reader"] = {"particle_frames": pf, "numpy_s": ours, "mdanalysis_s": mda_t,
                         "numpy_cpu_s": ours_cpu, "mdanalysis_cpu_s": mda_cpu,
                         "numpy_M_per_s": pf / ours_cpu / 1e6, "mdanalysis_M_per_s": pf / mda_cpu / 1e6,
                         "ratio": mda_cpu / ours_cpu, "ratio_wall": mda_t / ours, "identical": same}
    assert same


def test_largest_stable_timestep(tmp):
    rows = []
    for frac in (0.15, 0.3, 0.5, 0.7, 1.0, 1.4, 2.0):
        name = f"dt_{frac}"
        case = make_case(tmp, name, run__timestep_fraction=frac, run__cycles=10, fill__n_grains=300,
                         box__width_mm=20.0, box__height_mm=30.0, run__phases_per_cycle=4)
        case.write_text(case.read_text().replace("layers = 25\n", ""))
        wall, st, proc = dem(case, tmp / name)
        ok = proc.returncode == 0
        why = "" if ok else proc.stderr.strip().splitlines()[-1][:160]
        rows.append({"fraction": frac, "stable": ok, "wall_s": wall, "failure": why})
        shutil.rmtree(tmp / name, ignore_errors=True)
        if not ok:
            break
    stable = [r["fraction"] for r in rows if r["stable"]]
    RESULTS["timestep"] = {"runs": rows, "largest_stable_fraction": max(stable) if stable else None,
                           "first_unstable_fraction": next((r["fraction"] for r in rows if not r["stable"]), None)}


def test_softer_grains_change_of_drift_field(tmp):
    """Softer grains (E 5e6 vs 1e7 Pa, a √2 larger step) vs the run-to-run noise (same E, another seed)."""
    from dem_cases.drift import binned_drift, wall_drift

    fields = {}
    for tag, E, seed in (("ref", 1.0e7, 1), ("ref_seed2", 1.0e7, 2), ("soft", 5.0e6, 1)):
        name = f"soft_{tag}"
        case = make_case(tmp, name, grains__youngs_modulus_pa=E, run__cycles=40, run__transient_cycles=10,
                         run__settle_time_s=0.2, run__seed=seed)
        wall, st, proc = dem(case, tmp / name)
        assert proc.returncode == 0, proc.stderr
        b = binned_drift(tmp / name / "particles.h5", nx=6, nz=4, skip_cycles=10)
        w = wall_drift(tmp / name / "particles.h5", skip_cycles=10)
        fields[tag] = {"wall_s": wall, "uz": b["uz"], "ux": b["ux"], "wall": w}

    def rms_diff(a, b):
        return float(np.sqrt(np.nanmean((a["uz"] - b["uz"]) ** 2 + (a["ux"] - b["ux"]) ** 2)))

    ref, ref2, soft = fields["ref"], fields["ref_seed2"], fields["soft"]
    scale = float(np.sqrt(np.nanmean(ref["uz"] ** 2 + ref["ux"] ** 2)))
    d = ref["wall"]["diameter"]
    RESULTS["softness"] = {
        "E_ref_Pa": 1.0e7, "E_soft_Pa": 5.0e6, "cycles": 40, "averaged_cycles": 30,
        "wall_s_ref": ref["wall_s"], "wall_s_soft": soft["wall_s"], "speedup_soft": ref["wall_s"] / soft["wall_s"],
        "rms_change_soft_vs_ref_over_rms_field": rms_diff(soft, ref) / scale,
        "rms_change_seed2_vs_ref_over_rms_field": rms_diff(ref2, ref) / scale,
        "wall_drift_d_per_cycle": {k: [fields[k]["wall"]["wall"] / d, fields[k]["wall"]["wall_se"] / d] for k in fields},
        "interior_drift_d_per_cycle": {k: [fields[k]["wall"]["interior"] / d, fields[k]["wall"]["interior_se"] / d]
                                       for k in fields},
        "uz_d_per_cycle": {k: (fields[k]["uz"] / d).round(4).tolist() for k in fields},
    }


@pytest.mark.parametrize("size", ["small", "large"])
def test_lab_vs_box_and_mpi(tmp, size):
    over = {} if size == "small" else {"box__width_mm": 50.0, "box__height_mm": 55.0, "fill__layers": 35}
    rows = {}
    for frame in ("box", "lab"):
        for np_ in (1, 2):
            name = f"speed_{size}_{frame}_{np_}"
            case = make_case(tmp, name, run__frame=frame, run__cycles=2, **over)
            out = tmp / name
            wall, st, proc = dem(case, out, "--np", str(np_))
            assert proc.returncode == 0, proc.stderr
            rows[f"{frame}_np{np_}"] = {"wall_s": wall, "vib_loop_s": st["loop_times"][-1],
                                        "M_particle_steps_per_s": vib_rate(out, st) / 1e6}
            shutil.rmtree(out / "dem", ignore_errors=True)
    import h5py
    with h5py.File(tmp / f"speed_{size}_box_1" / "particles.h5") as f:
        n = int(f.attrs["n_grains"])
    b1 = rows["box_np1"]["M_particle_steps_per_s"]
    RESULTS[f"frames_{size}"] = {"grains": n, **rows,
                                 "box_over_lab_np1": b1 / rows["lab_np1"]["M_particle_steps_per_s"],
                                 "box_over_lab_np2": rows["box_np2"]["M_particle_steps_per_s"] / rows["lab_np2"]["M_particle_steps_per_s"],
                                 "np2_speedup_box": rows["box_np2"]["M_particle_steps_per_s"] / b1,
                                 "np2_speedup_lab": rows["lab_np2"]["M_particle_steps_per_s"] / rows["lab_np1"]["M_particle_steps_per_s"]}


def test_contact_recording_cost(tmp):
    """Contacts on, with the box frame's primitive walls (the default) and with the six mesh walls (the
    route before: `--walls mesh`), each side by side with the other, and against contacts off."""
    import concurrent.futures as cf

    cases = {c: make_case(tmp, f"contacts_{c}", run__record_contacts=c, run__cycles=8) for c in (True, False)}
    runs = {"on_primitive": (cases[True], ()), "on_mesh": (cases[True], ("--walls", "mesh")), "off": (cases[False], ())}

    def side_by_side(a, b):  # the same load on both
        with cf.ThreadPoolExecutor(2) as ex:
            fut = {k: ex.submit(dem, runs[k][0], tmp / f"contacts_{k}_{a}_{b}", *runs[k][1]) for k in (a, b)}
            return {k: f.result() for k, f in fut.items()}

    res = {}
    for a, b in (("on_primitive", "on_mesh"), ("on_primitive", "off")):
        pair = side_by_side(a, b)
        for k, (wall, st, proc) in pair.items():
            assert proc.returncode == 0, proc.stderr
            res[f"{k} (beside {b if k == a else a})"] = {"wall_s": wall, "vibration_loop_s": sum(st["loop_times"][1:]),
                                                         "settle_loop_s": st["loop_times"][0]}  # segments: settle, cycles
    new, old = res["on_primitive (beside on_mesh)"], res["on_mesh (beside on_primitive)"]
    on, off = res["on_primitive (beside off)"], res["off (beside on_primitive)"]
    RESULTS["contacts"] = {"grains": 761, "cycles": 8, "runs": res,
                           "mesh_over_primitive_wall": old["wall_s"] / new["wall_s"],
                           "mesh_over_primitive_vibration_loop": old["vibration_loop_s"] / new["vibration_loop_s"],
                           "mesh_over_primitive_settle_loop": old["settle_loop_s"] / new["settle_loop_s"],
                           "wall_ratio": on["wall_s"] / off["wall_s"],
                           "vibration_loop_ratio": on["vibration_loop_s"] / off["vibration_loop_s"],
                           "settle_loop_ratio": on["settle_loop_s"] / off["settle_loop_s"]}


def test_zz_write_table():
    from granconv.artifacts import write_json_atomic

    # merge with earlier runs (a bench run of a subset, e.g. -k softer, keeps the other numbers)
    res = json.loads(OUT.read_text()) if OUT.is_file() else {}
    res.update({k: v for k, v in RESULTS.items() if not k.startswith("_")})
    res["machine"] = {"nproc": os.cpu_count(), "load_avg_1min_at_end": os.getloadavg()[0]}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(OUT, res)
    OUT.with_name("dem.partial.json").unlink(missing_ok=True)
    print("\nDEM benchmark (docs/bench/dem.json)")
    if "overhead" in res:
        o = res["overhead"]
        print(f"  wrapper+ingest vs bare liggghts: {o['granconv_dem_wall_s']:.1f} s vs {o['bare_liggghts_wall_s']:.1f} s"
              f"  overhead {100 * o['overhead_fraction']:+.1f} %")
    if "reader" in res:
        r = res["reader"]
        print(f"  dump reader (CPU time): numpy {r['numpy_M_per_s']:.2f} M particle-frames/s, MDAnalysis "
              f"{r['mdanalysis_M_per_s']:.3f}  ratio {r['ratio']:.0f}x  identical={r['identical']}")
    for size in ("small", "large"):
        k = f"frames_{size}"
        if k in res:
            f = res[k]
            print(f"  {size} bed ({f['grains']} grains), M particle-steps/s:  box np1 {f['box_np1']['M_particle_steps_per_s']:.2f}"
                  f"  box np2 {f['box_np2']['M_particle_steps_per_s']:.2f}  lab np1 {f['lab_np1']['M_particle_steps_per_s']:.2f}"
                  f"  lab np2 {f['lab_np2']['M_particle_steps_per_s']:.2f}  box/lab {f['box_over_lab_np1']:.2f}x (np1)"
                  f" {f['box_over_lab_np2']:.2f}x (np2)  np2 speedup box {f['np2_speedup_box']:.2f}x lab {f['np2_speedup_lab']:.2f}x")
    if "contacts" in res:
        c = res["contacts"]
        print(f"  contacts recorded / not: wall {c['wall_ratio']:.2f}x, vibration loop {c['vibration_loop_ratio']:.2f}x, "
              f"settling loop {c['settle_loop_ratio']:.2f}x")
        if "mesh_over_primitive_wall" in c:
            print(f"  contacts with mesh walls / primitive walls: wall {c['mesh_over_primitive_wall']:.2f}x, vibration "
                  f"loop {c['mesh_over_primitive_vibration_loop']:.2f}x, settling loop {c['mesh_over_primitive_settle_loop']:.2f}x")
    if "timestep" in res:
        t = res["timestep"]
        print(f"  largest stable step: {t['largest_stable_fraction']} of the Rayleigh time "
              f"(first unstable: {t['first_unstable_fraction']})")
    if "softness" in res:
        s = res["softness"]
        w = s["wall_drift_d_per_cycle"]
        print(f"  E 5e6 vs 1e7 Pa: {s['speedup_soft']:.2f}x faster; binned drift field changes by "
              f"{100 * s['rms_change_soft_vs_ref_over_rms_field']:.0f} % of its rms (another seed, same E: "
              f"{100 * s['rms_change_seed2_vs_ref_over_rms_field']:.0f} %); wall drift d/cycle ref "
              f"{w['ref'][0]:.3f}±{w['ref'][1]:.3f}, seed2 {w['ref_seed2'][0]:.3f}±{w['ref_seed2'][1]:.3f}, "
              f"soft {w['soft'][0]:.3f}±{w['soft'][1]:.3f}")
