"""DEM stage: real (tiny) LIGGGHTS runs through the CLI, plus the pure pieces.

Budget: well under 4 minutes on a loaded 2-core box (the lab-frame run here and the shared box-frame
run of tests/conftest.py, ~5 s each, and killed runs with their reruns).
"""
from __future__ import annotations

import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.helpers.cli import EXAMPLES, ROOT, assert_one_line_error, run_cli
from tests.helpers.dem import TINY, tiny_case

HAVE_LIGGGHTS = shutil.which("liggghts") is not None


# ---------------------------------------------------------------- pure pieces

def test_plan_step_is_exact_fraction_of_cycle_and_below_rayleigh():
    from granconv.case import load_case
    from dem_cases.params import plan, rayleigh_time

    case = load_case(EXAMPLES / "default.toml")
    p = plan(case)
    assert p.steps_per_cycle % p.phases_per_cycle == 0
    assert p.dump_every * p.phases_per_cycle == p.steps_per_cycle
    assert math.isclose(p.dt * p.steps_per_cycle, 1 / case["drive"]["frequency_hz"], rel_tol=1e-12)
    assert p.dt <= case["run"]["timestep_fraction"] * p.rayleigh_time * (1 + 1e-12)
    assert p.pre_steps % p.steps_per_cycle == 0
    r = 0.5e-3 * (1 - case["grains"]["size_spread"] / 7 * 6)  # smallest of 7 classes
    assert math.isclose(p.rayleigh_time, rayleigh_time(r, 2500.0, 1e7, 0.3), rel_tol=1e-9)


def test_seeds_are_distinct_primes_above_10000():
    from dem_cases.params import _is_prime, liggghts_seeds

    for s in (0, 1, 2, 12345, 2**31 - 1):
        seeds = liggghts_seeds(s, 9)
        assert len(set(seeds)) == 9
        assert all(10000 < x < 2**31 and _is_prime(x) for x in seeds)
    assert liggghts_seeds(1, 9) != liggghts_seeds(2, 9)


def test_dump_reader_rejects_changing_atom_count(tmp_path):
    from granconv.errors import InputError
    from dem_cases.dumpread import read_dump

    def frame(step, rows):
        head = (f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{len(rows)}\nITEM: BOX BOUNDS ff ff ff\n"
                "0 1\n0 1\n0 1\nITEM: ATOMS id x\n")
        return head + "".join(f"{i} {x}\n" for i, x in rows)

    f = tmp_path / "d.txt"
    f.write_text(frame(0, [(2, 0.5), (1, 0.25)]) + frame(10, [(1, 0.3), (2, 0.6)]))
    d = read_dump(f)
    assert d.data.shape == (2, 2, 2) and d.col("id")[0].tolist() == [1, 2]  # sorted by id
    assert d.col("x")[1].tolist() == [0.3, 0.6]
    f.write_text(frame(0, [(1, 0.5), (2, 0.25)]) + frame(10, [(1, 0.3)]))
    with pytest.raises(InputError, match="constant atom count"):
        read_dump(f)


# ---------------------------------------------------------------- bad input

@pytest.mark.parametrize("patch, fragments", [
    ('frame = "box"', ["run.frame", "'sideways'"]),
    ("cycles = {cycles}", ["run.cycles", "-4"]),
    ("gamma = 3.0", ["drive.gamma", "25"]),
])
def test_bad_case_rejected_one_line(tmp_path, patch, fragments):
    text = TINY.format(frame="box", cycles=3, contacts="false")
    bad = {'frame = "box"': 'frame = "sideways"', "cycles = {cycles}": "cycles = -4",
           "gamma = 3.0": "gamma = 25.0"}[patch]
    text = text.replace(patch.format(cycles=3), bad)
    f = tmp_path / "bad.toml"
    f.write_text(text)
    proc = run_cli("dem", f, "--out", tmp_path / "o")
    assert_one_line_error(proc, *fragments)
    assert not (tmp_path / "o" / "particles.h5").exists()


def test_bad_np_rejected(tmp_path):
    proc = run_cli("dem", tiny_case(tmp_path), "--out", tmp_path / "o", "--np", "0")
    assert_one_line_error(proc, "--np", "0")


