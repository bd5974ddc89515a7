"""Slow DEM physics checks (`make validate`): frames agree cycle-averaged; convection at Γ = 3, none at Γ = 0.8.

Each run is the default case geometry (761 grains, 30 d wide, 25 layers) for 60 cycles,
about 1.5–2 minutes of LIGGGHTS on one core.
"""
from __future__ import annotations


import h5py
import numpy as np
import pytest

from tests.helpers.cli import EXAMPLES, ROOT, run_cli

RECORD = ROOT / "docs" / "bench" / "dem_validate.json"


def _record(key, value):
    """Keep what the slow checks measured (docs/dem.md quotes it)."""
    import json

    from granconv.artifacts import write_json_atomic

    data = json.loads(RECORD.read_text()) if RECORD.is_file() else {}
    data[key] = value
    RECORD.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(RECORD, data)

pytestmark = pytest.mark.slow


def _case(tmp, frame, gamma=3.0):
    text = (EXAMPLES / "default.toml").read_text()
    text = text.replace('frame = "box"', f'frame = "{frame}"').replace("gamma = 3.0 ", f"gamma = {gamma} ")
    assert f'frame = "{frame}"' in text and f"gamma = {gamma}" in text
    p = tmp / f"slow_{frame}_{gamma}.toml"
    p.write_text(text.replace('name = "default"', f'name = "slow_{frame}_{str(gamma).replace(".", "p")}"'))
    return p


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dem_slow")
    out = {}
    for frame in ("box", "lab"):
        d = tmp / frame
        proc = run_cli("dem", _case(tmp, frame), "--out", d, "--quiet", timeout=1800)
        assert proc.returncode == 0, proc.stderr
        out[frame] = d / "particles.h5"
    return out


def _phase_profile(path, skip=10):
    """Cycle-averaged bed centre-of-mass height and rms grain speed per phase (box frame)."""
    with h5py.File(path) as f:
        pos = f["particles/all/position/value"][:]
        vel = f["particles/all/velocity/value"][:]
        cyc = f["observables/cycle/value"][:]
        P = int(f.attrs["phases_per_cycle"])
        d = 2 * f["particles/all/radius"][:].mean()
    keep = cyc >= skip
    z = pos[keep, :, 2].mean(axis=1).reshape(-1, P)
    v = np.sqrt((vel[keep] ** 2).sum(axis=2).mean(axis=1)).reshape(-1, P)
    return z.mean(axis=0), z.std(axis=0) / np.sqrt(len(z)), v.mean(axis=0), d


def test_box_and_lab_frames_agree_cycle_averaged(frames):
    from dem_cases.drift import binned_drift, wall_drift

    zb, seb, vb, d = _phase_profile(frames["box"])
    zl, sel, vl, _ = _phase_profile(frames["lab"])
    fb, fl = binned_drift(frames["box"], skip_cycles=10), binned_drift(frames["lab"], skip_cycles=10)
    wb, wl = wall_drift(frames["box"], skip_cycles=10), wall_drift(frames["lab"], skip_cycles=10)
    corr = np.corrcoef(fb["uz"].ravel(), fl["uz"].ravel())[0, 1]
    times = {}
    for fr in ("box", "lab"):
        with h5py.File(frames[fr]) as f:
            times[fr] = float(f.attrs["dem_wall_time_s"])
    _record("frames_default_60_cycles", {
        "max_phase_com_height_difference_d": float(np.abs(zb - zl).max() / d),
        "max_phase_rms_speed_difference_rel": float(np.abs(vb - vl).max() / vb.max()),
        "wall_drift_box_d_per_cycle": wb["wall"] / d, "wall_drift_box_se": wb["wall_se"] / d,
        "wall_drift_lab_d_per_cycle": wl["wall"] / d, "wall_drift_lab_se": wl["wall_se"] / d,
        "interior_drift_box_d_per_cycle": wb["interior"] / d, "interior_drift_lab_d_per_cycle": wl["interior"] / d,
        "binned_uz_correlation": float(corr),
        "uz_box_d_per_cycle": (fb["uz"] / d).round(4).tolist(), "uz_lab_d_per_cycle": (fl["uz"] / d).round(4).tolist(),
        "liggghts_wall_s_box": times["box"], "liggghts_wall_s_lab": times["lab"]})
    # the bed's flight over a cycle: same within 0.1 d at every phase
    assert np.abs(zb - zl).max() < 0.1 * d, (zb - zl) / d
    assert np.abs(vb - vl).max() < 0.1 * vb.max(), (vb, vl)
    # the mean flow: down at the walls in both frames, and the same binned field within its noise
    assert wb["wall"] < 0 and wl["wall"] < 0, (wb, wl)
    assert abs(wb["wall"] - wl["wall"]) < 3 * np.hypot(wb["wall_se"], wl["wall_se"]) + 0.05 * d, (wb, wl)
    assert corr > 0.5, (corr, fb["uz"], fl["uz"])


def test_convection_at_gamma_3_drifts_down_at_the_walls(frames):
    from dem_cases.drift import wall_drift

    w = wall_drift(frames["box"], skip_cycles=10)
    assert w["wall"] < -3 * w["wall_se"], w
    assert w["interior"] > w["wall"] + 3 * np.hypot(w["wall_se"], w["interior_se"]), w


def test_no_convection_below_onset(tmp_path):
    """Γ = 0.8 < 1: the bed never leaves the plate; the drift at the walls is nil (< 1 % of d per cycle)."""
    from dem_cases.drift import wall_drift

    proc = run_cli("dem", _case(tmp_path, "box", gamma=0.8), "--out", tmp_path / "g08", "--quiet", timeout=1800)
    assert proc.returncode == 0, proc.stderr
    w = wall_drift(tmp_path / "g08" / "particles.h5", skip_cycles=10)
    _record("gamma_0.8", {k: (v / w["diameter"] if k != "diameter" else v) for k, v in w.items()})
    assert abs(w["wall"]) < 0.01 * w["diameter"], w
