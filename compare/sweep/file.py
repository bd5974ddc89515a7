"""Sweep files: a base case plus axes (products and zips) → a list of validated, named cases.

A sweep file is TOML and is read as data only (nothing in it is ever evaluated):

    name = "aspect_ratio"                       # label of the sweep (safe name)
    base = "../../dem_cases/examples/default.toml"   # case file, relative to this file
                                                # ... or an inline [base] table holding a case
    stages = ["dem", "cg", "solve_A", ...]      # optional subset, default: all but solve_C
    report = true                               # end with `granconv report` (default true)
    seeds = [1, 2]                              # DEM + CG once per seed, fields combined (seed-to-seed errors)
    solve_at = "fit"                            # solve the models at the fitted parameters on the grid
                                                # they need (default; an unusable fit falls back to the
                                                # case values with a warning), or "case": case values/grid
    [set]        "run.cycles" = 100             # overrides applied to every case
    [axes]       "run.seed" = [1, 2, 3]         # each axis a list (or {start, stop, num});
                                                # the cases are the product of all axes ...
    [[zip]]      "box.width_mm" = [30, 60]      # ... and of each zip group, whose lists
                 "fill.layers"  = [30, 30]      # (equal length) vary together;
                 label = ["narrow", "wide"]     # optional names of its points in case names
    [engine]     dem_ranks = 1, retries = 1
    [options]    fit_A = ["--max-solves", "8"]  # extra arguments of a stage's CLI (single words)

Keys are dotted case keys `section.key` from `granconv.case.SCHEMA` (quoted, or
written as nested tables). Every expanded case is validated with
`granconv.case.validate` before anything runs, and named
`<sweep name>-<varied values or zip labels>-<hash8>` where hash8 is the start of the hash of its
full config: the name is a safe directory name (no '/', no '..').
"""
from __future__ import annotations

import copy
import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from granconv.artifacts import config_hash
from granconv.case import DESCRIPTION_MAX, NAME_RE, SCHEMA, case_config, check_text, read_toml, validate
from granconv.case_toml import case_toml
from granconv.errors import InputError

# stage → (stages it needs, if selected); order is the order of the chain
STAGE_ORDER = ("dem", "cg", "fit_A", "fit_B", "solve_A", "solve_B", "solve_C", "stability_A", "compare")
DEFAULT_STAGES = tuple(s for s in STAGE_ORDER if s != "solve_C")  # model C only when a sweep asks for it
TOP_KEYS = {"name", "description", "base", "stages", "report", "solve_at", "seeds", "set", "axes", "zip", "engine",
            "options"}
MAX_SEEDS = 16
SEED_STAGE = re.compile(r"(dem|cg)_seed(\d+)")  # patterns here are used with .fullmatch
SOLVE_AT = ("fit", "case")  # models solved at the fitted parameters (default) or at the case values
OPTION_RE = re.compile(r"[A-Za-z0-9_.,:=+-]{1,64}")  # one argv word: no spaces, quotes, '/' or shell syntax
ENGINE_KEYS = {"dem_ranks": (1, 1024), "retries": (0, 10)}
RANGE_KEYS = {"start", "stop", "num"}
MAX_CASES = 10000
SLURM_KEYS = {"queue", "account", "cores", "memory", "walltime", "processes", "jobs",
              "job_extra_directives", "job_script_prologue", "interface", "local_directory"}


@dataclass
class SweepCase:
    name: str                 # directory name: slug + hash8
    case: dict                # validated case (with derived)
    varied: dict              # dotted key → value for the axes of this case


