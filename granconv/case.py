"""The case file: one TOML scene for every stage, validated at load.

Schema is data (`SCHEMA`): section → key → `Field` (granconv.schema): the stage settings
declared here plus each model's parameters, read from its declaration
`continuum/models/<name>.py` (pure data, no solver import). Unknown keys are errors
(typos), every number has a range, and a bad value raises `InputError` with one
line naming the key, the value and the allowed range. `load_case` returns a plain
nested dict with every default filled in and the derived quantities in
`case["derived"]` (never read from the file).

Geometry (see README, "How a DEM case maps onto the continuum box"): the DEM box
is `box.width_mm` × `box.height_mm` (lid height) × `box.gap_mm`; the continuum box
is the same width and, with `continuum.height = "lid"`, the same height, or with
`"bed"` the settled bed height; its mean density is the slab's solid volume
fraction, total grain volume over the continuum box volume.
"""
from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path
from typing import Any

from granconv.errors import InputError
from granconv.schema import Field, check_value, choice, integer, invalid, number
from granconv.units import Units
from continuum.models import declarations
from continuum.models.base import parameter_values

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")  # always .fullmatch: "$" also matches before a final "\n"
DESCRIPTION_MAX = 2000


SOLVER_SETTINGS: dict[str, dict[str, Field]] = {
    "drive": {
        "gamma": number(3.0, 0.0, 20.0, "dimensionless peak acceleration Γ = Aω²/g"),
        "frequency_hz": number(25.0, 0.5, 500.0, "vibration frequency f = ω/2π"),
    },
    "box": {
        "width_mm": number(80.0, 0.0, 10000.0, "inner width W (x)", lo_open=True),
        "height_mm": number(80.0, 0.0, 10000.0, "inner height to the rigid lid (z)", lo_open=True),
        "gap_mm": number(1.2, 0.0, 1000.0, "slab thickness between front and back plates (y)", lo_open=True),
    },
    "grains": {
        "diameter_mm": number(1.0, 0.01, 100.0, "mean grain diameter d"),
        "size_spread": number(0.1, 0.0, 0.5, "relative half-width of the uniform diameter distribution", hi_open=True),
        "density_kg_m3": number(2500.0, 10.0, 30000.0, "material density"),
        "youngs_modulus_pa": number(1.0e7, 5.0e6, 1.0e12, "Young's modulus (LIGGGHTS needs > 5e6 Pa)"),
        "poisson_ratio": number(0.3, 0.0, 0.5, "Poisson ratio", hi_open=True),
        "restitution": number(0.9, 0.05, 1.0, "grain-grain coefficient of restitution"),
        "wall_restitution": number(0.9, 0.05, 1.0, "grain-wall coefficient of restitution"),
        "friction": number(0.5, 0.0, 2.0, "grain-grain Coulomb friction coefficient"),
        "wall_friction": number(0.5, 0.0, 2.0, "grain-wall Coulomb friction coefficient"),
    },
    "fill": {
        "n_grains": integer(None, 10, 2_000_000, "number of grains (give this or layers)", optional=True),
        "layers": number(None, 0.5, 2000.0, "fill height in grain layers (give this or n_grains)", optional=True),
        "packing_fraction": number(0.8, 0.3, 0.91, "settled packing (area fraction in a monolayer slab, volume fraction otherwise)"),
    },
    "run": {
        "settle_time_s": number(0.5, 0.0, 100.0, "settling time after insertion, before vibration"),
        "cycles": integer(200, 1, 1_000_000, "vibration cycles after settling"),
        "transient_cycles": integer(20, 0, 1_000_000, "cycles skipped by averaging as transient"),
        "phases_per_cycle": integer(16, 1, 1024, "evenly spaced dump phases per cycle"),
        "seed": integer(1, 0, 2**31 - 1, "random seed (mapped to a LIGGGHTS prime > 10000)"),
        "timestep_fraction": number(0.15, 0.001, 2.0, "DEM step as a fraction of the Rayleigh time"),
        "frame": choice("box", "box", "lab", doc="vibrate by modulated gravity (box) or a moving mesh (lab)"),
        "record_contacts": Field(bool, True, doc="dump per-contact forces for the contact stress (most of the pressure in a dense bed)"),
        "euler_check": Field(bool, False, doc="also record LIGGGHTS's own fix ave/euler cell averages (box frame)"),
    },
    "cg": {
        "kernel": choice("lucy", "lucy", "gaussian", doc="coarse-graining kernel"),
        "width_d": number(2.0, 0.0, 50.0, "kernel width in mean grain diameters", lo_open=True),
        "nx": integer(None, 2, 4096, "grid cells across (default: continuum.nx)", optional=True),
        "nz": integer(None, 2, 4096, "grid cells up (default: continuum.nz)", optional=True),
        "phase_bins": integer(None, 1, 1024, "phase bins (default: run.phases_per_cycle)", optional=True),
        "density_floor": number(0.01, 0.0, 1.0, "volume fraction below which v is masked", lo_open=True),
    },
    "continuum": {
        "mean_density": number(None, 0.0, 1.0, "mean solid fraction (default: from the fill)", lo_open=True, optional=True),
        "height": choice("lid", "lid", "bed", doc="continuum box height: DEM lid height or settled bed height"),
        "nx": integer(32, 2, 4096, "grid cells across"),
        "nz": integer(32, 2, 4096, "grid cells up"),
        "cycles": integer(20, 1, 1_000_000, "periods integrated (converge = off); otherwise the fewest periods before a criterion may end the run"),
        "average_cycles": integer(5, 1, 1_000_000, "last periods used for the averages"),
        "phase_bins": integer(16, 1, 1024, "phase bins of the phase-resolved output"),
        "integrator": choice("auto", "auto", "imex", "explicit", "explicit-rk2", "auto-rk2",
                             doc="time stepper (auto: explicit SSP-RK3, IMEX only where the viscous limit binds; "
                                 "auto-rk2: the same with SSP-RK2 explicit steps)"),
        "cfl": number(0.4, 0.0, 1.0, "Courant number of the adaptive step", lo_open=True),
        "x_boundary": choice("wall", "wall", "periodic", doc="side walls (no slip) or periodic in x (nx = 1: a 1D column)"),
        "perturbation": number(0.0, 0.0, 0.5, "relative amplitude of a smooth seeded initial density perturbation"),
        "converge": choice("auto", "auto", "periodic", "stationary", "off",
                           doc="criterion that ends a solve: auto = periodic or stationary, whichever is met first "
                               "(capped at max_cycles); off = exactly `cycles` periods (the criteria are still evaluated)"),
        "max_cycles": integer(400, 1, 1_000_000, "cap on the periods of a solve that runs until converged"),
        "periodic_tol": number(1e-6, 0.0, 1.0, "periodic: largest period-to-period change of the cycle-mean fields and "
                               "net row mass flux, relative to the field's scale", lo_open=True),
        "stationary_tol": number(0.05, 0.0, 1.0, "stationary: standard error of the mean flow (psi) relative to its "
                                 "maximum", lo_open=True),
        "accelerator": choice("none", "none", "anderson",
                              doc="periodic-orbit accelerator of the period map (none = plain stepping)"),
    },
}



