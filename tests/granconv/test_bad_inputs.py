"""The bad-input catalogue: every stage, many ways to get it wrong, one contract.

Each entry runs the real CLI on one bad input and checks: exit status 2, exactly one
stderr line naming the problem, no traceback, no file created or touched outside the
run directory, and nothing that existed before changed (SHA-256 of every file in the
sandbox, before and after). The sandbox holds the inputs, a run directory with files
from an "earlier run", and the working directory of the command.

Config files are data: one entry checks that a sweep value that looks like code is
rejected, never evaluated.
"""
from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from granconv.artifacts import atomic_h5
from granconv.case import case_config, load_case, validate

from tests.helpers.sandbox import DEFAULT, Sandbox, snapshot, write_fields, write_run_dir


def installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


@pytest.fixture
def sb(tmp_path):
    return Sandbox(tmp_path)


# ---------------------------------------------------------------- case files (granconv case)

@pytest.mark.parametrize("edit,frags", [
    ("[drive]\ngamma = 50.0", ("drive.gamma", "[0, 20]")),                      # Γ out of range
    ("[drive]\ngamma = nan", ("drive.gamma", "nan")),                           # NaN
    ("[box]\nwidth_mm = inf", ("box.width_mm", "inf")),                         # inf
    ("[box]\ngap_mm = -1.2", ("box.gap_mm", "-1.2")),                           # negative size
    ("[drive]\ngammma = 3.0", ("drive.gammma", "typo")),                        # typo'd key
    ("[run]\ncycles = \"many\"", ("run.cycles", "'many'")),                      # wrong type
    ("[run]\nframe = \"rotating\"", ("run.frame", "'box', 'lab'")),             # not a choice
])
def test_case_file_bad_values(sb, edit, frags):
    # the example's own sections are replaced by the bad one (TOML forbids a table twice)
    text = DEFAULT.read_text()
    sec = edit.split("]")[0] + "]"
    head, _, tail = text.partition(sec)
    rest = tail.split("\n[", 1)
    p = sb.file("bad.toml", head + edit + ("\n[" + rest[1] if len(rest) > 1 else "\n"))
    sb.check(["case", p], *frags)


def test_case_file_empty(sb):
    sb.check(["case", sb.file("empty.toml", "")], "empty.toml", "empty")


def test_case_file_not_toml(sb):
    sb.check(["case", sb.file("garbage.toml", b"\x00\xffnot = [toml")], "garbage.toml")


# ---------------------------------------------------------------- sweep files (granconv sweep)