@dataclass
class Sweep:
    path: Path
    name: str
    description: str
    stages: tuple
    report: bool
    dem_ranks: int
    retries: int
    cases: list = field(default_factory=list)
    slurm: dict = field(default_factory=dict)
    varied_keys: tuple = ()
    options: dict = field(default_factory=dict)   # stage → extra CLI arguments
    solve_at: str = "fit"                          # "fit" or "case" (see SOLVE_AT)
    seeds: tuple = ()                              # >= 2 seeds: dem and cg per seed, then `seeds` combines

    def task_stages(self) -> tuple:
        """The stages as run: with seeds, dem and cg once per seed (dem_seed1, cg_seed1, ...), then
        `seeds` combining the fields into the case's fields.h5; the other stages as selected."""
        if len(self.seeds) < 2:
            return self.stages
        out = []
        for st in self.stages:
            if st in ("dem", "cg"):
                out += [f"{st}_seed{k}" for k in self.seeds]
                if st == "cg":
                    out.append("seeds")
            else:
                out.append(st)
        return tuple(out)


def _err(path, msg: str) -> InputError:
    return InputError(f"sweep {path}: {msg}")


def _check_key(path, key: str, where: str) -> None:
    parts = key.split(".")
    if len(parts) != 2 or parts[0] not in SCHEMA or parts[1] not in SCHEMA[parts[0]]:
        if len(parts) == 2 and parts[0] in SCHEMA:
            allowed = ", ".join(f"{parts[0]}.{k}" for k in SCHEMA[parts[0]])
        else:
            allowed = "section.key with section one of " + ", ".join(SCHEMA)
        raise _err(path, f"{where} {key!r} is not a case key (typo?); allowed: {allowed}")


def _flatten(path, table: dict, where: str, prefix: str = "", ranges: bool = False) -> dict:
    """Nested or quoted-dotted keys → {"section.key": value}."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and not (ranges and v and set(v) <= RANGE_KEYS | {"step"}) \
                and "." not in k and not prefix:
            inner = _flatten(path, v, where, key, ranges)
        else:
            _check_key(path, key, where)
            inner = {key: v}
        for ik, iv in inner.items():  # "run.seed" and [..run] seed are the same key: given twice is an error
            if ik in out:
                raise _err(path, f"{where} {ik!r} is given twice (as a dotted key and in a [{ik.split('.')[0]}] "
                                 "table); allowed: each key once")
            out[ik] = iv
    return out


def _num(path, key, what, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _err(path, f"axis {key!r}: {what} = {v!r} is invalid; allowed: a finite number")
    return v


def _axis_values(path, key: str, v) -> list:
    """An axis's list of values: a non-empty array, or {start, stop, num} (evenly spaced)."""
    if isinstance(v, dict):
        if set(v) != RANGE_KEYS:
            raise _err(path, f"axis {key!r}: a range table needs exactly the keys start, stop, num; got {sorted(v)}")
        a, b = _num(path, key, "start", v["start"]), _num(path, key, "stop", v["stop"])
        n = v["num"]
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_CASES:
            raise _err(path, f"axis {key!r}: num = {n!r} is invalid; allowed: an integer in [1, {MAX_CASES}]")
        vals = [a] if n == 1 else [round(a + (b - a) * i / (n - 1), 12) for i in range(n)]
        if all(isinstance(x, int) for x in (a, b)) and all(float(x).is_integer() for x in vals):
            vals = [int(x) for x in vals]
        return vals
    if not isinstance(v, list):
        raise _err(path, f"axis {key!r} = {v!r} is invalid; allowed: a list of values or a table {{start, stop, num}}")
    if not v:
        raise _err(path, f"axis {key!r} is an empty list; allowed: at least one value")
    for x in v:
        if isinstance(x, (dict, list)):
            raise _err(path, f"axis {key!r}: value {x!r} is invalid; allowed: numbers, strings or booleans")
    return list(v)


def _set_key(raw: dict, key: str, value) -> None:
    sec, k = key.split(".")
    raw.setdefault(sec, {})
    if not isinstance(raw[sec], dict):
        raise InputError(f"case: [{sec}] must be a table, got {raw[sec]!r}")
    raw[sec][k] = value