def test_walls_flag_is_checked_and_hashed_only_when_it_changes_the_run(tmp_path):
    """--walls: primitive walls cannot move (lab frame: one-line error); the default of a frame keeps
    the frame's hash; box-frame meshes are another run, so another hash."""
    lab, box = tiny_case(tmp_path, frame="lab"), tiny_case(tmp_path, frame="box")

    def input_hash(case, *extra):
        p = run_cli("dem", case, "--out", tmp_path / "o", "--input-hash", *extra)
        assert p.returncode == 0, p.stderr
        return p.stdout.strip()

    assert_one_line_error(run_cli("dem", lab, "--out", tmp_path / "o", "--walls", "primitive"),
                          "--walls", "primitive", "lab")
    assert input_hash(lab, "--walls", "mesh") == input_hash(lab)
    assert input_hash(box, "--walls", "primitive") == input_hash(box) != input_hash(box, "--walls", "mesh")


def test_missing_liggghts_explained(tmp_path):
    proc = run_cli("dem", tiny_case(tmp_path), "--out", tmp_path / "o",
                   env={"GRANCONV_LIGGGHTS": str(tmp_path / "no-such-liggghts")})
    assert_one_line_error(proc, "LIGGGHTS", "apt-get install liggghts")


# ---------------------------------------------------------------- real runs

@pytest.fixture(scope="module")
def runs(tmp_path_factory, tiny_dem_run):
    """Tiny real runs of the same case: lab frame (mesh walls moving), box frame with the lab frame's
    mesh walls (static; `--walls mesh`), so that both settle to the same packing and differ only in how
    the vibration is applied, and the box frame's default run (primitive walls; tests/conftest.py).
    """
    assert HAVE_LIGGGHTS, "LIGGGHTS not installed: run `make setup`"
    tmp = tmp_path_factory.mktemp("dem")
    case = tiny_case(tmp, frame="lab", contacts="true")
    proc = run_cli("dem", case, "--out", tmp / "lab", "--keep-dumps", timeout=300)
    assert proc.returncode == 0, proc.stderr
    box_case, box, _, _ = tiny_dem_run  # the box-frame run of the same case, shared (tests/conftest.py)
    mesh = run_cli("dem", box_case, "--out", tmp / "box_mesh", "--walls", "mesh", "--quiet", timeout=300)
    assert mesh.returncode == 0, mesh.stderr
    return {"lab": (case, tmp / "lab", proc), "box": (box_case, box, None), "box_mesh": (box_case, tmp / "box_mesh", mesh)}


def test_particles_h5_layout_and_grain_count(runs):
    case, d, _ = runs["box"]
    with h5py.File(d / "particles.h5") as f:
        assert tuple(f["h5md"].attrs["version"]) == (1, 1)
        pos = f["particles/all/position/value"][:]
        vel = f["particles/all/velocity/value"][:]
        ids = f["particles/all/id"][:]
        rad = f["particles/all/radius"][:]
        W, Y, H = f["particles/all/box/edges/value"][0]
        phase = f["observables/phase/value"][:]
        cyc = f["observables/cycle/value"][:]
        assert f.attrs["n_grains"] == 200 and f.attrs["frame"] == "box"
        assert f.attrs["liggghts_seed"] > 10000
        # LIGGGHTS' own check/timestep/gran agrees with the step we chose
        assert abs(f.attrs["timestep_fraction_rayleigh_liggghts"] - f.attrs["timestep_fraction_rayleigh"]) < 1e-4
        L = f.attrs["unit_length_m"]
    assert pos.shape == (3 * 8, 200, 3) and vel.shape == pos.shape
    assert sorted(ids.tolist()) == ids.tolist() and len(set(ids.tolist())) == 200  # grain count conserved
    assert np.isfinite(pos).all() and np.isfinite(vel).all()
    # box frame, origin at the inner lower-left-front corner, grains inside the walls (overlap < 5 % of r)
    for ax, edge in enumerate((W, Y, H)):
        assert (pos[..., ax] - rad >= -0.05 * rad).all() and (pos[..., ax] + rad <= edge + 0.05 * rad).all()
    assert math.isclose(W * L, 15e-3, rel_tol=1e-9) and math.isclose(H * L, 20e-3, rel_tol=1e-9)
    assert np.allclose(np.diff(phase[:8]), 2 * np.pi / 8) and cyc.tolist() == sorted(cyc.tolist())
    assert np.allclose(rad * L, np.clip(rad * L, 0.45e-3, 0.55e-3))  # ±10 % spread
    assert rad.std() > 0


