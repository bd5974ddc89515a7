"""Helpers for the coarse-graining tests: synthetic particles.h5 files and a plain direct-sum CG.

`write_particles` writes the H5MD layout of COMMON.md (what dem_cases produces);
`direct_sum` is the slow, obvious reference: every particle and each of its
mirror images evaluated at every grid cell, normalised over the grid.
"""
from __future__ import annotations

import math

import h5py
import numpy as np

from granconv.artifacts import canonical_json, config_hash
from granconv.case import case_config, validate

# 1 paper length unit (g/ω²) = 1 mm at this frequency, so mm and paper units coincide
FREQ_MM = math.sqrt(9.81 / 1e-3) / (2 * math.pi)
TWO_PI = 2 * math.pi
ROLL_BOX = 40.0  # width = height of roll_particles' box (paper units)


def synth_case(W=40.0, H=40.0, gap=1.0, d=1.0, n=100, cycles=6, transient=1, phases=16, cg=None,
               nx=20, nz=20, spread=0.0, contacts=False) -> dict:
    raw = {"name": "synth", "drive": {"gamma": 3.0, "frequency_hz": FREQ_MM},
           "box": {"width_mm": W, "height_mm": H, "gap_mm": gap},
           "grains": {"diameter_mm": d, "size_spread": spread},
           "fill": {"n_grains": int(n)},
           "run": {"cycles": cycles, "transient_cycles": transient, "phases_per_cycle": phases,
                   "record_contacts": contacts},
           "cg": dict(cg or {}), "continuum": {"nx": nx, "nz": nz}}
    return validate(raw)


def write_particles(path, case: dict, pos, vel, radius, *, time=None, phase=None, cycle=None,
                    box=None, contacts=None, ids=None, input_hash=None) -> None:
    """Write a particles.h5 (H5MD 1.1) with F frames of N grains; pos/vel (F, N, 3) in paper units."""
    pos = np.asarray(pos, float)
    F, N = pos.shape[:2]
    P = case["run"]["phases_per_cycle"]
    if time is None:
        time = TWO_PI * np.arange(F) / P
    time = np.asarray(time, float)
    if phase is None:
        phase = np.mod(time, TWO_PI)
    if cycle is None:
        cycle = np.floor(time / TWO_PI + 1e-9).astype(int)
    W = case["derived"]["continuum_width"]
    from granconv.units import Units
    u = Units(case["drive"]["frequency_hz"])
    if box is None:
        box = [u.length(case["box"]["width_mm"] * 1e-3), u.length(case["box"]["gap_mm"] * 1e-3),
               u.length(case["box"]["height_mm"] * 1e-3)]
    del W
    cfg = case_config(case)
    with h5py.File(path, "w") as f:
        f.attrs["input_hash"] = input_hash or config_hash({"synthetic": True, "case": cfg, "F": F, "N": N,
                                                            "pos0": float(pos.sum())})
        f.attrs["case_json"] = canonical_json(cfg)
        f.attrs["case_hash"] = config_hash(cfg)
        f.attrs["stage"] = "dem"
        f.attrs["frame"] = "box"
        f.attrs["n_grains"] = N
        f.attrs["density_kg_m3"] = case["grains"]["density_kg_m3"]
        for k, v in u.attrs().items():
            f.attrs[k] = v
        h = f.create_group("h5md")
        h.attrs["version"] = np.array([1, 1])
        h.create_group("author").attrs["name"] = "granconv tests"
        cr = h.create_group("creator")
        cr.attrs["name"] = "test_cg_helpers"
        cr.attrs["version"] = "0"
        a = f.create_group("particles/all")
        b = a.create_group("box")
        b.attrs["dimension"] = 3
        b.attrs["boundary"] = np.array([b"none"] * 3)
        b.create_dataset("edges", data=np.asarray(box, float))
        for name, arr in (("position", pos), ("velocity", np.asarray(vel, float))):
            g = a.create_group(name)
            g.create_dataset("step", data=np.arange(F) * 100)
            g.create_dataset("time", data=time)
            g.create_dataset("value", data=arr, chunks=(1, N, 3))
        if ids is None:
            a.create_dataset("id", data=np.arange(N))
        else:
            g = a.create_group("id")
            g.create_dataset("value", data=ids)
        a.create_dataset("radius", data=np.asarray(radius, float))
        for name, arr in (("phase", phase), ("cycle", cycle), ("plate_z", np.zeros(F))):
            g = f.create_group(f"observables/{name}")
            g.create_dataset("value", data=np.asarray(arr))
            g.create_dataset("time", data=time)
        if contacts is not None:
            c = f.create_group("contacts")
            for k, v in contacts.items():
                c.create_dataset(k, data=v)