def _fmt(v) -> str:
    if isinstance(v, bool):
        s = str(v).lower()
    elif isinstance(v, float):
        s = f"{v:.6g}"
    else:
        s = str(v)
    s = re.sub(r"[^A-Za-z0-9_.-]+", "", s.replace("+", ""))
    return s.replace("..", ".") or "x"


def _case_description(sweep_name: str, sweep_desc: str, labels: list, varied: dict) -> str:
    """E.g. 'tall case of sweep default (square and tall beds at Gamma = 3): box.width_mm = 20, ...'."""
    what = f"{' '.join(labels)} case" if labels else "case"
    about = f" ({sweep_desc})" if sweep_desc else ""
    return f"{what} of sweep {sweep_name}{about}: " + ", ".join(f"{k} = {_fmt(v)}" for k, v in varied.items())


def _slug(prefix: str, parts: list, h8: str) -> str:
    slug = "-".join([prefix, *parts])
    slug = re.sub(r"\.{2,}", ".", slug)[: 64 - 9].rstrip("-.")
    return f"{slug}-{h8}"


def _base_raw(path: Path, data: dict) -> tuple[dict, str]:
    if "base" not in data:
        raise _err(path, "no base case; give base = \"CASE.toml\" (relative to the sweep file) or a [base] table")
    b = data["base"]
    if isinstance(b, str):
        if not b.strip():
            raise _err(path, "base = \"\" is invalid; allowed: a case file path or a [base] table")
        bp = Path(b) if Path(b).is_absolute() else path.parent / b
        raw = read_toml(bp, "base case")
        return raw, str(raw.get("name", bp.stem))
    if isinstance(b, dict):
        return copy.deepcopy(b), str(b.get("name", data.get("name", path.stem)))
    raise _err(path, f"base = {b!r} is invalid; allowed: a case file path or a [base] table")


def _engine(path, data: dict) -> tuple[int, int, dict]:
    eng = data.get("engine", {})
    if not isinstance(eng, dict):
        raise _err(path, f"[engine] must be a table, got {eng!r}")
    for k in eng:
        if k not in ENGINE_KEYS and k != "slurm":
            raise _err(path, f"unknown key engine.{k} (typo?); allowed: {', '.join([*ENGINE_KEYS, 'slurm'])}")
    vals = {}
    for k, (lo, hi) in ENGINE_KEYS.items():
        v = eng.get(k, 1)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise _err(path, f"engine.{k} = {v!r} is invalid; allowed: an integer in [{lo}, {hi}]")
        vals[k] = v
    slurm = eng.get("slurm", {})
    if not isinstance(slurm, dict):
        raise _err(path, f"[engine.slurm] must be a table, got {slurm!r}")
    for k in slurm:
        if k not in SLURM_KEYS:
            raise _err(path, f"unknown key engine.slurm.{k} (typo?); allowed: {', '.join(sorted(SLURM_KEYS))}")
    return vals["dem_ranks"], vals["retries"], dict(slurm)


def _stages(path, data: dict) -> tuple:
    st = data.get("stages", list(DEFAULT_STAGES))
    if not isinstance(st, list) or not st or not all(isinstance(s, str) for s in st):
        raise _err(path, f"stages = {st!r} is invalid; allowed: a non-empty list of {', '.join(STAGE_ORDER)}")
    for s in st:
        if s not in STAGE_ORDER:
            raise _err(path, f"stage {s!r} is unknown; allowed: {', '.join(STAGE_ORDER)}")
    return tuple(s for s in STAGE_ORDER if s in st)


def _seeds(path, data: dict) -> tuple:
    v = data.get("seeds", [])
    if not isinstance(v, list) or len(v) > MAX_SEEDS or len(set(map(str, v))) != len(v) or not all(
            isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 2**31 for x in v):
        raise _err(path, f"seeds = {v!r} is invalid; allowed: a list of at most {MAX_SEEDS} distinct integers "
                         "in [0, 2^31)")
    if len(v) >= 2 and "cg" not in _stages(path, data):
        raise _err(path, "seeds needs the cg stage (the fields of the seeds are combined)")
    return tuple(v)


