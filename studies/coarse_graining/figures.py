"""Figures for docs/coarse_graining.md, computed from synthetic particles, written into OUT_DIR only:

    python -m studies.coarse_graining.figures OUT_DIR

cg_walls.png       φ next to a wall: mirror images vs a truncated kernel without images
cg_width_scan.png  particle-scale noise and smoothing error against the kernel width
cg_drift.png       stroboscopic drift vs Eulerian mean for a bouncing bed with a slow roll,
                   and the spurious mean flow of unevenly sampled phases
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granconv.fields import Grid  # noqa: E402

from coarse_grain.kernels import Depositor, cutoff  # noqa: E402


def _lattice(W, H, a=1.0):
    X, Z = np.meshgrid(np.arange(a / 2, W, a), np.arange(a / 2, H, a))
    return X.ravel(), Z.ravel()


def walls(path: Path) -> dict:
    W, H = 30.0, 24.0
    x, z = _lattice(W, H)
    rng = np.random.default_rng(0)
    x = np.clip(x + rng.uniform(-0.2, 0.2, x.size), 0, W)
    z = np.clip(z + rng.uniform(-0.2, 0.2, z.size), 0, H)
    vol = np.full(x.size, math.pi / 6)
    grid = Grid(W, H, 120, 96)
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    out = {}
    for kind, w, col in (("lucy", 2.0, "C0"), ("gaussian", 1.0, "C1")):
        dep = Depositor(grid, kind, w, ("m",))
        pad = dep.new_padded()
        dep.add(pad, x, z, vol[:, None])
        naive = pad[0, dep.pz:dep.pz + grid.nz, dep.px:dep.px + grid.nx]
        mirror = dep.fold(pad)[0]
        rows = (grid.z > 8) & (grid.z < 16)
        ax[0].plot(grid.x, mirror[rows].mean(0), col, label=f"{kind} w={w:g}d, mirror")
        ax[0].plot(grid.x, naive[rows].mean(0), col + "--", label=f"{kind}, no images")
        lost = 1 - naive.sum() / mirror.sum()
        out[kind] = lost
        ax[1].bar(kind, 100 * lost, color=col)
    ax[0].axhline(math.pi / 6, color="k", lw=0.8, label="π/6 (lattice)")
    ax[0].set_xlim(0, 10)
    ax[0].set_xlabel("x / d from the left wall")
    ax[0].set_ylabel("φ (rows 8 d < z < 16 d)")
    ax[0].legend(fontsize=7)
    ax[1].set_ylabel("mass lost without images (%)")
    ax[1].set_title("30 d x 24 d box")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return out


def width_scan(path: Path) -> list:
    W = H = 40.0
    rng = np.random.default_rng(0)
    x, z = _lattice(W, H)
    x = np.clip(x + rng.uniform(-0.25, 0.25, x.size), 0, W)
    z = np.clip(z + rng.uniform(-0.25, 0.25, z.size), 0, H)
    vol = np.full(x.size, math.pi / 6)
    U = 0.1 * np.sin(2 * math.pi * z / H)
    grid = Grid(W, H, 80, 80)
    widths = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0]
    rows = []
    for kind in ("lucy", "gaussian"):
        for w in widths:
            if cutoff(kind, w) > W / 2:
                continue
            dep = Depositor(grid, kind, w, ("m", "jx"))
            f = dep.deposit(x, z, np.stack([vol, vol * U], 1))
            c = dep.c
            X, Z = np.meshgrid(grid.x, grid.z)
            inner = (X > c) & (X < W - c) & (Z > c) & (Z < H - c)
            rho = f[0][inner]
            v = (f[1] / np.where(f[0] > 0, f[0], np.nan))[inner]
            err = np.sqrt(np.nanmean((v - 0.1 * np.sin(2 * math.pi * Z[inner] / H)) ** 2)) / 0.1
            rows.append((kind, w, float(np.std(rho) / np.mean(rho)), float(err)))
    fig, ax = plt.subplots(figsize=(6, 4))
    for kind, m in (("lucy", "o-"), ("gaussian", "s--")):
        r = [q for q in rows if q[0] == kind]
        ax.semilogy([q[1] for q in r], [q[2] for q in r], m, label=f"{kind}: std φ / mean φ")
        ax.semilogy([q[1] for q in r], [q[3] for q in r], m, alpha=0.5, label=f"{kind}: rms error of v profile")
    ax.set_xlabel("kernel width w / d  (Lucy cut-off 2w, Gaussian std w)")
    ax.set_ylabel("relative")
    ax.set_title("jittered lattice, 40 d box, shear profile λ = 40 d")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return rows


def drift(path: Path) -> dict:
    """Rigid slow roll + bounce; Eulerian mean (even and uneven phases) vs drift."""
    W = H = 40.0
    om, A, Rb = 0.005, 2.0, 14.0
    X0, Z0 = _lattice(W, H)
    x0, z0 = W / 2, H / 2
    sel = (X0 - x0) ** 2 + (Z0 - z0) ** 2 < Rb**2
    X0, Z0 = X0[sel], Z0[sel]
    vol = np.full(X0.size, math.pi / 6)
    grid = Grid(W, H, 40, 40)
    dep = Depositor(grid, "lucy", 2.0, ("m", "jx", "jz"))

    def state(t):
        th = om * t
        rx = math.cos(th) * (X0 - x0) - math.sin(th) * (Z0 - z0)
        rz = math.sin(th) * (X0 - x0) + math.cos(th) * (Z0 - z0)
        return x0 + rx, z0 + rz + A * math.sin(t), -om * rz, om * rx + A * math.cos(t)

    def eulerian(times):
        acc = 0
        for t in times:
            x, z, vx, vz = state(t)
            acc = acc + dep.deposit(x, z, np.stack([vol, vol * vx, vol * vz], 1))
        return acc[1] / np.where(acc[0] > 0.01 * len(times), acc[0], np.nan), acc[2] / np.where(
            acc[0] > 0.01 * len(times), acc[0], np.nan)

    cycles, P = 5, 16
    even = 2 * math.pi * np.arange(cycles * P) / P
    rng = np.random.default_rng(1)
    uneven = np.concatenate([2 * math.pi * (c + np.sort(rng.uniform(0, 1, 5))) for c in range(cycles)])
    ev, uv = eulerian(even), eulerian(uneven)
    acc = 0
    for t in even[:-P]:
        xa, za, _, _ = state(t)
        xb, zb, _, _ = state(t + 2 * math.pi)
        acc = acc + dep.deposit(0.5 * (xa + xb), 0.5 * (za + zb),
                                np.stack([vol, vol * (xb - xa) / (2 * math.pi), vol * (zb - za) / (2 * math.pi)], 1))
    dv = (acc[1] / np.where(acc[0] > 0, acc[0], np.nan), acc[2] / np.where(acc[0] > 0, acc[0], np.nan))
    row = np.argmin(np.abs(grid.z - z0))
    exact = om * (grid.x - x0)
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    ax[0].plot(grid.x, exact, "k-", lw=3, alpha=0.3, label="roll Ω(x − x0)")
    ax[0].plot(grid.x, dv[1][row], "C0o-", ms=3, label="stroboscopic drift")
    ax[0].plot(grid.x, ev[1][row], "C1s--", ms=3, label="Eulerian mean, 16 even phases")
    ax[0].set_xlabel("x (z = box centre)")
    ax[0].set_ylabel("v_z (paper units)")
    ax[0].legend(fontsize=7)
    ax[1].plot(grid.x, exact, "k-", lw=3, alpha=0.3, label="roll")
    ax[1].plot(grid.x, uv[1][row], "C3^-", ms=3, label="Eulerian mean, 5 uneven phases/cycle")
    ax[1].set_xlabel("x (z = box centre)")
    ax[1].legend(fontsize=7)
    ax[1].set_title("bounce amplitude 2 d, roll speed ≤ 0.07")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    core = np.hypot(*np.meshgrid(grid.x - x0, grid.z - z0)) < 9
    ref = om * 9
    return {"drift_max_err": float(np.nanmax(np.abs(dv[1] - om * (grid.x[None, :] - x0))[core]) / ref),
            "eulerian_even_max_err": float(np.nanmax(np.abs(ev[1] - om * (grid.x[None, :] - x0))[core]) / ref),
            "eulerian_uneven_max_err": float(np.nanmax(np.abs(uv[1] - om * (grid.x[None, :] - x0))[core]) / ref)}


def dem_rolls(fields: Path, path: Path, title: str = "") -> dict:
    """A real run's fields.h5: mean density and ψ, drift and Eulerian mean velocity side by side."""
    from granconv.fields import read_fields

    fs = read_fields(fields)
    g = fs.grid
    d = float(fs.attrs["grain_diameter"])
    X, Z = np.meshgrid(g.x / d, g.z / d)
    rho = fs.get("cycle_mean", "rho")
    fig, ax = plt.subplots(1, 4, figsize=(16, 4.6))
    im = ax[0].pcolormesh(X, Z, rho, shading="nearest", cmap="viridis")
    psi = fs.get("cycle_mean", "psi")
    ax[0].contour(X, Z, psi, 12, colors="w", linewidths=0.7)
    fig.colorbar(im, ax=ax[0], label="φ (cycle mean)")
    ax[0].set_title("φ and ψ (Eulerian mass flux)")
    u = float(fs.attrs["unit_velocity_m_per_s"]) * 1e3  # mm/s per paper velocity unit
    out = {}
    for k, grp in ((1, "drift"), (2, "cycle_mean")):
        vx, vz = fs.get(grp, "vx") * u, fs.get(grp, "vz") * u
        sp = np.hypot(vx, vz)
        im = ax[k].pcolormesh(X, Z, vz, shading="nearest", cmap="RdBu_r", vmin=-np.nanpercentile(sp, 95),
                              vmax=np.nanpercentile(sp, 95))
        ax[k].quiver(X[::2, ::2], Z[::2, ::2], vx[::2, ::2], vz[::2, ::2], color="k", scale=None)
        fig.colorbar(im, ax=ax[k], label="v_z (mm/s)")
        ax[k].set_title({"drift": "stroboscopic drift", "cycle_mean": "Eulerian mean ⟨j⟩/⟨ρ⟩"}[grp])
    for a in ax[:3]:
        a.set_aspect("equal")
        a.set_xlabel("x / d")
    ax[0].set_ylabel("z / d")
    # vertical velocity across the box, averaged over the lower half of the bed, with error bars
    bed = rho > 0.5 * np.nanmax(rho)
    zb = np.nanmax(np.where(bed, Z, np.nan))
    rows = (g.z / d > 0.25 * zb) & (g.z / d < 0.75 * zb)
    for grp, m in (("drift", "o-"), ("cycle_mean", "s--")):
        vz = fs.get(grp, "vz")[rows] * u
        se = fs.get(grp, "vz_stderr")[rows] * u
        prof = np.nanmean(vz, axis=0)
        err = np.sqrt(np.nanmean(se**2, axis=0) / max(rows.sum(), 1))
        ax[3].errorbar(g.x / d, prof, yerr=err, fmt=m, ms=3, capsize=2, label=grp.replace("_", " "))
        out[grp] = prof
    ax[3].axhline(0, color="k", lw=0.6)
    ax[3].set_xlabel("x / d")
    ax[3].set_ylabel(f"v_z (mm/s), mean over {0.25 * zb:.0f} d < z < {0.75 * zb:.0f} d")
    ax[3].legend(fontsize=8)
    fig.suptitle(title or str(fields))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    both = np.isfinite(out["drift"]) & np.isfinite(out["cycle_mean"])
    return {"profile_rms_diff_mm_s": float(np.sqrt(np.mean((out["drift"] - out["cycle_mean"])[both] ** 2))),
            "profile_rms_drift_mm_s": float(np.sqrt(np.mean(out["drift"][both] ** 2))),
            "drift_attrs": {k: float(v) for k, v in fs.attrs.items() if k == "n_cycles_used"}}


def main(argv=None) -> int:
    argv = list(argv if argv is not None else sys.argv[1:])
    if argv and argv[0] == "dem":  # python -m studies.coarse_graining.figures dem FIELDS.h5 OUT.png [TITLE]
        print(dem_rolls(Path(argv[1]), Path(argv[2]), argv[3] if len(argv) > 3 else ""))
        return 0
    if len(argv) != 1:
        print("usage: python -m studies.coarse_graining.figures OUT_DIR  |  ... dem FIELDS.h5 OUT.png [TITLE]",
              file=sys.stderr)
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    print("walls: mass lost without images", walls(out / "cg_walls.png"))
    for r in width_scan(out / "cg_width_scan.png"):
        print("width scan", r)
    print("drift", drift(out / "cg_drift.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