SWEEP_CASES = {
    "gamma_range": ('[set]\n"drive.gamma" = 25.0\n', ("drive.gamma", "[0, 20]")),
    "gamma_nan_axis": ('[axes]\n"drive.gamma" = [1.0, nan]\n', ("case #2", "drive.gamma", "nan")),
    "width_inf_axis": ('[axes]\n"box.width_mm" = [inf]\n', ("box.width_mm", "inf")),
    "negative_width": ('[axes]\n"box.width_mm" = [30.0, -30.0]\n', ("box.width_mm", "-30")),
    "axis_typo_key": ('[axes]\n"drive.gama" = [1.0, 2.0]\n', ("'drive.gama'", "not a case key")),
    "axis_unknown_section": ('[axes]\n"shaker.gamma" = [1.0]\n', ("'shaker.gamma'", "not a case key")),
    "axis_over_name": ('[axes]\nname = ["a", "b"]\n', ("'name'", "not a case key")),
    "wrong_type_string": ('[axes]\n"box.width_mm" = ["wide"]\n', ("box.width_mm", "'wide'")),
    "wrong_type_float_seed": ('[axes]\n"run.seed" = [1, 1.5]\n', ("run.seed", "1.5")),
    "wrong_type_bool": ('[set]\n"drive.gamma" = true\n', ("drive.gamma", "True")),
    "axis_not_a_list": ('[axes]\n"run.seed" = 3\n', ("'run.seed'", "a list")),
    "axis_empty_list": ('[axes]\n"run.seed" = []\n', ("'run.seed'", "empty list")),
    "range_num_zero": ('[axes]\n"drive.gamma" = {start = 1.0, stop = 2.0, num = 0}\n', ("drive.gamma", "num")),
    "range_bad_keys": ('[axes]\n"drive.gamma" = {start = 1.0, end = 2.0, num = 3}\n', ("drive.gamma", "start, stop, num")),
    "zip_unequal": ('[[zip]]\n"box.width_mm" = [30.0, 60.0]\n"fill.layers" = [30]\n', ("zip #1", "unequal length")),
    "zip_label_unsafe": ('[[zip]]\nlabel = ["../x"]\n"box.width_mm" = [30.0]\n', ("zip #1", "label")),
    "key_twice": ('[set]\n"run.seed" = 1\n[axes]\n"run.seed" = [1, 2]\n', ("'run.seed'", "also given")),
    "duplicate_cases": ('[axes]\n"run.seed" = [2, 2]\n', ("identical",)),
    "top_level_typo": ('[axis]\n"run.seed" = [1, 2]\n', ("unknown key 'axis'", "typo")),
    "engine_typo": ('[engine]\ndem_rank = 2\n', ("engine.dem_rank",)),
    "engine_ranks_zero": ('[engine]\ndem_ranks = 0\n', ("engine.dem_ranks", "[1, 1024]")),
    "unknown_stage": ('stages = ["dem", "coarse"]\n', ("'coarse'",)),
    "transient_ge_cycles": ('[axes]\n"run.cycles" = [10]\n', ("run.transient_cycles", "fewer than run.cycles")),
    "fill_both": ('[set]\n"fill.n_grains" = 500\n', ("fill.n_grains", "fill.layers")),
    "overfull_box": ('[set]\n"fill.layers" = 2000\n"box.height_mm" = 30.0\n', ("mean solid fraction",)),
    "options_shell_word": ('[options]\ncg = ["--nx", "8; rm -rf /"]\n', ("options.cg", "single words")),
    "options_path_word": ('[options]\ndem = ["--out", "/etc"]\n', ("options.dem",)),
    "options_unknown_stage": ('[options]\nsolve_Q = ["--nx", "8"]\n', ("options.solve_Q", "unknown stage")),
    "sweep_name_dotdot": ('name = "../evil"\n', ("name", "'../evil'")),
    "sweep_name_absolute": ('name = "/tmp/evil"\n', ("name", "'/tmp/evil'")),
    "evaluated_string": ('[axes]\n"drive.gamma" = ["__import__(\'os\').system(\'touch EVALUATED\')"]\n', ("drive.gamma",)),
}


@pytest.mark.parametrize("key", list(SWEEP_CASES))
def test_sweep_file_bad(sb, key):
    body, frags = SWEEP_CASES[key]
    if body.startswith(("name", "stages")):
        p = sb.file("bad_sweep.toml", body + f'base = "{DEFAULT}"\n')
    else:
        p = sb.sweep(body)
    sb.check(["sweep", p, "--out", sb.run / "sweep"], "bad_sweep.toml", *frags)
    assert not (sb.run / "sweep").exists(), "nothing may be written before every case is valid"
    assert not any(sb.root.rglob("EVALUATED"))


def test_sweep_file_empty(sb):
    sb.check(["sweep", sb.file("bad_sweep.toml", ""), "--out", sb.run], "bad_sweep.toml", "empty")


def test_sweep_file_not_toml(sb):
    sb.check(["sweep", sb.file("bad_sweep.toml", "base = [unclosed\n"), "--out", sb.run], "not valid TOML")


def test_sweep_base_case_missing(sb):
    sb.check(["sweep", sb.file("bad_sweep.toml", 'base = "nowhere.toml"\n'), "--out", sb.run], "nowhere.toml", "not found")


def test_sweep_base_case_empty(sb):
    sb.file("empty_case.toml", "")
    sb.check(["sweep", sb.file("bad_sweep.toml", 'base = "empty_case.toml"\n'), "--out", sb.run],
             "empty_case.toml", "empty")


def test_sweep_base_case_with_typo(sb):
    base = sb.case("typo.toml", "[drive_section]\ngamma = 2.0\n")
    sb.check(["sweep", sb.file("bad_sweep.toml", 'base = "typo.toml"\n'), "--out", sb.run], "'drive_section'", "typo")


@pytest.mark.parametrize("name", ["../evil", "/etc/evil", "a/b"])
def test_sweep_base_case_name_unsafe(sb, name):
    text = DEFAULT.read_text().replace('name = "default"', f'name = "{name}"')
    sb.file("unsafe.toml", text)
    sb.check(["sweep", sb.file("bad_sweep.toml", 'base = "unsafe.toml"\n'), "--out", sb.run], "name", repr(name))