def _options(path, data: dict, stages: tuple) -> dict:
    """[options] stage = ["--flag", "value", ...]: extra arguments for a stage's CLI (argv words, never a shell)."""
    opts = data.get("options", {})
    if not isinstance(opts, dict):
        raise _err(path, f"[options] must be a table, got {opts!r}")
    out = {}
    for st, args in opts.items():
        if st not in STAGE_ORDER and st != "report":
            raise _err(path, f"options.{st}: unknown stage; allowed: {', '.join([*STAGE_ORDER, 'report'])}")
        if not isinstance(args, list) or not all(isinstance(a, str) and OPTION_RE.fullmatch(a) for a in args):
            raise _err(path, f"options.{st} = {args!r} is invalid; allowed: a list of single words "
                             "(letters, digits, _ . , : = + -)")
        _check_option_words(path, st, args)
        out[st] = list(args)
    return out


# stage → its `granconv` subcommand; options naming these destinations are refused: the sweep alone
# decides where every stage reads and writes (an option --out=.. once wrote the report outside the sweep)
CLI_OF = {"dem": "dem", "cg": "cg", "fit_A": "fit", "fit_B": "fit", "solve_A": "solve", "solve_B": "solve",
          "solve_C": "solve", "stability_A": "stability", "compare": "compare", "report": "report"}
