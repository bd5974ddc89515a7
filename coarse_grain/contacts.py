"""Contact stress σᶜ from per-contact forces (Goldhirsch 2010; Weinhart et al. 2012 for walls).

    σᶜ(r) = −(1/gap) Σ_contacts f_ij ⊗ b_ij ∫₀¹ φ̂(r − r_i − s b_ij) ds

f_ij is the force on grain i from j (or from a wall), b_ij the branch vector from
the centre of i to the centre of j (grain pairs, each pair listed once) or to the
contact point (walls). Compressive stress is positive (a repulsive contact has
f_ij ∥ −b_ij). The line integral uses Gauss–Legendre points, each deposited with
the exactly normalised kernel and mirror walls, so ∫σᶜ_xx dA·gap = −Σ f_x b_x
to round-off.

Layout read here (written by dem_cases/ingest.py; frames aligned with /particles/all/position):
    /contacts/pair/{offsets (F+1,), i, j (M,) grain ids, force (M,3), branch (M,3)}
        force on grain i by grain j; branch = x_i − x_j
    /contacts/wall/{offsets (F+1,), i (M,) grain ids, wall (M,) wall id 0..5, force (M,3), branch (M,3)}
        force on grain i by the wall; branch = contact point − x_i
    forces in paper force units ρ_s (g/ω²)³ g, lengths in g/ω²; each pair listed once.
Internally every contact becomes (row of i, f on i, b from the centre of i towards the
other body): b = −branch for pairs, b = branch for walls.
"""
from __future__ import annotations

import numpy as np

from granconv.errors import InputError

NAMES = ("kxx", "kxz", "kzz")  # parities of a symmetric tensor under the wall folds
GAUSS_POINTS = 4


class ContactReader:
    """Per-frame contact lists of a particles.h5, checked once, read one frame at a time."""

    def __init__(self, f, n_frames: int, ids: np.ndarray, path):
        self.path = path
        g = f["contacts"]
        self.parts = {}
        for kind, sign in (("pair", -1.0), ("wall", 1.0)):
            if kind not in g:
                raise InputError(f"particles.h5 {path}: /contacts/{kind} missing; needed: pair and wall groups")
            sg = g[kind]
            try:
                off = np.asarray(sg["offsets"][()], np.int64)
                i, force, branch = sg["i"], sg["force"], sg["branch"]
            except KeyError as e:
                raise InputError(f"particles.h5 {path}: /contacts/{kind} lacks a dataset ({e.args[0] if e.args else ''}); "
                                 "needed: offsets, i, force, branch") from None
            if off.shape != (n_frames + 1,) or off[0] != 0 or np.any(np.diff(off) < 0):
                raise InputError(f"particles.h5 {path}: /contacts/{kind}/offsets must be {n_frames + 1} "
                                 "non-decreasing row offsets starting at 0")
            m = int(off[-1])
            if i.shape != (m,) or force.shape != (m, 3) or branch.shape != (m, 3):
                raise InputError(f"particles.h5 {path}: /contacts/{kind} i/force/branch shapes {i.shape}, "
                                 f"{force.shape}, {branch.shape} do not match offsets ({m} rows)")
            self.parts[kind] = (off, i, force, branch, sign)
        order = np.argsort(ids)
        self._sorted_ids, self._rows = np.asarray(ids)[order], order

    def rows_of(self, gid: np.ndarray, k: int) -> np.ndarray:
        pos = np.searchsorted(self._sorted_ids, gid)
        pos = np.minimum(pos, len(self._sorted_ids) - 1)
        if gid.size and not np.array_equal(self._sorted_ids[pos], gid):
            raise InputError(f"particles.h5 {self.path}: /contacts of frame {k} name grain ids not in /particles/all/id")
        return self._rows[pos]

    def frame(self, k: int):
        """(rows of i, force on i, branch b from the centre of i) for all contacts of frame k."""
        rows, fs, bs = [], [], []
        for off, i, force, branch, sign in self.parts.values():
            a, b = int(off[k]), int(off[k + 1])
            rows.append(self.rows_of(np.asarray(i[a:b], np.int64), k))
            fs.append(np.asarray(force[a:b], float))
            bs.append(sign * np.asarray(branch[a:b], float))
        return np.concatenate(rows), np.concatenate(fs), np.concatenate(bs)


def contact_amounts(pos: np.ndarray, i: np.ndarray, force: np.ndarray, branch: np.ndarray, gap: float):
    """Gauss points (x, z) and amounts (−f⊗b weights)/gap for the xx, xz, zz components."""
    s, wts = np.polynomial.legendre.leggauss(GAUSS_POINTS)
    s = 0.5 * (s + 1.0)
    wts = 0.5 * wts
    r0 = pos[i]
    fx, fz = force[:, 0], force[:, 2]
    bx, bz = branch[:, 0], branch[:, 2]
    t = np.stack([-fx * bx, -0.5 * (fx * bz + fz * bx), -fz * bz], axis=1) / gap  # symmetrised
    xs = (r0[:, 0, None] + s[None, :] * bx[:, None]).ravel()
    zs = (r0[:, 2, None] + s[None, :] * bz[:, None]).ravel()
    amt = (t[:, None, :] * wts[None, :, None]).reshape(-1, 3)
    return xs, zs, amt