def test_lab_plate_motion_has_requested_amplitude_and_frequency(runs):
    from scipy.optimize import curve_fit

    case, d, _ = runs["lab"]
    with h5py.File(d / "particles.h5") as f:
        t = f["observables/plate_z/time"][:]
        zp = f["observables/plate_z/value"][:]
        assert f.attrs["frame"] == "lab"
    # the plate position measured from LIGGGHTS' mesh dumps, fitted with A sin(w t + phi) + c
    (A, w, phi, c), _ = curve_fit(lambda t, A, w, phi, c: A * np.sin(w * t + phi) + c, t, zp, p0=(2.5, 0.97, 0, 0))
    gamma = abs(A) * w**2  # Γ = A ω² / g, in paper units
    assert abs(gamma - 3.0) / 3.0 < 0.01, gamma
    assert abs(w - 1.0) < 0.01, w  # ω = 1 in paper units: the requested 25 Hz


def test_h5md_opens_in_mdanalysis_with_the_same_positions(runs):
    import MDAnalysis as mda

    _, d, _ = runs["lab"]
    with h5py.File(d / "particles.h5") as f:
        pos = f["particles/all/position/value"][:]
        phase = f["observables/phase/value"][:]
    u = mda.Universe.empty(pos.shape[1], trajectory=False)
    u.load_new(str(d / "particles.h5"), format="H5MD", convert_units=False)
    assert len(u.trajectory) == len(pos)
    for k, ts in enumerate(u.trajectory):
        assert np.array_equal(ts.positions, pos[k].astype(np.float32))
        assert ts.data["phase"] == phase[k]


def test_vectorised_reader_equals_mdanalysis_on_the_same_dump(runs):
    from dem_cases.dumpread import read_dump, read_dump_mdanalysis

    _, d, _ = runs["box"]
    dump = d / "dem" / "dump.particles"
    ours = read_dump(dump)
    steps, ids, pos, vel, rad = read_dump_mdanalysis(dump)
    assert np.array_equal(steps, ours.steps)
    assert np.array_equal(ids, ours.col("id")[0].astype(int))
    # MDAnalysis: float32 and shifted by the box lower bounds; reproduce exactly that
    mine = (ours.cols("x", "y", "z").astype(np.float32).astype(np.float64) - ours.box_lo[:, None, :]).astype(np.float32)
    assert np.array_equal(mine, pos)
    assert np.array_equal(ours.cols("vx", "vy", "vz").astype(np.float32), vel)
    assert np.array_equal(ours.col("radius"), rad)


def test_box_and_lab_frames_agree_on_the_tiny_case(runs):
    """Same settled packing, same walls; the bed's centre of mass vs phase must match across frames."""
    com = {}
    for frame, run in (("lab", "lab"), ("box", "box_mesh")):
        with h5py.File(runs[run][1] / "particles.h5") as f:
            pos = f["particles/all/position/value"][:]
            vel = f["particles/all/velocity/value"][:]
            d = 2 * f["particles/all/radius"][:].mean()
        com[frame] = (pos[..., 2].mean(axis=1), vel[..., 2].mean(axis=1))
    # frame 0 is the identical settled state: identical in both frames
    assert abs(com["lab"][0][0] - com["box"][0][0]) < 1e-6 * d
    dz = np.abs(com["lab"][0] - com["box"][0])
    dv = np.abs(com["lab"][1] - com["box"][1])
    # first cycle, before inelastic impacts amplify round-off (the frames differ by the mesh's half-step lag):
    # a sign error in the plate shift would be ~2Γ = 6 length units ≈ 2.4 d
    assert dz[:8].max() < 0.01 * d, dz[:8]
    assert dv[:8].max() < 0.01 * np.abs(com["box"][1]).max(), dv[:8]
    # afterwards the trajectories decorrelate (chaos), but the bed's flight stays the same to a fraction of d
    assert dz.max() < 0.3 * d, dz