def _with_models(settings: dict[str, dict[str, Field]]) -> dict[str, dict[str, Field]]:
    """The stage settings plus each model's parameters in the table its declaration names
    (first in a table shared with stage settings: model A's T, R, chi, b in [continuum])."""
    params: dict[str, dict[str, Field]] = {}
    for name, decl in declarations().items():
        table = params.setdefault(decl.SECTION, {})
        for key, fld in decl.PARAMETERS.items():
            if key in table or key in settings.get(decl.SECTION, {}):
                raise InputError(f"model {name}: case key {decl.SECTION}.{key} is declared twice")
            table[key] = fld
    schema = {s: {**params.pop(s, {}), **fields} for s, fields in settings.items()}
    return {**schema, **params}


SCHEMA: dict[str, dict[str, Field]] = _with_models(SOLVER_SETTINGS)
TOP_LEVEL = {"name", "description"}


def validate(raw: dict, source: str = "case") -> dict:
    """Check a raw case dict against SCHEMA; return the full case with defaults and `derived`."""
    if not isinstance(raw, dict):
        raise InputError(f"{source}: top level must be a table")
    for k in raw:
        if k not in SCHEMA and k not in TOP_LEVEL:
            allowed = ", ".join(sorted(TOP_LEVEL | set(SCHEMA)))
            raise InputError(f"case: unknown key {k!r} (typo?); allowed: {allowed}")
    name = raw.get("name", Path(source).stem if source != "case" else "case")
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise invalid("name", name, why="allowed: 1-64 characters of letters, digits, '_', '-', '.', starting with a letter or digit (no '/' or '..')")
    if ".." in name:
        raise invalid("name", name, why="allowed: no '..' in a case name")
    desc = raw.get("description", "")
    check_text("description", desc, DESCRIPTION_MAX)
    case: dict[str, Any] = {"name": name, "description": desc}
    for section, fields in SCHEMA.items():
        given = raw.get(section, {})
        if not isinstance(given, dict):
            raise InputError(f"case: [{section}] must be a table, got {given!r}")
        for k in given:
            if k not in fields:
                raise InputError(f"case: unknown key {section}.{k} (typo?); allowed: {', '.join(fields)}")
        case[section] = {k: check_value(f"{section}.{k}", given.get(k, f.default), f)
                         for k, f in fields.items()}
    _cross_checks(case)
    case["derived"] = derive(case)
    for decl in declarations().values():
        check = getattr(decl, "check_case", None)
        if check is not None:
            check(parameter_values(decl, case), case)
    return case