def test_sweep_out_is_a_file(sb):
    p = sb.sweep("")
    sb.check(["sweep", p, "--out", sb.run / "earlier.txt"], "earlier.txt", "not a directory")


@pytest.mark.parametrize("n", ["0", "-3"])
def test_sweep_workers_invalid(sb, n):
    sb.check(["sweep", sb.sweep(""), "--out", sb.run / "s", "--workers", n], "--workers", n)


def test_sweep_scheduler_malformed(sb):
    sb.check(["sweep", sb.sweep(""), "--out", sb.run / "s", "--scheduler", "my laptop"], "--scheduler", "'my laptop'",
             allowed=sb.run)


def test_sweep_scheduler_unreachable(sb):
    sb.check(["sweep", sb.sweep(""), "--out", sb.run / "s", "--scheduler", "tcp://127.0.0.1:9"],
             "tcp://127.0.0.1:9", "cannot connect", env={"DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s"},
             allowed=sb.run)


@pytest.mark.skipif(installed("dask_jobqueue"), reason="dask-jobqueue is installed: --scheduler slurm is usable")
def test_sweep_slurm_without_jobqueue(sb):
    sb.check(["sweep", sb.sweep(""), "--out", sb.run / "s", "--scheduler", "slurm"], "dask-jobqueue",
             allowed=sb.run)


def test_sweep_needs_out(sb):
    sb.check(["sweep", sb.sweep("")], "--out")


def test_status_not_a_sweep_dir(sb):
    sb.check(["sweep", "--status", sb.run], "sweep_state.json")


def test_status_corrupt_state(sb):
    (sb.run / "sweep_state.json").write_text('{"sweep": "x", "cases": {')
    sb.check(["sweep", "--status", sb.run], "sweep_state.json", "unreadable")


def _fill(path: Path) -> None:
    """Fill the file system holding `path` (a tiny tmpfs) to the last byte."""
    with open(path, "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
                f.flush()
        except OSError:
            pass


@pytest.fixture
def tiny_disk(tmp_path):
    """A 256 KiB tmpfs, filled up: a full disk (root only)."""
    d = tmp_path / "disk"
    d.mkdir()
    if os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(d)], capture_output=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        (d / "earlier.txt").write_text("earlier\n")
        _fill(d / "filler.bin")
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def test_sweep_full_disk_tmpfs(sb, tiny_disk):
    out = tiny_disk / "sweep"
    before = snapshot(tiny_disk)
    sb.check(["sweep", sb.sweep(""), "--out", out], "no space left", allowed=tiny_disk)
    assert all(snapshot(tiny_disk).get(p) == h for p, h in before.items())
    assert not list(tiny_disk.rglob(".*.part"))


@pytest.mark.skipif(not shutil.which("prlimit"), reason="prlimit (util-linux) not installed")
def test_sweep_file_size_quota(sb):
    # RLIMIT_FSIZE of 200 bytes: the first real write (sweep.toml) fails with EFBIG
    sb.check(["sweep", sb.sweep("# " + "padding " * 40 + "\n"), "--out", sb.run / "s"], "file too large",
             allowed=sb.run, cmd_prefix=["prlimit", "--fsize=200", "--"])
    assert not list((sb.run / "s").glob("**/*.toml")) if (sb.run / "s").exists() else True


# ---------------------------------------------------------------- dem

def _path_without_liggghts(tmp: Path) -> str:
    """A PATH that has the tools a stage needs but no liggghts (a temp dir of symlinks)."""
    b = tmp / "bin"
    b.mkdir()
    for tool in ("python3", "env", "stdbuf", "mpirun", "setpriv", "git"):
        w = shutil.which(tool)
        if w:
            (b / tool).symlink_to(w)
    return str(b)


def test_dem_liggghts_missing_from_path(sb, tmp_path):
    env = {"PATH": _path_without_liggghts(tmp_path), "GRANCONV_LIGGGHTS": ""}
    sb.check(["dem", DEFAULT, "--out", sb.run], "LIGGGHTS", "not found", env=env, allowed=sb.run)
    assert not (sb.run / "particles.h5").exists()


def test_sweep_liggghts_missing_from_path(sb, tmp_path):
    # checked before anything is written or started, not hours later when the DEM tasks run
    env = {"PATH": _path_without_liggghts(tmp_path), "GRANCONV_LIGGGHTS": ""}
    sb.check(["sweep", sb.sweep(""), "--out", sb.run / "s"], "LIGGGHTS", "not found", env=env)