def test_contacts_recorded_and_balance_the_weight_at_rest(runs):
    _, d, _ = runs["box"]
    with h5py.File(d / "particles.h5") as f:
        c = f["contacts"]
        o = c["wall/offsets"][:]
        wf = c["wall/force"][o[0]:o[1]]
        wall = c["wall/wall"][o[0]:o[1]]
        po = c["pair/offsets"][:]
        i, j = c["pair/i"][po[0]:po[1]], c["pair/j"][po[0]:po[1]]
        br = c["pair/branch"][po[0]:po[1]]
        rad = f["particles/all/radius"][:]
        ids = f["particles/all/id"][:]
    # frame 0: the settled bed at t = 0 (body force exactly -1): the walls carry its weight
    weight = (4 / 3 * np.pi * rad**3).sum()  # paper force units: volume x 1 (density) x 1 (g)
    assert abs(wf[:, 2].sum() / weight - 1) < 0.15, wf[:, 2].sum() / weight
    assert wf[wall == 0, 2].min() >= 0  # bottom plate pushes up on grains
    assert len(set(zip(np.minimum(i, j), np.maximum(i, j)))) == len(i)  # each pair once
    r = dict(zip(ids.tolist(), rad.tolist()))
    dist = np.linalg.norm(br, axis=1)
    assert (dist <= np.array([r[a] + r[b] for a, b in zip(i, j)]) * 1.001).all()  # branch = touching centres


def test_up_to_date_output_is_skipped(runs, tmp_path):
    case, d, _ = runs["box"]
    before = (d / "particles.h5").stat().st_mtime_ns
    proc = run_cli("dem", case, "--out", d)
    assert proc.returncode == 0 and "up to date" in proc.stderr
    assert (d / "particles.h5").stat().st_mtime_ns == before


