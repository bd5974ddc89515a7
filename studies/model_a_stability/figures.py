"""Figures of docs/model_a_stability.md from the study results (stability_study.json, base-state npz,
stability_roll_onset.json in --data) into --out.

    python -m studies.model_a_stability.figures --data docs/figures --out docs/figures
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

plt.rcParams.update({"font.size": 11, "axes.grid": True, "grid.alpha": 0.3, "figure.dpi": 130})


def fig_sigma_q(d, out):
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for g, c in sorted(d["curves"].items(), key=lambda kv: float(kv[0])):
        ax.plot(c["q"], c["sigma"], "o-", ms=3.5, label=rf"$\Gamma$ = {float(g):g} (max {c['sigma_max']:+.4f})")
    c2 = d.get("curves_nz200", {}).get("1.2")
    if c2:
        ax.plot(c2["q"], c2["sigma"], "--", color="gray", lw=1, label=r"$\Gamma$ = 1.2, $n_z$ = 200 (under-resolved)")
    ax.axhline(0, color="k", lw=0.8)
    ax.axvline(0.4, color="gray", ls=":", lw=1)
    ax.text(0.41, ax.get_ylim()[0] * 0.95, r"paper $q_m\approx0.4$", color="gray", fontsize=9)
    for n in range(1, 8):
        ax.plot(n * math.pi / 10, 0, "v", color="tab:red", ms=5, label=r"side-wall modes $n\pi/W$, $W=10$" if n == 1 else None)
    ax.set_xlabel(r"horizontal wavenumber $q$  [$\omega^2/g$]")
    ax.set_ylabel(r"$\sigma_{\rm eff}(q)=\ln|\mu_{\max}|/2\pi$  [$\omega$]")
    nz = sorted({c["nz"] for c in d["curves"].values()})
    ax.set_title(rf"Model A, $T=R=10$, lid at $H=10$, $b=\chi=0$ ($n_z$ = {'/'.join(map(str, nz))})")
    ax.legend(fontsize=9, loc="upper right")
    fig.tight_layout()
    fig.savefig(out / "stability_sigma_q.png")
    plt.close(fig)


def _adaptive_reference(d):
    """{Γ: (interior maximum, its q)} of the adaptive q scans of the reference case (stability_adaptive.json)."""
    rows = d.get("adaptive", {}).get("adaptive", {})
    return {float(c["gamma"]): (float(c["interior_max"]), float(c["q_interior"]))
            for k, c in rows.items() if k.startswith("reference @") and "error" not in c}


def _fixed_grid_interior(c):
    """Largest local maximum of σ_eff on the fixed grid at q ≥ 0.2 (NaN if none)."""
    q, sg = c["q"], c["sigma"]
    m = [sg[i] for i in range(1, len(q) - 1) if sg[i] > sg[i - 1] and sg[i] > sg[i + 1] and q[i] >= 0.2]
    return max(m) if m else np.nan


def fig_sigma_max(d, out):
    gm = {float(g): c for g, c in d.get("gmax", {}).items() if "error" not in c}
    if not gm:
        return
    g = np.array(sorted(gm))
    fig, ax = plt.subplots(figsize=(7.4, 6.0))
    ax.plot(g, [gm[x]["sigma"][0] for x in g], "o-",
            label=r"$\sigma_{\rm eff}(q=0.02)$ ($\to0^-$ as $q\to0$: neutral mass mode)")
    ax.plot(g, [gm[x]["sigma"][1] for x in g], "s-", label=r"$\sigma_{\rm eff}(q=0.1)$")
    ax.plot(g, [_fixed_grid_interior(gm[x]) for x in g], "^:", color="gray",
            label=r"fixed 27-$q$ grid, best interior sample ($q\approx0.4$: steps over the tongue)")
    ad = _adaptive_reference(d)
    if ad:
        ga = np.array(sorted(ad))
        ax.plot(ga, [ad[x][0] for x in ga], "D-", color="tab:red", ms=5,
                label=r"adaptive scan: interior maximum, harmonic tongue $\sqrt{T}\,q\approx1$ "
                      rf"($q$ = {ad[ga[-1]][1]:.3f}–{ad[ga[0]][1]:.3f})")
    for b in [float(k) for k, c in d.get("gmax", {}).items() if "error" in c]:
        ax.axvline(b, color="tab:red", ls=":", lw=1)
        ax.text(b - 0.02, -0.002, "base state\nnot obtained", color="tab:red", fontsize=8, ha="right", va="top")
    ax.axhline(0, color="k", lw=0.8)
    ax.axvline(1.12, color="gray", ls="--", lw=1)
    ax.text(1.13, -0.004, r"paper $\Gamma_c=1.12$", color="gray", fontsize=9)
    ax.set_xlabel(r"$\Gamma = A\omega^2/g$")
    ax.set_ylabel(r"growth rate  [$\omega$]")
    ax.set_title(r"Floquet growth rates vs drive, $T=R=10$, lid at $H=10$ ($n_z\geq300$)")
    ax.legend(fontsize=8.5, loc="upper center", bbox_to_anchor=(0.5, -0.13), frameon=False)
    fig.tight_layout()
    fig.savefig(out / "stability_sigma_max.png")
    plt.close(fig)


def fig_base(dir_, out):
    p = dir_ / "stability_base_state.npz"
    if not p.exists():
        return
    z = np.load(p)
    t, zc, zf, rho, w = z["t"], z["z"], z["zf"], z["rho"], z["w"]
    fig, axs = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    im = axs[0].pcolormesh(t, zc, rho.T, shading="nearest", cmap="viridis")
    fig.colorbar(im, ax=axs[0], label=r"$\rho_0$ (solid fraction; mean 0.5)")
    im2 = axs[1].pcolormesh(t, zf, w.T, shading="nearest", cmap="RdBu_r", vmin=-np.abs(w).max(), vmax=np.abs(w).max())
    fig.colorbar(im2, ax=axs[1], label=r"$w_0$  [$g/\omega$]")
    for ax in axs:
        ax.set_xlabel(r"phase $t$ mod $2\pi$  [$1/\omega$]")
    axs[0].set_ylabel(r"height $z$  [$g/\omega^2$]")
    axs[0].set_title(r"density $\rho_0(z,t)$")
    axs[1].set_title(r"velocity $w_0(z,t)$")
    fig.suptitle(r"Periodic bouncing state, $\Gamma=1.2$, $T=R=10$, $H=10$ ($n_z$ = 400)")
    fig.tight_layout()
    fig.savefig(out / "stability_base_state.png")
    plt.close(fig)


def fig_direct(d, out):
    if "direct" not in d:
        return
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for q, c in d["direct"].items():
        ln = np.array(c["lognorm"])
        n = np.arange(ln.size)
        ax.plot(n, ln, "o", ms=3, label=rf"direct integration, $q$ = {q}")
        ax.plot(n, ln[-1] + (n - n[-1]) * 2 * math.pi * c["sigma_floquet"], "-", lw=1,
                label=rf"Floquet slope $\sigma$ = {c['sigma_floquet']:+.5f}")
    ax.set_xlabel("periods")
    ax.set_ylabel(r"$\ln\,|\delta y|$ (random start)")
    ax.set_title(r"Direct linear integration vs Floquet ($\Gamma$ = 1.2, $n_z$ = 200)", fontsize=11)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "stability_direct.png")
    plt.close(fig)


def fig_variants(d, out):
    v = d.get("var", {})
    if not v:
        return
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    ref = d.get("curves", {}).get("1.2")
    if ref:
        ax.plot(ref["q"], ref["sigma"], "k-", lw=2, label=r"reference $T=R=10$, $H=10$, $b=\chi=0$")
    for k, c in v.items():
        if "error" in c:
            continue
        ax.plot(c["q"], c["sigma"], "o-", ms=3, label=k.split(" @ ")[0].replace("chi", r"$\chi$"))
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlim(0, 1.5)
    ax.set_title(r"Variants of model A at $\Gamma$ = 1.2 (each on its converged grid)")
    ax.set_xlabel(r"$q$  [$\omega^2/g$]")
    ax.set_ylabel(r"$\sigma_{\rm eff}$  [$\omega$]")
    ax.legend(fontsize=8.5, loc="lower left")
    fig.tight_layout()
    fig.savefig(out / "stability_variants.png")
    plt.close(fig)


def fig_roll(dir_, out):
    p = dir_ / "stability_roll_onset.json"
    if not p.exists():
        return
    d = json.loads(p.read_text())
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for key, runs in d.items():
        g = np.array(sorted(float(x) for x in runs))
        nx, nz, cyc = key.replace("nx", "").replace("nz", "").replace("c", "").split("_")
        ax.plot(g, [runs[str(x)]["circulation"] for x in g], "o-",
                label=f"{nx}x{nz} cells, {cyc} cycles (mean of the last 10)")
    ax.set_xlabel(r"$\Gamma$")
    ax.set_ylabel(r"max $|\psi|$ of the cycle-mean mass flux  [$g^2/\omega^3$]")
    ax.set_title("2D model A (no-slip box, lid): mean circulation vs drive")
    ax.legend(fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "stability_roll_onset.png")
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="directory holding the study's JSON and npz results")
    ap.add_argument("--out", required=True, help="directory for the figures")
    a = ap.parse_args()
    data, out = Path(a.data), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    d = json.loads((data / "stability_study.json").read_text())
    if (data / "stability_adaptive.json").exists():
        d["adaptive"] = json.loads((data / "stability_adaptive.json").read_text())
    for f in (fig_sigma_q, fig_sigma_max, fig_direct, fig_variants):
        f(d, out)
    fig_base(data, out)
    fig_roll(data, out)


if __name__ == "__main__":
    main()