def test_dem_bad_gamma(sb):
    text = DEFAULT.read_text().replace("gamma = 3.0", "gamma = -2.0")
    sb.check(["dem", sb.file("neg.toml", text), "--out", sb.run], "drive.gamma", "-2", allowed=sb.run)


def test_dem_np_zero(sb):
    sb.check(["dem", DEFAULT, "--out", sb.run, "--np", "0"], "--np", allowed=sb.run)


def test_dem_empty_case(sb):
    sb.check(["dem", sb.file("empty.toml", ""), "--out", sb.run], "empty", allowed=sb.run)


def test_dem_full_disk(sb, tiny_disk):
    sb.check(["dem", DEFAULT, "--out", tiny_disk / "case"], "no space left", allowed=tiny_disk)


def test_dem_truncated_dump(sb):
    """LIGGGHTS 'finished' but its dump is cut mid-frame: ingest refuses it, particles.h5 never appears."""
    from dem_cases import generate as gen
    from dem_cases.stage import STATE, DemStage
    from granconv.artifacts import write_json_atomic

    case = load_case(DEFAULT)
    dem = sb.run / "dem"
    dem.mkdir()
    write_json_atomic(dem / STATE, {"input_hash": DemStage(case, sb.run).input_hash(), "status": "liggghts_done",
                                    "np": 1, "stats": {}})
    n = case["derived"]["n_grains"]
    rows = "\n".join(f"{i} 1 0.01 0.0006 0.01 0 0 0 0.0005" for i in range(1, n // 2))
    (dem / gen.DUMP).write_text(f"ITEM: TIMESTEP\n1000\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ff ff ff\n"
                                f"0 0.03\n0 0.0012\n0 0.045\nITEM: ATOMS id type x y z vx vy vz radius\n{rows}\n{n // 2} 1 0.0")
    sb.file("default.toml", DEFAULT.read_text())
    # dem announces "ingesting only" on a status line first; the error itself is one line
    sb.check(["dem", sb.inp / "default.toml", "--out", sb.run], "dump.particles", "truncated", allowed=sb.run,
             status_prefix="granconv dem:")
    assert not (sb.run / "particles.h5").exists()


# ---------------------------------------------------------------- synthetic artifacts

def _particles(path: Path, case: dict, nan: bool = False) -> None:
    """A small particles.h5 in the shared H5MD layout (3 frames of 20 grains)."""
    P = case["run"]["phases_per_cycle"]
    F, N = 4 * P, 20                       # four whole cycles, evenly sampled
    rng = np.random.default_rng(0)
    pos = rng.uniform(0.5, 5.0, size=(F, N, 3))
    t = 2 * np.pi * np.arange(F) / P
    if nan:
        pos[1, 3, 0] = np.nan
    with atomic_h5(path, input_hash="f" * 64, case=case_config(case), stage="dem",
                   extra_attrs={**{k: v for k, v in case["derived"].items() if k.startswith("unit_")}}) as f:
        f.create_group("h5md").attrs["version"] = [1, 1]
        part = f.create_group("particles/all")
        box = part.create_group("box")
        box.attrs["dimension"] = 3
        box.create_dataset("edges", data=[case["derived"]["continuum_width"], 3.0, case["derived"]["continuum_height"]])
        for name, data in (("position", pos), ("velocity", np.zeros_like(pos))):
            g = part.create_group(name)
            g["step"], g["time"], g["value"] = np.arange(F) * 100, t, data
        part["id"] = np.arange(N)
        part["radius"] = np.full(N, 1.25)
        f["observables/phase/value"] = np.mod(t, 2 * np.pi)
        f["observables/cycle/value"] = np.arange(F) // P
        f["observables/plate_z/value"] = np.zeros(F)


def _other_case() -> dict:
    raw = {**case_config(load_case(DEFAULT))}
    raw["drive"] = {**raw["drive"], "gamma": 2.0}
    raw["name"] = "other"
    return validate(raw)


# ---------------------------------------------------------------- cg

def test_cg_empty_particles(sb):
    p = sb.file("particles.h5", b"")
    sb.check(["cg", p, "--out", sb.run / "fields.h5"], "particles.h5", "empty", allowed=sb.run)


def test_cg_corrupt_hdf5(sb):
    p = sb.file("particles.h5", b"\x89HDF\r\n\x1a\n" + os.urandom(3000))
    sb.check(["cg", p, "--out", sb.run / "fields.h5"], "particles.h5", allowed=sb.run)


def test_cg_truncated_particles(sb):
    full = sb.inp / "full.h5"
    _particles(full, load_case(DEFAULT))
    data = full.read_bytes()
    p = sb.file("particles.h5", data[: len(data) // 2])
    full.unlink()
    sb.check(["cg", p, "--out", sb.run / "fields.h5"], "particles.h5", allowed=sb.run)


def test_cg_not_h5md(sb):
    p = sb.inp / "particles.h5"
    with atomic_h5(p, input_hash="e" * 64, case=case_config(load_case(DEFAULT)), stage="dem") as f:
        f["something_else"] = np.zeros(3)
    sb.check(["cg", p, "--out", sb.run / "fields.h5"], "particles.h5", allowed=sb.run)


def test_cg_nan_positions(sb):
    p = sb.inp / "particles.h5"
    _particles(p, load_case(DEFAULT), nan=True)
    sb.check(["cg", p, "--out", sb.run / "fields.h5", "--transient-cycles", "0"], "particles.h5", allowed=sb.run)


def test_cg_bad_grid_option(sb):
    p = sb.inp / "particles.h5"
    _particles(p, load_case(DEFAULT))
    sb.check(["cg", p, "--out", sb.run / "fields.h5", "--nx", "-4"], "nx", allowed=sb.run)


# ---------------------------------------------------------------- solve / stability

@pytest.mark.parametrize("model", ["A", "B"])
def test_solve_bad_gamma(sb, model):
    text = DEFAULT.read_text().replace("gamma = 3.0", "gamma = inf")
    sb.check(["solve", model, sb.file("inf.toml", text), "--out", sb.run], "drive.gamma", allowed=sb.run)


def test_solve_unknown_model(sb):
    sb.check(["solve", "Q", DEFAULT, "--out", sb.run], "'Q'", allowed=sb.run)


def test_solve_grid_zero(sb):
    sb.check(["solve", "A", DEFAULT, "--out", sb.run, "--nx", "0"], "--nx", allowed=sb.run)


def test_solve_model_b_beta(sb):
    text = DEFAULT.read_text() + "\n[model_b]\nbeta = 1.5\n"
    sb.check(["solve", "B", sb.file("beta.toml", text), "--out", sb.run], "model_b.beta", allowed=sb.run)


def test_stability_negative_T(sb):
    text = DEFAULT.read_text().replace("T = 10.0", "T = -10.0")
    sb.check(["stability", "A", sb.file("negT.toml", text), "--out", sb.run], "continuum.T", allowed=sb.run)


# ---------------------------------------------------------------- fit

def test_fit_fields_from_another_case(sb):
    f = sb.inp / "fields.h5"
    write_fields(f, _other_case())
    sb.check(["fit", "A", f, "--case", DEFAULT, "--out", sb.run / "fit_A.json"], "fields.h5", allowed=sb.run)
    assert not (sb.run / "fit_A.json").exists()


def test_fit_corruptwrite_fields(sb):
    f = sb.file("fields.h5", os.urandom(2048))
    sb.check(["fit", "A", f, "--case", DEFAULT, "--out", sb.run / "fit_A.json"], "fields.h5", allowed=sb.run)


def test_fit_unknown_model(sb):
    f = sb.inp / "fields.h5"
    write_fields(f, load_case(DEFAULT))
    sb.check(["fit", "Z", f, "--case", DEFAULT, "--out", sb.run / "fit.json"], "'Z'", allowed=sb.run)


# ---------------------------------------------------------------- compare / report

def test_compare_missing_stage(sb):
    d = write_run_dir(sb, skip="solution_B.h5")
    sb.check(["compare", d, "--models", "A,B"], "solution_B.h5", allowed=sb.run)


def test_compare_solution_from_another_case(sb):
    d = write_run_dir(sb, case_for_solutions=_other_case())
    sb.check(["compare", d], "solution_", allowed=sb.run)
    assert not (d / "compare.json").exists()


def test_report_run_dir_missing(sb):
    sb.check(["report", sb.run / "nowhere", "--out", sb.run / "report"], "nowhere", allowed=sb.run)


def test_report_without_compare(sb):
    d = write_run_dir(sb)
    sb.check(["report", d, "--out", sb.run / "report"], "compare.json", allowed=sb.run)
