"""Write a LIGGGHTS input deck (and the wall meshes) for one case from the templates.

Only this module and `templates/` know LIGGGHTS syntax. The deck is a pure function of
the case, the plan (`params.plan`) and the file names, so its hash is part of the stage's
input hash.
"""
from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from string import Template

from granconv.errors import InputError
from granconv.units import G_STANDARD

from dem_cases.euler import CELL_SIZE_RELATIVE, EULER_DIR
from dem_cases.params import RunPlan

# files inside CASE_DIR/dem/
INPUT = "in.vibrated_bed"
LOG = "log.liggghts"
SCREEN = "screen.txt"
DUMP = "dump.particles"
PAIRS = "dump.pairs"
WALLS = "dump.walls"
VIRIAL = "dump.virial"   # a resumed run writes dump.virial.<restart step> (fix ave/time cannot append)
PLATE = "plate"           # plate/bottom_<step>.stl
MESH_DIR = "mesh"
RESTART_PATTERN = "restart.*.bin"  # one file per segment boundary, named by its step
RESTART_NEXT = "restart.next.bin"  # what a segment writes; renamed to restart.<its end step>.bin once it succeeded
FACES = ("bottom", "lid", "left", "right", "front", "back")
# the box frame's primitive wall fix of each face (walls_box.in); a face's index in FACES is its wall id
PRIMITIVE_FIX = {"bottom": "wz0", "lid": "wz1", "left": "wx0", "right": "wx1", "front": "wy0", "back": "wy1"}
WALL_STYLES = ("primitive", "mesh")


def template_text(name: str) -> str:
    return resources.files("dem_cases").joinpath("templates", name).read_text()


def template_bundle() -> dict:
    """Every template's text (hashed into the stage's input hash)."""
    names = ["vibrated_bed.in", "walls_box.in", "walls_mesh.in", "drive_box.in", "drive_lab.in", "contacts.in", "contact_computes.in", "euler.in",
             "create.in", "resume.in", "insert.in", "settle.in", "vibrate.in", "wall_dump_mesh.in", "wall_dump_box.in"]
    return {n: template_text(n) for n in names}


def _fmt(x: float) -> str:
    return repr(float(x))


def _quads(W: float, Y: float, H: float) -> dict:
    """The six inner faces of the box as quads (counter-clockwise seen from inside)."""
    return {
        "bottom": [(0, 0, 0), (W, 0, 0), (W, Y, 0), (0, Y, 0)],
        "lid": [(0, 0, H), (0, Y, H), (W, Y, H), (W, 0, H)],
        "left": [(0, 0, 0), (0, Y, 0), (0, Y, H), (0, 0, H)],
        "right": [(W, 0, 0), (W, 0, H), (W, Y, H), (W, Y, 0)],
        "front": [(0, 0, 0), (0, 0, H), (W, 0, H), (W, 0, 0)],
        "back": [(0, Y, 0), (W, Y, 0), (W, Y, H), (0, Y, H)],
    }


def write_meshes(dem_dir: Path, p: RunPlan) -> None:
    """ASCII STL, one file per face, so wall contacts name their wall by mesh id."""
    d = dem_dir / MESH_DIR
    d.mkdir(parents=True, exist_ok=True)
    for name, q in _quads(p.width, p.gap, p.height).items():
        lines = [f"solid {name}"]
        for tri in ((q[0], q[1], q[2]), (q[0], q[2], q[3])):
            lines += ["  facet normal 0 0 0", "    outer loop"]
            lines += [f"      vertex {_fmt(a)} {_fmt(b)} {_fmt(c)}" for a, b, c in tri]
            lines += ["    endloop", "  endfacet"]
        lines.append(f"endsolid {name}")
        (d / f"{name}.stl").write_text("\n".join(lines) + "\n")


def wall_style(frame: str, walls: str | None = None) -> str:
    """The walls of a run: meshes in the lab frame (they move), primitive planes in the box frame unless
    `walls = "mesh"` (`granconv dem --walls`) asks for the lab frame's walls there too (then both frames
    settle identically). The one place both rules on `--walls` are checked (one-line InputError).

    Six meshes cost LIGGGHTS 1.3-1.6x the primitive planes (docs/dem.md, "Wall contacts from primitive
    walls"), and with `store_force yes` the planes give every grain-wall contact force too.
    """
    if walls not in (None, *WALL_STYLES):
        raise InputError(f"--walls = {walls!r} is invalid; allowed: one of {', '.join(WALL_STYLES)}")
    if frame == "lab" and walls == "primitive":
        raise InputError('--walls = "primitive" is invalid for run.frame = "lab": the lab frame moves its '
                         'walls, so they are meshes; allowed: mesh, or the box frame')
    return "mesh" if frame == "lab" else (walls or "primitive")


def _wall_dump_vars() -> dict:
    """The primitive walls' per-grain force columns, in wall-id order (FACES), for wall_dump_box.in."""
    cols = [f"f_force_{PRIMITIVE_FIX[face]}[{k}]" for face in FACES for k in (1, 2, 3)]
    return {"wall_force_columns": " ".join(cols), "wall_force_sum": "+".join(f"abs({c})" for c in cols),
            "wall_force_format": "%d" + " %.10g" * len(cols)}


@dataclass(frozen=True)
class Deck:
    text: str
    uses_mesh: bool


