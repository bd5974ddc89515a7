"""The DEM stage: one case → a LIGGGHTS vibrated bed → CASE_DIR/particles.h5 (+ CASE_DIR/case.toml).

    from dem_cases import run_dem
    run_dem("case.toml", "runs/tiny")            # or a case dict; returns runs/tiny/particles.h5

The lifecycle (`granconv.stage`) skips an up-to-date particles.h5, sets aside one made from
other inputs and writes atomically. CASE_DIR/dem/ is the DEM's own scratch directory with its
resume state (`run.json`): the run proceeds in restart-bounded segments (`segments`), each a fresh
LIGGGHTS started from the previous one's restart file, so a run killed midway resumes after its last
completed segment along exactly the path an uninterrupted run takes (bit-identical particles.h5);
a lab-frame run restarts cleanly; if LIGGGHTS had finished, the rerun only re-ingests.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from granconv import code_version
from granconv.artifacts import append_text, canonical_json, write_json_atomic
from granconv.case import case_config, units_of
from granconv.case_toml import case_toml
from granconv.errors import InputError
from granconv.stage import Inputs, Stage, Writer, case_argument

import dem_cases.generate as gen
from dem_cases.dumpread import truncate_from_step
from dem_cases.euler import EULER_DIR
from dem_cases.ingest import ingest
from dem_cases.params import plan
from dem_cases.runner import find_liggghts, run_liggghts

DEM_STAGE_VERSION = 3  # bump when the ingest or the run protocol changes the output (2: restart-bounded segments;
#                        3: box-frame contacts from primitive walls with store_force, not meshes)
STATE = "run.json"     # CASE_DIR/dem/run.json: input hash and status of the LIGGGHTS run


def read_run_state(dem: Path) -> dict:
    try:
        st = json.loads((dem / STATE).read_text())
    except (OSError, ValueError):
        return {}
    return st if isinstance(st, dict) else {}


def segments(p) -> list[tuple[int, int]]:
    """(start step, end step) of each segment of the run, each a fresh LIGGGHTS process.

    Box frame: insertion and settling (0 → p.pre_steps), then the vibration in pieces of
    p.restart_every steps; every segment after the first starts from the restart file the one
    before it wrote. An uninterrupted run and one resumed after a kill take exactly the same
    path (LIGGGHTS does not continue bit-identically across a restart, so the uninterrupted run
    crosses the same restarts). Lab frame: one segment (the wiggle phase of fix move/mesh is not
    in a restart file), so a killed lab-frame run restarts cleanly — also the same path.
    """
    end = p.pre_steps + p.vib_steps
    if p.frame != "box":
        return [(0, end)]
    return [(0, p.pre_steps)] + [(s, min(s + p.restart_every, end)) for s in range(p.pre_steps, end, p.restart_every)]


def restart_name(step: int) -> str:
    return f"restart.{step}.bin"


class DemStage(Stage):
    """LIGGGHTS on one case; `np` (MPI ranks) and `keep_dumps` change how, not what: not hashed.
    `walls = "mesh"` runs a box-frame case with the lab frame's mesh walls (hashed: other output)."""

    name = "dem"
    version = DEM_STAGE_VERSION
    scratch = "dem"  # LIGGGHTS works in a directory of its own input hash (granconv.stage.Stage.work_dir)

    def __init__(self, case, out, *, np: int = 1, keep_dumps: bool = False, walls: str | None = None, log=None):
        super().__init__(log=log)
        if isinstance(np, bool) or not isinstance(np, int) or not 1 <= np <= 256:
            raise InputError(f"--np = {np} is invalid; allowed: an integer in [1, 256]")
        self.case_source, self.out, self.np, self.keep_dumps, self.walls = case, Path(out), np, keep_dumps, walls

    @property
    def dem(self) -> Path:
        """Where LIGGGHTS runs: CASE_DIR/dem, or a hidden one while dem/ holds other inputs' run."""
        return self.work_dir()

    def scratch_hash(self, d: Path) -> str | None:
        return read_run_state(d).get("input_hash")

    def outputs(self) -> list[Path]:
        return [self.out / "particles.h5", self.out / "case.toml"]

    def declare(self) -> Inputs:
        if self.out.exists() and not self.out.is_dir():
            raise InputError(f"dem: --out {self.out} exists and is not a directory; allowed: a case directory "
                             "(new or made by granconv)")
        self.case = case_argument(self.case_source)
        self.plan = plan(self.case)
        if self.case["run"]["euler_check"] and self.plan.frame != "box":
            raise InputError(f"run.euler_check = true needs run.frame = \"box\" (got {self.plan.frame!r}): "
                             f"LIGGGHTS's euler cells do not move with the lab-frame walls")
        self.wall_style = gen.wall_style(self.plan.frame, self.walls)  # checks --walls
        settings = {"templates": gen.template_bundle()}
        if self.wall_style != gen.wall_style(self.plan.frame):  # the frame's own walls keep its hash
            settings["walls"] = self.wall_style
        return Inputs(case=self.case, settings=settings)

    def _liggghts_done(self, st: dict) -> bool:
        return (st.get("input_hash") == self.input_hash() and st.get("status") == "liggghts_done"
                and (self.dem / gen.DUMP).is_file())

    def _prepare(self) -> None:
        if not self._liggghts_done(read_run_state(self.dem)):
            find_liggghts()  # fail early, before anything is moved or written

    def _compute(self) -> dict:
        """LIGGGHTS run statistics (from run.json when a finished run is only re-ingested)."""
        self.t_start = time.time()
        st = read_run_state(self.dem)
        if self._liggghts_done(st):
            self.log(f"LIGGGHTS output in {self.dem} is complete for these inputs; ingesting only")
            stats = st.get("stats", {})
        else:
            stats = self._run_liggghts(st)
        self.t_liggghts = time.time()
        return stats

    def _first_segment(self, st: dict) -> int:
        """Index of the segment to run first: after the last one an interrupted run of these inputs
        (same ranks) completed, whose restart file is there; else 0 in an emptied dem/."""
        h, p, dem = self.input_hash(), self.plan, self.dem
        segs = segments(p)
        done = st.get("segment_done") if st.get("input_hash") == h and st.get("status") == "running" else None
        if isinstance(done, int) and not isinstance(done, bool) and 0 <= done < len(segs) - 1 \
                and st.get("np") == self.np and (dem / restart_name(segs[done][1])).is_file():
            step = segs[done][1]
            self.log(f"{dem} holds an interrupted run; resuming from its restart at step {step} (segment "
                     f"{done + 2} of {len(segs)}, cycle {max(0, step - p.pre_steps) // p.steps_per_cycle} of {p.cycles})")
            if (dem / gen.LOG).is_file():  # the killed segment's log: kept beside the new one
                n = 1
                while (dem / f"log.interrupted-{n}.liggghts").exists():
                    n += 1
                os.replace(dem / gen.LOG, dem / f"log.interrupted-{n}.liggghts")
            return done + 1
        if dem.exists() and any(dem.iterdir()):
            why = "an interrupted run" if st.get("input_hash") == h else "other inputs"
            extra = " (lab frame: no resume)" if p.frame == "lab" and st.get("input_hash") == h else ""
            self.log(f"{dem} holds {why}; restarting the DEM cleanly{extra}")
            shutil.rmtree(dem)
        dem.mkdir(parents=True, exist_ok=True)
        return 0

    def _start_segment(self, start: int) -> str | None:
        """Make dem/ what the segment from `start` expects, the same after a kill as without one:
        the dumps hold exactly the frames before `start` (the segment writes its first frame itself),
        no virial file of this or a later segment. Returns the restart file it starts from."""
        dem = self.dem
        if start == 0:
            return None
        for name in (gen.DUMP, gen.PAIRS, gen.WALLS):
            truncate_from_step(dem / name, start)
        for f in dem.glob(gen.VIRIAL + ".*"):
            if f.name.split(".")[-1].isdigit() and int(f.name.split(".")[-1]) >= start:
                f.unlink()
        for f in (dem / EULER_DIR).glob("*") if (dem / EULER_DIR).is_dir() else ():
            if f.stem.split("_")[-1].isdigit() and int(f.stem.split("_")[-1]) >= start:
                f.unlink()
        return restart_name(start)

    def _run_liggghts(self, st: dict) -> dict:
        """Every segment not yet done, each a fresh LIGGGHTS from the previous segment's restart file."""
        h, p, dem = self.input_hash(), self.plan, self.dem
        segs = segments(p)
        first = self._first_segment(st)
        if first == 0:
            gen.write_meshes(dem, p)  # harmless when the walls are primitives; resumed segments need them
            if p.frame == "lab":
                (dem / gen.PLATE).mkdir(exist_ok=True)
            if self.case["run"]["euler_check"]:
                (dem / EULER_DIR).mkdir(exist_ok=True)
        self.log(f"{p.n_grains} grains, {p.frame} frame, dt = {p.dt:.4g} s ({p.timestep_fraction:.3f} Rayleigh "
                 f"time), {p.steps_per_cycle} steps/cycle, {p.cycles} cycles, {p.pre_steps} insertion+settling "
                 f"steps, np = {self.np}, {len(segs)} segments")
        bar = self.progress_bar(total=p.cycles, unit="cycle", desc=f"DEM {p.frame} frame", leave=True,
                                bar_format="{l_bar}{bar}| {n:.0f}/{total} cycles [{elapsed}<{remaining}]")
        stats = {"wall_s": 0.0, "rayleigh_fraction": None, "hertz_fraction": None, "max_ke_per_mass": 0.0,
                 "loop_times": [], "n_warnings": 0, "warnings": [], "np": self.np, "segments": len(segs)}
        prior = st.get("stats") if first and isinstance(st.get("stats"), dict) else None
        stats.update(prior or {})
        try:
            for i in range(first, len(segs)):
                write_json_atomic(dem / STATE, {"input_hash": h, "status": "running", "np": self.np,
                                                "segment_done": i - 1, "stats": stats})
                self._segment(i, segs[i], bar, stats)
        finally:
            bar.close()
        write_json_atomic(dem / STATE, {"input_hash": h, "status": "liggghts_done", "np": self.np, "stats": stats})
        return stats

    def _segment(self, i: int, seg: tuple[int, int], bar, stats: dict) -> None:
        """One segment: deck, LIGGGHTS, then its restart file renamed to the step it ends at."""
        p, dem = self.plan, self.dem
        start, end = seg
        deck = gen.build_deck(self.case, p, self.input_hash(), resume_from=self._start_segment(start), end_step=end,
                              walls=self.wall_style)
        (dem / gen.INPUT).write_text(deck.text)
        (dem / gen.RESTART_NEXT).unlink(missing_ok=True)
        rs = run_liggghts(dem, gen.INPUT, gen.LOG, gen.SCREEN, p, self.case["derived"]["total_mass_kg"],
                          np_=self.np, bar=bar)
        os.replace(dem / gen.LOG, dem / f"log.{start}-{end}.liggghts")
        os.replace(dem / gen.RESTART_NEXT, dem / restart_name(end))
        if i == len(segments(p)) - 1:
            shutil.copyfile(dem / restart_name(end), dem / "restart.final")
        stats["wall_s"] += rs.wall_s
        stats["rayleigh_fraction"] = rs.rayleigh_fraction or stats["rayleigh_fraction"]
        stats["hertz_fraction"] = max(rs.hertz_fraction or 0.0, stats["hertz_fraction"] or 0.0) or None
        stats["max_ke_per_mass"] = max(stats["max_ke_per_mass"], rs.max_ke_per_mass)
        stats["loop_times"] = list(stats["loop_times"]) + rs.loop_times
        stats["warnings"] = (list(stats["warnings"]) + rs.warnings)[:10]
        stats["n_warnings"] += len(rs.warnings)

    def particle_attrs(self, stats: dict) -> dict:
        """Root attributes of particles.h5 beside the provenance: units and every number of the run."""
        p, case = self.plan, self.case
        units = units_of(case)
        return {
            **units.attrs(), "frame": p.frame, "timestep_s": p.dt, "liggghts_seed": p.seeds[-1],
            "liggghts_seeds": list(p.seeds), "density_kg_m3": p.density, "n_grains": p.n_grains,
            "phases_per_cycle": p.phases_per_cycle, "cycles": p.cycles, "steps_per_cycle": p.steps_per_cycle,
            "dump_every": p.dump_every, "rayleigh_time_s": p.rayleigh_time,
            "timestep_fraction_rayleigh": p.timestep_fraction,
            "timestep_fraction_rayleigh_liggghts": float(stats.get("rayleigh_fraction") or float("nan")),
            "timestep_fraction_hertz_liggghts": float(stats.get("hertz_fraction") or float("nan")),
            "gamma": p.gamma, "plate_amplitude_m": p.amplitude, "plate_amplitude": p.amplitude / units.length_m,
            "vibration_start_step": p.pre_steps, "dem_wall_time_s": float(stats.get("wall_s") or 0.0),
            "mpi_ranks": int(stats.get("np") or self.np), "plan_json": canonical_json(p.to_attrs()),
            "walls": self.wall_style,
            "drive": ("box frame: static walls, body force z*(Gamma sin t - 1)" if p.frame == "box" else
                      "lab frame: walls moved by z_p = Gamma sin t; stored positions are z - z_p (box frame)"),
        }

    def _write(self, stats: dict, out: Writer) -> None:
        particles, case_file = self.outputs()
        if isinstance(self.case_source, (str, os.PathLike)):
            shutil.copyfile(self.case_source, out.file(case_file))
        else:
            out.text(case_file, case_toml(case_config(self.case)))
        with out.h5(particles, attrs=self.particle_attrs(stats)) as f:
            self.n_frames = ingest(f, self.dem, self.plan, units_of(self.case), bool(self.case["run"]["record_contacts"]),
                                   gen.DUMP, gen.PLATE, gen.PAIRS, gen.WALLS, creator_version=code_version(),
                                   euler_check=bool(self.case["run"]["euler_check"]))
        self.t_ingest = time.time()

    def _remove_dumps(self, stats: dict) -> None:
        dem = self.dem
        for name in (gen.DUMP, gen.PAIRS, gen.WALLS):
            (dem / name).unlink(missing_ok=True)
        for f in dem.glob(gen.VIRIAL + "*"):
            f.unlink()
        shutil.rmtree(dem / gen.PLATE, ignore_errors=True)
        shutil.rmtree(dem / EULER_DIR, ignore_errors=True)
        for f in dem.glob("restart.*.bin"):  # checkpoints; restart.final stays
            f.unlink()
        write_json_atomic(dem / STATE, {"input_hash": self.input_hash(), "status": "ingested", "np": self.np,
                                        "stats": stats})

    def _conclude(self, stats: dict) -> None:
        if not self.keep_dumps:
            self._remove_dumps(stats)
        p = self.plan
        summary = (f"dem: {p.n_grains} grains x {self.n_frames} frames, {p.frame} frame, LIGGGHTS "
                   f"{self.t_liggghts - self.t_start:.1f} s, ingest {self.t_ingest - self.t_liggghts:.1f} s, "
                   f"dt/t_Rayleigh = {p.timestep_fraction:.4f} (LIGGGHTS check: {stats.get('rayleigh_fraction')}), "
                   f"input hash {self.input_hash()}\n")
        append_text(self.out / "logs" / "dem.log", f"{time.strftime('%Y-%m-%d %H:%M:%S')} {summary}")
        self.log(f"wrote {self.outputs()[0]} ({summary.strip()})")


def run_dem(case, out, *, np: int = 1, keep_dumps: bool = False, force: bool = False,
            progress: bool | None = None, walls: str | None = None, log=None) -> Path:
    """Run one DEM case (a case file path or a case dict) into OUT/particles.h5 and return that path."""
    stage = DemStage(case, out, np=np, keep_dumps=keep_dumps, walls=walls, log=log)
    return stage.run(force=force, progress=progress).outputs[0]