def check_text(key: str, text, max_len: int) -> None:
    """Free text: a string of printable characters (newlines and tabs allowed), no lone surrogates,
    at most max_len characters, so that every writer (TOML, HDF5 attributes, HTML) can carry it."""
    ok = isinstance(text, str) and len(text) <= max_len and all(
        ch in "\n\t" or (ch.isprintable() and not 0xD800 <= ord(ch) <= 0xDFFF) for ch in text)
    if not ok:
        shown = text if not isinstance(text, str) or len(text) <= 40 else text[:40] + "..."
        raise invalid(key, shown, why=f"allowed: a string of at most {max_len} printable characters "
                                      "(newlines and tabs allowed)")


def _cross_checks(case: dict) -> None:
    fill, box, g, run, cont = case["fill"], case["box"], case["grains"], case["run"], case["continuum"]
    if (fill["n_grains"] is None) == (fill["layers"] is None):
        raise InputError("case: fill needs exactly one of fill.n_grains or fill.layers")
    dmax = g["diameter_mm"] * (1 + g["size_spread"])
    for key in ("width_mm", "height_mm"):
        if box[key] < 3 * dmax:
            raise invalid(f"box.{key}", box[key], why=f"allowed: at least 3 largest grain diameters ({3 * dmax:g} mm)")
    if box["gap_mm"] < dmax:
        raise invalid("box.gap_mm", box["gap_mm"], why=f"allowed: at least the largest grain diameter ({dmax:g} mm)")
    if run["transient_cycles"] >= run["cycles"]:
        raise invalid("run.transient_cycles", run["transient_cycles"],
                   why=f"allowed: fewer than run.cycles ({run['cycles']})")
    if cont["converge"] != "off" and cont["max_cycles"] < cont["cycles"]:
        raise invalid("continuum.max_cycles", cont["max_cycles"],
                      why=f"allowed: at least continuum.cycles ({cont['cycles']})")
    if cont["average_cycles"] > cont["cycles"]:
        raise invalid("continuum.average_cycles", cont["average_cycles"],
                   why=f"allowed: at most continuum.cycles ({cont['cycles']})")


def _is_monolayer(case: dict) -> bool:
    return case["box"]["gap_mm"] < 2 * case["grains"]["diameter_mm"]


def grain_count(case: dict) -> int:
    """Grains to insert: fill.n_grains, or fill.layers turned into a count at fill.packing_fraction."""
    fill = case["fill"]
    if fill["n_grains"] is not None:
        return int(fill["n_grains"])
    n = _grains_from_layers(case)
    cap = SCHEMA["fill"]["n_grains"]
    if not cap.contains(n):  # the same cap whichever way the fill is given
        raise invalid("fill.layers", fill["layers"], why=f"it gives {n} grains; allowed: a fill of "
                      f"{int(cap.lo)} to {int(cap.hi)} grains (the range of fill.n_grains)")
    return n


