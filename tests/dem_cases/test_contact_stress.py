"""Total stress σ = σᵏ + σᶜ from a real (tiny) LIGGGHTS run: a settled packing and the box virial.

One ~5-20 s LIGGGHTS run of a bed at rest (Γ = 0, frictionless walls, so the walls carry no
weight by friction): its horizontally averaged σ_zz must be the weight of the grains above
(hydrostatic), and the recorded contact lists must reproduce LIGGGHTS' own whole-box pair
virial (compute pressure ... virial), frame by frame.
"""
from __future__ import annotations

import h5py
import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from granconv.fields import read_fields

from tests.helpers.cli import run_cli_here
from tests.helpers.dem import TINY, edited

# the tiny case at rest (Γ = 0) with frictionless walls; record_contacts is left out: recorded by default
SETTLED = edited(TINY.format(frame="box", cycles=3, contacts="false"), [
    ('name = "tiny"', 'name = "settled"'), ("gamma = 3.0", "gamma = 0.0"),
    ("diameter_mm = 1.0\n", "diameter_mm = 1.0\nwall_friction = 0.0\n"), ("record_contacts = false\n", "")],
    # a narrow kernel (cut-off 2 d) leaves a bed interior beyond one cut-off of the bottom and the surface
    "[cg]\nwidth_d = 1.0\n")


@pytest.fixture(scope="module")
def settled(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("settled")
    case = tmp / "settled.toml"
    case.write_text(SETTLED)
    proc = run_cli_here("dem", case, "--out", tmp / "run", "--quiet")
    assert proc.returncode == 0, proc.stderr
    proc = run_cli_here("cg", tmp / "run" / "particles.h5", "--out", tmp / "run" / "fields.h5")
    assert proc.returncode == 0, proc.stderr
    return tmp / "run"


def test_contact_lists_reproduce_the_liggghts_pair_virial(settled):
    with h5py.File(settled / "particles.h5") as f:
        c = f["contacts"]
        vir = c["liggghts_pair_virial"][:]
        off, force, branch = c["pair/offsets"][:], c["pair/force"][:], c["pair/branch"][:]
    assert np.all(np.isfinite(vir))
    for k in range(len(off) - 1):
        fk, bk = force[off[k]:off[k + 1]], branch[off[k]:off[k + 1]]
        ours = [np.sum(fk[:, 0] * bk[:, 0]), np.sum(fk[:, 2] * bk[:, 2]), np.sum(fk[:, 0] * bk[:, 2])]
        scale = abs(vir[k, 1])
        # dump local prints 6 significant digits: agreement to ~1e-5 of the trace
        assert np.allclose(ours, vir[k], rtol=0, atol=2e-4 * scale), (k, ours, vir[k])


def test_box_integral_of_the_contact_stress_is_the_virial_plus_the_walls(settled):
    """∫σᶜ dA·gap over the box = the frame mean of LIGGGHTS' pair virial plus the wall contacts' −f⊗b.

    xx and zz only: the mirror-image wall treatment makes σ_xz odd at every wall, so its box
    integral is not conserved (by design, docs/coarse_graining.md).
    """
    fs = read_fields(settled / "fields.h5")
    g = fs.grid
    with h5py.File(settled / "particles.h5") as f:
        gap = float(f["particles/all/box/edges/value"][0][1])
        c = f["contacts"]
        vir = c["liggghts_pair_virial"][:, :2]
        off, wf, wb = c["wall/offsets"][:], c["wall/force"][:], c["wall/branch"][:]
    used = range(int(fs.attrs["frames_used_first"]), int(fs.attrs["frames_used_last"]) + 1)
    expect = np.zeros(2)
    for k in used:
        a, b = off[k], off[k + 1]
        wall = -np.array([np.sum(wf[a:b, 0] * wb[a:b, 0]), np.sum(wf[a:b, 2] * wb[a:b, 2])])
        expect += (vir[k] + wall) / len(used)
    got = [fs.get("cycle_mean", f"sigma_c_{c}").sum() * g.dx * g.dz * gap for c in ("xx", "zz")]
    assert np.allclose(got, expect, rtol=2e-5, atol=0), (got, expect)


def test_settled_packing_is_hydrostatic(settled):
    """Horizontal mean of the total σ_zz = weight of the grains above, within error bars, inside the bed."""
    fs = read_fields(settled / "fields.h5")
    g = fs.grid
    assert fs.attrs["contact_stress"] == "yes"
    rho = fs.get("cycle_mean", "rho")
    szz = fs.get("cycle_mean", "sigma_zz")
    se = fs.groups["cycle_mean"]["sigma_zz_stderr"]
    # total = kinetic + contact, in the cycle mean and per phase
    assert np.allclose(szz, fs.get("cycle_mean", "sigma_kin_zz") + fs.get("cycle_mean", "sigma_c_zz"), rtol=1e-12, atol=0)
    assert np.allclose(fs.get("phase", "p"), fs.get("phase", "p_kin") + fs.get("phase", "p_c"), rtol=1e-12, atol=1e-14)
    r, s = rho.mean(axis=1), szz.mean(axis=1)
    s_se = np.sqrt(np.sum(np.asarray(se) ** 2, axis=1)) / g.nx  # independent cells: a lower bound on the error
    weight = -cumulative_trapezoid(r[::-1], g.z[::-1], initial=0.0)[::-1]  # ∫_z^H ρ dz' (g = 1, ρ_s = 1)
    cut = float(fs.attrs["cutoff"])
    bulk = np.median(r[r > 0.5 * r.max()])
    top = g.z[np.nonzero(r >= 0.9 * bulk)[0].max()]
    inside = (g.z >= cut) & (g.z <= top - cut)
    assert inside.sum() >= 8, inside.sum()
    err = np.abs(s - weight)[inside]
    # error bars: 3 standard errors of the mean profile, plus 0.2 % for the trapezoid rule on the kernel scale
    assert np.all(err <= 3 * s_se[inside] + 2e-3 * weight[inside]), np.c_[g.z[inside], s[inside], weight[inside], s_se[inside]]
    # the contact part carries it: a T from the kinetic pressure alone would miss nearly all of it
    p_kin, p = fs.get("cycle_mean", "p_kin"), fs.get("cycle_mean", "p")
    assert p_kin.sum() < 0.01 * p.sum()


def test_phase_blocks_average_to_the_phase_means(settled):
    """/phase_blocks (the bootstrap over cycles): cycle-weighted block means are the phase means."""
    fs = read_fields(settled / "fields.h5")
    with h5py.File(settled / "fields.h5") as f:
        g = f["phase_blocks"]
        n = g["cycles_per_block"][:]
        assert n.sum() == fs.attrs["n_cycles_used"] and g.attrs["stress"].startswith("total")
        for name in ("rho", "sigma_zz", "sigma_xz"):
            blocks = g[name][:].astype(float)
            mean = np.tensordot(n, blocks, axes=(0, 0)) / n.sum()
            ref = fs.get("phase", name)
            assert np.allclose(mean, ref, rtol=1e-5, atol=1e-6 * np.abs(ref).max()), name