LOCATION_DESTS = {"out", "case", "fit", "status", "docs", "input_hash"}
_NUMBER = re.compile(r"-?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _stage_parser(stage: str):
    import argparse
    import importlib

    from granconv.cli import SUBCOMMANDS

    module = dict((n, m) for n, m, _ in SUBCOMMANDS)[CLI_OF[stage]]
    p = argparse.ArgumentParser(add_help=False)
    importlib.import_module(module).add_arguments(p)
    return p


def _option_actions(parser, flag: str) -> list:
    """The parser's actions a flag word selects, as argparse would (exact, else a unique prefix)."""
    exact = parser._option_string_actions.get(flag)
    if exact is not None:
        return [exact]
    if not flag.startswith("--"):
        return []
    return list({id(a): a for o, a in parser._option_string_actions.items() if o.startswith(flag)}.values())


def _check_option_words(path, st: str, args: list) -> None:
    """Every option word is a flag of the stage (or a flag's value) that does not choose a location."""
    parser, wants_value = None, False
    for w in args:
        if w in (".", "..") or ".." in w or w.startswith("~"):
            raise _err(path, f"options.{st}: {w!r} looks like a path; allowed: options that name no file or "
                             "directory (the sweep decides where every stage reads and writes)")
        if wants_value or _NUMBER.fullmatch(w):
            if not wants_value:
                raise _err(path, f"options.{st}: {w!r} is not an option of this stage (a value without its flag)")
            wants_value = False
            continue
        if not w.startswith("-"):  # a stray positional would become one of the stage's own paths
            raise _err(path, f"options.{st}: {w!r} is not an option of this stage (a word without its flag); "
                             "allowed: --flag value or --flag=value")
        parser = parser or _stage_parser(st)
        flag = w.split("=", 1)[0]
        acts = _option_actions(parser, flag)
        if len(acts) != 1:
            known = sorted(o for o, a in parser._option_string_actions.items()
                           if o.startswith("--") and a.dest not in LOCATION_DESTS)
            raise _err(path, f"options.{st}: {flag!r} is {'ambiguous' if acts else 'not an option of this stage'}; "
                             f"allowed: {', '.join(known)}")
        if acts[0].dest in LOCATION_DESTS:
            raise _err(path, f"options.{st}: {flag!r} chooses a file or directory; allowed: options that name no "
                             "file or directory (the sweep decides where every stage reads and writes)")
        wants_value = "=" not in w and acts[0].nargs != 0


def _header(path, data: dict) -> tuple[str, str, bool, str]:
    """name, description, report, solve_at of a sweep file, checked."""
    for k in data:
        if k not in TOP_KEYS:
            raise _err(path, f"unknown key {k!r} (typo?); allowed: {', '.join(sorted(TOP_KEYS))}")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not NAME_RE.fullmatch(name) or ".." in name:
        raise _err(path, f"name = {name!r} is invalid; allowed: 1-64 letters, digits, '_', '-', '.' (no '/' or '..')")
    desc = data.get("description", "")
    try:
        check_text("description", desc, DESCRIPTION_MAX // 2)
    except InputError as e:
        raise _err(path, str(e).removeprefix("case: ")) from None
    report = data.get("report", True)
    if not isinstance(report, bool):
        raise _err(path, f"report = {report!r} is invalid; allowed: true or false")
    solve_at = data.get("solve_at", "fit")
    if solve_at not in SOLVE_AT:
        raise _err(path, f"solve_at = {solve_at!r} is invalid; allowed: {', '.join(map(repr, SOLVE_AT))}")
    return name, desc, report, solve_at


def _tables(path, data: dict) -> tuple[dict, dict, list]:
    """[set] (flattened), [axes] and the [[zip]] tables of a sweep file, checked for their shape."""
    sets = data.get("set", {})
    if not isinstance(sets, dict):
        raise _err(path, f"[set] must be a table, got {sets!r}")
    axes_t = data.get("axes", {})
    if not isinstance(axes_t, dict):
        raise _err(path, f"[axes] must be a table, got {axes_t!r}")
    zips_t = data.get("zip", [])
    if isinstance(zips_t, dict):
        zips_t = [zips_t]
    if not isinstance(zips_t, list) or not all(isinstance(z, dict) for z in zips_t):
        raise _err(path, "zip must be [[zip]] tables of equal-length lists")
    return _flatten(path, sets, "set key"), axes_t, zips_t


def _zip_axis(path, i: int, z: dict, seen: dict) -> tuple[list[dict], list | None]:
    """The points of zip #i+1 (a list of {key: value}) and its labels (or None)."""
    z = dict(z)
    lab = z.pop("label", None)
    flat = _flatten(path, z, f"zip #{i + 1} key", ranges=True)
    if not flat:
        raise _err(path, f"zip #{i + 1} is empty; allowed: at least one key with a list")
    lists = {k: _axis_values(path, k, v) for k, v in flat.items()}
    lens = {k: len(v) for k, v in lists.items()}
    if len(set(lens.values())) != 1:
        raise _err(path, f"zip #{i + 1}: lists of unequal length {lens}; allowed: equal lengths")
    for k in lists:
        if k in seen:
            raise _err(path, f"zip key {k!r} is also given in [{seen[k]}]; allowed: each key once")
        seen[k] = f"zip #{i + 1}"
    n = next(iter(lens.values()))
    if lab is not None and (not isinstance(lab, list) or len(lab) != n or not all(
            isinstance(x, str) and re.fullmatch(r"[A-Za-z0-9_]{1,24}", x) for x in lab)):
        raise _err(path, f"zip #{i + 1}: label = {lab!r} is invalid; allowed: a list of {n} short names "
                         "of letters, digits and '_'")
    return [{k: lists[k][j] for k in lists} for j in range(n)], lab


def _axes(path, axes_t: dict, zips_t: list, sets: dict) -> tuple[list[list[dict]], dict[int, list], dict]:
    """Product axes (each a list of {key: value} points), zip labels by axis index, where each key is given."""
    axes: list[list[dict]] = []
    seen: dict[str, str] = {k: "set" for k in sets}
    for key, v in _flatten(path, axes_t, "axis", ranges=True).items():
        if key in seen:
            raise _err(path, f"axis {key!r} is also given in [{seen[key]}]; allowed: each key once")
        seen[key] = "axes"
        axes.append([{key: x} for x in _axis_values(path, key, v)])
    labels: dict[int, list] = {}  # product-axis index → slug labels of a zip's points
    for i, z in enumerate(zips_t):
        points, lab = _zip_axis(path, i, z, seen)
        if lab is not None:
            labels[len(axes)] = lab
        axes.append(points)
    total = math.prod(len(a) for a in axes) if axes else 1
    if total > MAX_CASES:
        raise _err(path, f"{total} cases; allowed: at most {MAX_CASES}")
    return axes, labels, seen


def _make_case(path, idx: int, combo, axes, labels, base: dict, base_name: str, sets: dict, name: str,
               desc: str) -> SweepCase:
    """Case #idx+1 of the product: the base with the set keys and this combination of axis points."""
    varied = {k: v for point in combo for k, v in point.items()}
    slug_parts = []
    for ai, point in enumerate(combo):
        if ai in labels:
            slug_parts.append(labels[ai][axes[ai].index(point)])
        else:
            slug_parts += [f"{k.split('.')[1]}{_fmt(v)}" for k, v in point.items()]
    raw = copy.deepcopy(base)
    raw["name"] = base_name
    label = ", ".join(f"{k}={v!r}" for k, v in varied.items()) or "base"
    if varied:  # the base's description is of the base, not of this variation of it
        raw["description"] = _case_description(name, desc, [labels[ai][axes[ai].index(p)]
                                                           for ai, p in enumerate(combo) if ai in labels], varied)
    try:
        for k, v in {**sets, **varied}.items():
            _set_key(raw, k, v)
        case = validate(raw, source="case")
    except InputError as e:
        msg = str(e).removeprefix("case: ")
        raise _err(path, f"case #{idx + 1} ({label}): {msg}") from None
    cname = _slug(name, slug_parts, config_hash(case_config(case))[:8])
    if not NAME_RE.fullmatch(cname) or ".." in cname or "/" in cname:  # cannot happen; belt and braces
        raise _err(path, f"case #{idx + 1}: generated name {cname!r} is unsafe")
    case = validate({**case_config(case), "name": cname}, source="case")
    try:  # the case file the sweep will write must read back as this case: checked before anything is written
        case_toml(case_config(case))
    except InputError as e:
        raise _err(path, f"case #{idx + 1} ({label}): {e}") from None
    return SweepCase(name=cname, case=case, varied=varied)


def load_sweep(path: str | Path) -> Sweep:
    """Read, expand and validate a sweep file; any problem is one InputError line."""
    path = Path(path)
    data = read_toml(path, "sweep file")
    name, desc, report, solve_at = _header(path, data)
    stages = _stages(path, data)
    seeds = _seeds(path, data)
    dem_ranks, retries, slurm = _engine(path, data)
    base, base_name = _base_raw(path, data)
    if not isinstance(base, dict):
        raise _err(path, "base case must be a table")
    sets, axes_t, zips_t = _tables(path, data)
    axes, labels, seen = _axes(path, axes_t, zips_t, sets)
    sweep = Sweep(path=path, name=name, description=desc, stages=stages, report=report,
                  dem_ranks=dem_ranks, retries=retries, slurm=slurm, options=_options(path, data, stages),
                  varied_keys=tuple(k for a in axes for k in a[0]), solve_at=solve_at, seeds=seeds)
    if seeds and "run.seed" in seen:
        raise _err(path, f"run.seed is given in [{seen['run.seed']}] and as seeds = {list(seeds)}; allowed: one of them")
    if seeds:
        sets = {**sets, "run.seed": seeds[0]}
    names: dict[str, int] = {}
    for idx, combo in enumerate(itertools.product(*axes) if axes else [()]):
        sc = _make_case(path, idx, combo, axes, labels, base, base_name, sets, name, desc)
        if sc.name in names:
            label = ", ".join(f"{k}={v!r}" for k, v in sc.varied.items()) or "base"
            raise _err(path, f"cases #{names[sc.name] + 1} and #{idx + 1} ({label}) are identical; "
                             "allowed: distinct values on every axis")
        names[sc.name] = idx
        sweep.cases.append(sc)
    return sweep