def _grains_from_layers(case: dict) -> int:
    fill, box, g = case["fill"], case["box"], case["grains"]
    d, s, phi = g["diameter_mm"], g["size_spread"], fill["packing_fraction"]
    if _is_monolayer(case):  # one row of disks per layer: area W·d·φ over the mean disk area
        per_layer = box["width_mm"] * d * phi / (math.pi / 4 * d**2 * (1 + s**2 / 3))
    else:
        per_layer = box["width_mm"] * box["gap_mm"] * d * phi / (math.pi / 6 * d**3 * (1 + s**2))
    return max(1, int(round(per_layer * fill["layers"])))


def settled_bed_height_mm(case: dict, n: int) -> float:
    """Height of n settled grains at fill.packing_fraction (capped at the lid)."""
    box, g, phi = case["box"], case["grains"], case["fill"]["packing_fraction"]
    d, s = g["diameter_mm"], g["size_spread"]
    if _is_monolayer(case):
        h = n * math.pi / 4 * d**2 * (1 + s**2 / 3) / (box["width_mm"] * phi)
    else:
        h = n * math.pi / 6 * d**3 * (1 + s**2) / (box["width_mm"] * box["gap_mm"] * phi)
    return min(h, box["height_mm"])


def derive(case: dict) -> dict:
    """Quantities that follow from the case: units, paper-unit box, grain count, mean density."""
    u = Units(case["drive"]["frequency_hz"])
    box, g, cont = case["box"], case["grains"], case["continuum"]
    n = grain_count(case)
    d, s = g["diameter_mm"], g["size_spread"]
    grain_volume = n * math.pi / 6 * d**3 * (1 + s**2)  # mm³; E[D³] = d³(1+s²) for D uniform on d(1±s)
    bed_h = settled_bed_height_mm(case, n)
    Hc = box["height_mm"] if cont["height"] == "lid" else bed_h
    mean_density = cont["mean_density"] or grain_volume / (box["width_mm"] * Hc * box["gap_mm"])
    if mean_density >= 1:
        raise InputError(f"case: the fill gives a mean solid fraction {mean_density:.3g} >= 1 in the "
                         "continuum box; allowed: fewer grains or a larger box")
    return {
        "n_grains": n,
        "grain_volume_mm3": grain_volume,
        "total_mass_kg": grain_volume * 1e-9 * g["density_kg_m3"],
        "bed_height_mm": bed_h,
        "aspect_ratio_bed": bed_h / box["width_mm"],
        "aspect_ratio_box": box["height_mm"] / box["width_mm"],
        "continuum_width": u.length(box["width_mm"] * 1e-3),
        "continuum_height": u.length(Hc * 1e-3),
        "mean_density": mean_density,
        "cg_nx": case["cg"]["nx"] or cont["nx"],
        "cg_nz": case["cg"]["nz"] or cont["nz"],
        "cg_phase_bins": case["cg"]["phase_bins"] or case["run"]["phases_per_cycle"],
        **u.attrs(),
    }


def read_toml(path: str | Path, what: str = "case file") -> dict:
    """Parse a TOML file (data only, nothing evaluated); every problem becomes a one-line InputError."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{what} {p}: not found")
    try:
        text = p.read_text(encoding="utf-8")  # TOML is UTF-8 whatever the locale
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{what} {p}: unreadable ({e.__class__.__name__})") from None
    if not text.strip():
        raise InputError(f"{what} {p}: empty")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{what} {p}: not valid TOML ({e})") from None


def load_case(path: str | Path) -> dict:
    """Read and validate a case file; every problem becomes a one-line InputError."""
    return validate(read_toml(path), source=str(path))


def case_config(case: dict) -> dict:
    """The case without its derived part: what is hashed and stored as `case_json`."""
    return {k: v for k, v in case.items() if k != "derived"}


def with_overrides(case: dict, overrides: dict | None) -> dict:
    """A new validated case with dotted keys replaced, e.g. {"continuum.T": 12.0, "drive.gamma": 1.3}."""
    if not overrides:
        return case
    raw = copy.deepcopy(case_config(case))
    for key, value in overrides.items():
        parts = key.split(".")
        if len(parts) != 2 or parts[0] not in raw or not isinstance(raw[parts[0]], dict):
            raise InputError(f"override {key!r}: not a dotted case key of the form section.key")
        if parts[1] not in raw[parts[0]]:
            raise InputError(f"override {key!r}: unknown key {parts[1]!r} in [{parts[0]}]")
        raw[parts[0]][parts[1]] = value
    return validate(raw)


def units_of(case: dict) -> Units:
    return Units(case["drive"]["frequency_hz"])