def build_deck(case: dict, p: RunPlan, input_hash: str, resume_from: str | None = None,
               end_step: int | None = None, restart_out: str = RESTART_NEXT, walls: str | None = None) -> Deck:
    """The LIGGGHTS input of one segment of the run: box or lab frame, contacts optional, walls as
    `wall_style(p.frame, walls)`.

    Without `resume_from` the segment creates the box, inserts and settles the grains and, if
    `end_step` lies beyond the settling (p.pre_steps), vibrates up to it; with `resume_from` (the
    restart file of the previous segment's end) it reads that instead and vibrates up to `end_step`,
    appending to the dumps. Every segment ends by writing `restart_out`.
    """
    end_step = p.pre_steps + p.vib_steps if end_step is None else end_step
    if resume_from is not None and p.frame == "lab":
        raise ValueError("lab-frame runs restart cleanly (the mesh phase is not in the restart file)")
    g = case["grains"]
    contacts = bool(case["run"]["record_contacts"])
    lab = p.frame == "lab"
    uses_mesh = wall_style(p.frame, walls) == "mesh"
    dmax = max(p.diameters)
    m = 2 * dmax + p.amplitude  # same domain in both frames (identical binning → identical settling)
    K = len(p.diameters)
    templates = "\n".join(
        f"fix pts{k} all particletemplate/sphere {p.seeds[k]} atom_type 1 density constant "
        f"{_fmt(g['density_kg_m3'])} radius constant {_fmt(p.diameters[k] / 2)}" for k in range(K))
    dist = " ".join(f"pts{k} {_fmt(1.0 / K)}" for k in range(K))
    v = {
        "case_name": case["name"], "frame": p.frame, "input_hash": input_hash,
        "dom_xlo": _fmt(-m), "dom_xhi": _fmt(p.width + m), "dom_ylo": _fmt(-m), "dom_yhi": _fmt(p.gap + m),
        "dom_zlo": _fmt(-m), "dom_zhi": _fmt(p.height + m), "skin": _fmt(p.skin),
        "youngs": _fmt(g["youngs_modulus_pa"]), "poisson": _fmt(g["poisson_ratio"]),
        "e_gg": _fmt(g["restitution"]), "e_gw": _fmt(g["wall_restitution"]),
        "mu_gg": _fmt(g["friction"]), "mu_gw": _fmt(g["wall_friction"]), "dt": _fmt(p.dt),
        "n_classes": K, "templates": templates, "dist_list": dist, "seed_dist": p.seeds[K],
        "seed_ins": p.seeds[K + 1], "g": _fmt(G_STANDARD),
        "ins_xlo": _fmt(0.0), "ins_xhi": _fmt(p.width),  # all_in yes keeps whole grains inside
        "ins_ylo": _fmt(0.0), "ins_yhi": _fmt(p.gap),
        "ins_zlo": _fmt(p.insert_zlo), "ins_zhi": _fmt(p.insert_zhi),
        "n_grains": p.n_grains, "ins_rate": _fmt(p.insert_per_batch / (p.insert_every * p.dt)),
        "ins_every": p.insert_every, "ins_vel": _fmt(p.insert_velocity),
        "thermo_every": p.thermo_every, "warn_fraction": _fmt(max(0.2, 1.05 * p.timestep_fraction)),
        "pre_steps": p.pre_steps, "vib_steps": p.vib_steps, "dump_every": p.dump_every,
        "dump_file": DUMP, "restart_out": restart_out,
        "end_step": end_step, "append": "yes" if resume_from else "no",
        "restart_file": resume_from or "",
        "segment": (f"from {resume_from}" if resume_from else "from scratch") + f" to step {end_step}",
        "width": _fmt(p.width), "gap": _fmt(p.gap), "height": _fmt(p.height), "mesh_dir": MESH_DIR,
        "gamma": _fmt(p.gamma), "omega": _fmt(p.omega), "amplitude": _fmt(p.amplitude),
        "period": _fmt(p.period), "plate_v0": _fmt(p.amplitude * p.omega),
        "pair_file": PAIRS, "wall_file": WALLS,
        "euler_dir": EULER_DIR, "euler_cell_relative": _fmt(CELL_SIZE_RELATIVE),
        "virial_file": VIRIAL + (f".{resume_from.split('.')[1]}" if resume_from else ""),
        "store_force": " store_force yes" if contacts else "",
        "wall_compute": ("compute cwall all wall/gran/local id force" if uses_mesh else
                         "# grain-wall contacts: the primitive walls store their force on each grain"),
        **_wall_dump_vars(),
    }
    sub = lambda name: Template(template_text(name)).substitute(v)  # noqa: E731
    v["start_block"] = sub("resume.in") if resume_from else sub("create.in")
    v["insert_block"] = "# resumed: grains come from the restart file" if resume_from else sub("insert.in")
    v["settle_block"] = "# resumed: insertion and settling were done before the restart" if resume_from else sub("settle.in")
    v["walls"] = sub("walls_mesh.in" if uses_mesh else "walls_box.in")
    v["wall_dump"] = sub("wall_dump_mesh.in" if uses_mesh else "wall_dump_box.in")
    v["drive"] = sub("drive_lab.in" if lab else "drive_box.in")
    v["contacts"] = sub("contacts.in") if contacts else "# contacts not recorded (run.record_contacts = false)"
    v["contact_computes"] = sub("contact_computes.in") if contacts else ""
    v["contacts"] += "\n" + (sub("euler.in") if case["run"]["euler_check"] else "# no fix ave/euler (run.euler_check = false)")
    v["plate_dump"] = (f"dump            plate all mesh/stl {p.dump_every} {PLATE}/bottom_*.stl bottom"
                       if lab else "# box frame: walls do not move")
    v["vibrate_block"] = (sub("vibrate.in") if end_step > p.pre_steps else
                          "# this segment ends with the settled bed (vibration starts from its restart file)")
    return Deck(Template(template_text("vibrated_bed.in")).substitute(v), uses_mesh)