def roll_particles(path, cycles=6, transient=1, P=16, omega=0.005, A=2.0, Rb=14.0, nx=20, nz=20,
                   phase_offset=0.0, times=None, cg=None):
    """A disk of grains (lattice, d = 1) turning slowly as a rigid roll while the whole bed bounces.

    r_i(t) = r0 + Rot(Ωt)(R_i − r0) + A sin t ẑ: oscillation velocity A ≫ roll velocity Ω·Rb,
    as in a vibrated bed. The Lagrangian drift is Ω × (r − r0); so is the Eulerian mean
    where the density is uniform.
    """
    W = H = ROLL_BOX
    xs = np.arange(0.5, W, 1.0)
    X, Z = np.meshgrid(xs, xs)
    x0, z0 = W / 2, H / 2
    sel = (X - x0) ** 2 + (Z - z0) ** 2 < Rb**2
    X, Z = X[sel], Z[sel]
    n = X.size
    case = synth_case(W=W, H=H, gap=1.0, d=1.0, n=n, cycles=cycles, transient=transient, phases=P,
                      nx=nx, nz=nz, cg=cg)
    t = TWO_PI * np.arange(cycles * P) / P + phase_offset if times is None else np.asarray(times)
    F = t.size
    pos, vel = np.empty((F, n, 3)), np.empty((F, n, 3))
    for k, tk in enumerate(t):
        th = omega * tk
        rx = math.cos(th) * (X - x0) - math.sin(th) * (Z - z0)
        rz = math.sin(th) * (X - x0) + math.cos(th) * (Z - z0)
        pos[k, :, 0], pos[k, :, 1], pos[k, :, 2] = x0 + rx, 0.5, z0 + rz + A * math.sin(tk)
        vel[k, :, 0], vel[k, :, 1], vel[k, :, 2] = -omega * rz, 0.0, omega * rx + A * math.cos(tk)
    write_particles(path, case, pos, vel, np.full(n, 0.5), time=t)
    return case, n


def lattice(W, H, a, d=None):
    """Square lattice of spacing a filling [0, W] x [0, H] with centres a/2 from the walls."""
    xs = np.arange(a / 2, W, a)
    zs = np.arange(a / 2, H, a)
    X, Z = np.meshgrid(xs, zs)
    return X.ravel(), Z.ravel()


def direct_sum(grid, kind, w, x, z, amounts, parity_x, parity_z):
    """Plain reference CG: Σ_i a_i φ̂_i(cell) with explicit mirror images, full grid per particle.

    parity_x/parity_z: sign of each amount's image across an x-wall / z-wall.
    """
    c = 2 * w if kind == "lucy" else 3 * w
    X, Z = np.meshgrid(grid.x, grid.z)
    W, H = grid.width, grid.height
    out = np.zeros((amounts.shape[1], grid.nz, grid.nx))
    sx, sz = np.asarray(parity_x, float), np.asarray(parity_z, float)
    for i in range(len(x)):
        total = np.zeros_like(X)
        parts = []
        for ix, xi, px in ((0, x[i], 1.0), (1, -x[i], None), (2, 2 * W - x[i], None)):
            for iz, zi, pz in ((0, z[i], 1.0), (1, -z[i], None), (2, 2 * H - z[i], None)):
                r2 = (X - xi) ** 2 + (Z - zi) ** 2
                if kind == "lucy":
                    q = np.sqrt(r2) / c
                    phi = np.where(q < 1, (1 + 3 * q) * (1 - q) ** 3, 0.0)
                else:
                    phi = np.where(r2 < c * c, np.exp(-r2 / (2 * w * w)), 0.0)
                sign = (sx if ix else 1.0) * (sz if iz else 1.0)
                parts.append((phi, sign))
                total += phi
        norm = total.sum() * grid.dx * grid.dz
        for phi, sign in parts:
            out += (amounts[i] * sign)[:, None, None] * phi[None] / norm
    return out