def _start_and_kill(case: Path, out: Path, ready) -> None:
    """Start `granconv dem`, wait until `ready(dem_dir)` holds, then SIGKILL the wrapper."""
    proc = subprocess.Popen([sys.executable, "-m", "granconv.cli", "dem", str(case), "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    t0 = time.time()
    while time.time() - t0 < 180:
        if ready(out / "dem"):
            break
        if proc.poll() is not None:
            pytest.fail("the run ended before it could be killed")
        time.sleep(0.1)
    else:
        proc.kill()
        pytest.fail("the run never reached the kill point")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    log = out / "dem" / "log.liggghts"
    time.sleep(1.0)  # LIGGGHTS dies with its parent (PR_SET_PDEATHSIG): the log stops growing
    size = log.stat().st_size
    time.sleep(1.0)
    assert log.stat().st_size == size
    assert not (out / "particles.h5").exists()
    assert not list(out.glob("*.h5"))


def _vibrating(dem: Path) -> bool:
    """The log says vibration has begun (a log replaced between segments reads as "not yet", not an error:
    the poll can find the file and lose it before it reads it)."""
    try:
        return "GRANCONV_STAGE vibrate" in (dem / "log.liggghts").read_text(errors="replace")
    except FileNotFoundError:
        return False


def _settling(dem: Path) -> bool:
    """The first segment (insertion and settling) is running: no restart file of this run exists yet.
    (From the start of vibration on there always is one: the segments start from restart files.)"""
    log = dem / "log.liggghts"
    return log.is_file() and not _vibrating(dem) and not list(dem.glob("restart.*.bin"))


@pytest.mark.parametrize("when", ["early", "after_checkpoints"])
def test_killed_run_leaves_no_readable_output_and_rerun_completes(tmp_path, when):
    """SIGKILL before any restart file (settling) or mid-vibration after two: no particles.h5; the
    rerun restarts cleanly (no checkpoint yet) or resumes."""
    case = tiny_case(tmp_path, frame="box", cycles=8, name=f"kill_{when}")
    out = tmp_path / "run"
    if when == "early":
        _start_and_kill(case, out, _settling)
    else:  # restart files every cycle here; wait for two of them
        _start_and_kill(case, out, lambda dem: _vibrating(dem) and len(list(dem.glob("restart.*.bin"))) >= 2)
    rerun = run_cli("dem", case, "--out", out, "--quiet", timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert ("restarting the DEM cleanly" if when == "early" else "resuming from its restart") in rerun.stderr, rerun.stderr
    with h5py.File(out / "particles.h5") as f:
        steps = f["particles/all/position/step"][:]
        pos = f["particles/all/position/value"][:]
        assert pos.shape == (8 * 8, 200, 3) and np.isfinite(pos).all()
        assert len(set(np.diff(steps).tolist())) == 1  # every phase of every cycle exactly once
        assert f["particles/all/id"].shape == (200,)


def test_too_large_timestep_is_a_one_line_blow_up(tmp_path):
    text = TINY.format(frame="box", cycles=2, contacts="false").replace(
        "phases_per_cycle = 8", "phases_per_cycle = 8\ntimestep_fraction = 2.0")
    f = tmp_path / "blow.toml"
    f.write_text(text)
    proc = run_cli("dem", f, "--out", tmp_path / "o", "--quiet", timeout=300)
    assert proc.returncode == 3, proc.stderr
    assert "Traceback" not in proc.stderr
    assert any(w in proc.stderr for w in ("blow-up", "lost particles")), proc.stderr
    assert not (tmp_path / "o" / "particles.h5").exists()


def test_a_dem_case_runs_from_python_without_the_cli(tiny_dem_run):
    from dem_cases import DemStage, run_dem
    from granconv.artifacts import read_record
    from granconv.case import load_case

    case, run, path, messages = tiny_dem_run  # made by run_dem in the test process, no CLI
    assert path == run / "particles.h5" and messages
    rec = read_record(path)
    assert rec["stage"] == "dem" and rec["input_hash"] == DemStage(case, run).input_hash()
    with h5py.File(path) as f:
        assert f["particles/all/position/value"].shape[1] == 200
    assert (run / "case.toml").read_text() == case.read_text()
    again = []
    assert run_dem(load_case(case), run, log=again.append) == path  # a case dict, same case
    assert "up to date" in again[-1]


def test_wall_contacts_read_from_either_wall_dump():
    """The primitive walls' per-grain dump (id + fx fy fz per wall) and the meshes' local dump give the
    same (wall id, grain id, force) rows for the same contacts; a wall touches a grain where its force is not 0."""
    from dem_cases.generate import FACES
    from dem_cases.ingest import wall_contacts

    per_grain = np.zeros((3, 1 + 3 * len(FACES)))
    per_grain[:, 0] = [7, 9, 12]                     # grain ids (the dump is sorted by id)
    per_grain[0, 1:4] = [0.1, 0.0, 2.0]              # grain 7 on the bottom (wall 0)
    per_grain[0, 13:16] = [0.0, 0.5, 0.0]            # ... and on the front plate (wall 4)
    per_grain[2, 10:13] = [-1.0, 0.0, 0.25]          # grain 12 on the right wall (wall 3); grain 9 touches none
    cols = ["id"] + [f"f_force_w[{k}]" for _ in FACES for k in (1, 2, 3)]
    wall, gid, force = wall_contacts(cols, per_grain)
    assert wall.tolist() == [0, 3, 4] and gid.tolist() == [7, 12, 7]
    assert np.array_equal(force, [[0.1, 0.0, 2.0], [-1.0, 0.0, 0.25], [0.0, 0.5, 0.0]])
    local = np.array([[0, 1, 7, 0.1, 0.0, 2.0], [3, 0, 12, -1.0, 0.0, 0.25], [4, 1, 7, 0.0, 0.5, 0.0]])
    wall_m, gid_m, force_m = wall_contacts([f"c_cwall[{k}]" for k in range(1, 7)], local)
    assert wall_m.tolist() == wall.tolist() and gid_m.tolist() == gid.tolist() and np.array_equal(force_m, force)


def test_box_frame_contacts_use_primitive_walls_and_record_every_face(runs):
    """Contacts recorded in the box frame: primitive walls (no mesh in the deck), and the settled bed at
    rest touches the bottom, both side walls and both plates (wall ids 0, 2, 3, 4, 5) in frame 0."""
    _, d, _ = runs["box"]
    deck = (d / "dem" / "in.vibrated_bed").read_text()
    assert "primitive" in deck and "mesh/surface" not in deck and "store_force yes" in deck
    with h5py.File(d / "particles.h5") as f:
        assert f.attrs["walls"] == "primitive"
        o = f["contacts/wall/offsets"][:]
        touched = set(f["contacts/wall/wall"][o[0]:o[1]].tolist())
    assert {0, 2, 3, 4, 5} <= touched and 1 not in touched, touched   # the lid (1) is above the bed
    with h5py.File(runs["box_mesh"][1] / "particles.h5") as f:
        assert f.attrs["walls"] == "mesh"
