"""`granconv dem CASE.toml --out CASE_DIR`: one case → a LIGGGHTS vibrated bed → CASE_DIR/particles.h5.

Skips when particles.h5 is up to date (same input hash); an output from other inputs is
set aside, never overwritten. A run killed midway leaves no particles.h5 (atomic write);
the rerun restarts the DEM cleanly (or, if LIGGGHTS had finished, only re-ingests).
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from granconv import code_version
from granconv.artifacts import (atomic_h5, atomic_path, canonical_json, config_hash, set_aside, up_to_date,
                                write_json_atomic)
from granconv.case import case_config, load_case, units_of
from granconv.errors import InputError

from dem_cases import generate as gen
from dem_cases.euler import EULER_DIR
from dem_cases.ingest import ingest
from dem_cases.params import plan
from dem_cases.dumpread import truncate_from_step
from dem_cases.runner import _THERMO, find_liggghts, run_liggghts

DEM_STAGE_VERSION = 1  # bump when the ingest or the run protocol changes the output
STATE = "run.json"


def add_arguments(p) -> None:
    p.add_argument("case", help="case file (TOML)")
    p.add_argument("--out", required=True, help="case directory (gets case.toml, dem/, particles.h5)")
    p.add_argument("--np", type=int, default=1, help="MPI ranks for LIGGGHTS (mpirun -np N); default 1")
    p.add_argument("--keep-dumps", action="store_true", help="keep the LIGGGHTS text dumps after ingest")
    p.add_argument("--force", action="store_true", help="rerun even if particles.h5 is up to date")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def input_hash(case: dict) -> str:
    """What determines particles.h5: the case config, the templates and the stage version (not --np)."""
    return config_hash(case_config(case), {"stage": "dem", "version": DEM_STAGE_VERSION,
                                           "templates": gen.template_bundle()})


def say(msg: str) -> None:
    print(f"granconv dem: {msg}", file=sys.stderr, flush=True)


def _state(dem: Path) -> dict:
    try:
        return json.loads((dem / STATE).read_text())
    except (OSError, ValueError):
        return {}


def resume_point(dem: Path, p) -> int | None:
    """The step of the newest restart file of an interrupted box-frame vibration that is surely complete.

    LAMMPS writes restart files before the thermo line of the same step, so a restart at step R
    is complete when the log shows a thermo step beyond R. Lab-frame runs never resume (the
    wiggle phase of fix move/mesh restarts at its definition).
    """
    if p.frame != "box" or not (dem / gen.LOG).is_file():
        return None
    last = 0
    for ln in (dem / gen.LOG).read_text(errors="replace").splitlines():
        m = _THERMO.match(ln)
        if m:
            last = max(last, int(m.group(1)))
    steps = []
    for f in dem.glob("restart.*.bin"):
        try:
            steps.append(int(f.name.split(".")[1]))
        except (IndexError, ValueError):
            pass
    ok = [s for s in steps if p.pre_steps < s < last and s < p.pre_steps + p.vib_steps]
    return max(ok) if ok else None


def run(args) -> int:
    if args.np < 1 or args.np > 256:
        raise InputError(f"--np = {args.np} is invalid; allowed: an integer in [1, 256]")
    case = load_case(args.case)
    out = Path(args.out)
    h = input_hash(case)
    target = out / "particles.h5"
    if target.exists():
        if up_to_date(target, h) and not args.force:
            say(f"{target} is up to date (input hash {h[:12]}); skipping")
            return 0
    p = plan(case)
    if case["run"]["euler_check"] and p.frame != "box":
        raise InputError(f"run.euler_check = true needs run.frame = \"box\" (got {p.frame!r}): "
                         f"LIGGGHTS's euler cells do not move with the lab-frame walls")
    st0 = _state(out / "dem")
    if not (st0.get("input_hash") == h and st0.get("status") == "liggghts_done"):
        find_liggghts()  # fail early, before anything is moved or written
    if target.exists():
        set_aside(target, log=say)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "case.toml") as tmp:
        shutil.copyfile(args.case, tmp)
    dem = out / "dem"
    st = _state(dem)
    reuse = (st.get("input_hash") == h and st.get("status") == "liggghts_done" and (dem / gen.DUMP).is_file())
    t0 = time.time()
    stats = None
    if reuse:
        say(f"LIGGGHTS output in {dem} is complete for these inputs; ingesting only")
        stats = st.get("stats", {})
    else:
        resume = None
        if st.get("input_hash") == h and st.get("status") == "running":
            resume = resume_point(dem, p)
        if resume is not None:
            say(f"{dem} holds an interrupted run; resuming from its restart at step {resume} "
                f"(cycle {(resume - p.pre_steps) // p.steps_per_cycle} of {p.cycles})")
            for name in (gen.DUMP, gen.PAIRS, gen.WALLS):
                truncate_from_step(dem / name, resume)
            n = 1
            while (dem / f"log.interrupted-{n}.liggghts").exists():
                n += 1
            (dem / gen.LOG).rename(dem / f"log.interrupted-{n}.liggghts")
            deck = gen.build_deck(case, p, h, resume_from=f"restart.{resume}.bin")
        else:
            if dem.exists() and any(dem.iterdir()):
                why = "an interrupted run" if st.get("input_hash") == h else "other inputs"
                extra = " (lab frame: no resume)" if p.frame == "lab" and st.get("input_hash") == h else ""
                say(f"{dem} holds {why}; restarting the DEM cleanly{extra}")
                shutil.rmtree(dem)
            dem.mkdir(parents=True, exist_ok=True)
            deck = gen.build_deck(case, p, h)
        (dem / gen.INPUT).write_text(deck.text)
        if deck.uses_mesh:
            gen.write_meshes(dem, p)
        if p.frame == "lab":
            (dem / gen.PLATE).mkdir(exist_ok=True)
        if case["run"]["euler_check"]:
            (dem / EULER_DIR).mkdir(exist_ok=True)
        write_json_atomic(dem / STATE, {"input_hash": h, "status": "running", "np": args.np})
        mass = case["derived"]["total_mass_kg"]
        say(f"{p.n_grains} grains, {p.frame} frame, dt = {p.dt:.4g} s ({p.timestep_fraction:.3f} Rayleigh time), "
            f"{p.steps_per_cycle} steps/cycle, {p.cycles} cycles, {p.pre_steps} insertion+settling steps, np = {args.np}")
        rs = run_liggghts(dem, gen.INPUT, gen.LOG, gen.SCREEN, p, mass, np_=args.np, progress=not args.quiet)
        stats = {"wall_s": rs.wall_s, "rayleigh_fraction": rs.rayleigh_fraction, "hertz_fraction": rs.hertz_fraction,
                 "max_ke_per_mass": rs.max_ke_per_mass, "loop_times": rs.loop_times, "n_warnings": len(rs.warnings),
                 "warnings": rs.warnings[:10], "np": args.np}
        write_json_atomic(dem / STATE, {"input_hash": h, "status": "liggghts_done", "np": args.np, "stats": stats})
    t1 = time.time()
    units = units_of(case)
    attrs = {
        **units.attrs(), "frame": p.frame, "timestep_s": p.dt, "liggghts_seed": p.seeds[-1],
        "liggghts_seeds": list(p.seeds), "density_kg_m3": p.density, "n_grains": p.n_grains,
        "phases_per_cycle": p.phases_per_cycle, "cycles": p.cycles, "steps_per_cycle": p.steps_per_cycle,
        "dump_every": p.dump_every, "rayleigh_time_s": p.rayleigh_time,
        "timestep_fraction_rayleigh": p.timestep_fraction,
        "timestep_fraction_rayleigh_liggghts": float(stats.get("rayleigh_fraction") or float("nan")),
        "timestep_fraction_hertz_liggghts": float(stats.get("hertz_fraction") or float("nan")),
        "gamma": p.gamma, "plate_amplitude_m": p.amplitude, "plate_amplitude": p.amplitude / units.length_m,
        "vibration_start_step": p.pre_steps, "dem_wall_time_s": float(stats.get("wall_s") or 0.0),
        "mpi_ranks": int(stats.get("np") or args.np), "plan_json": canonical_json(p.to_attrs()),
        "walls": "mesh" if (p.frame == "lab" or case["run"]["record_contacts"]) else "primitive",
        "drive": ("box frame: static walls, body force z*(Gamma sin t - 1)" if p.frame == "box" else
                  "lab frame: walls moved by z_p = Gamma sin t; stored positions are z - z_p (box frame)"),
    }
    with atomic_h5(target, input_hash=h, case=case_config(case), stage="dem", extra_attrs=attrs) as f:
        n_frames = ingest(f, dem, p, units, bool(case["run"]["record_contacts"]), gen.DUMP, gen.PLATE,
                          gen.PAIRS, gen.WALLS, creator_version=code_version())
    t2 = time.time()
    if not args.keep_dumps:
        for name in (gen.DUMP, gen.PAIRS, gen.WALLS):
            (dem / name).unlink(missing_ok=True)
        for f in dem.glob(gen.VIRIAL + "*"):
            f.unlink()
        shutil.rmtree(dem / gen.PLATE, ignore_errors=True)
        shutil.rmtree(dem / EULER_DIR, ignore_errors=True)
        for f in dem.glob("restart.*.bin"):  # checkpoints; restart.final stays
            f.unlink()
        write_json_atomic(dem / STATE, {"input_hash": h, "status": "ingested", "np": args.np, "stats": stats})
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    summary = (f"dem: {p.n_grains} grains x {n_frames} frames, {p.frame} frame, LIGGGHTS {t1 - t0:.1f} s, "
               f"ingest {t2 - t1:.1f} s, dt/t_Rayleigh = {p.timestep_fraction:.4f} "
               f"(LIGGGHTS check: {stats.get('rayleigh_fraction')}), input hash {h}\n")
    (logs / "dem.log").write_text(summary)
    say(f"wrote {target} ({summary.strip()})")
    return 0
