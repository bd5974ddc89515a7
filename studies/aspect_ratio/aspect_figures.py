"""Figures of the aspect-ratio studies: ψ maps with roll centres, and the measured trends."""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granconv.fields import read_fields  # noqa: E402


def _psi_panel(ax, r):
    fs = read_fields(r["path"])
    g = fs.grid
    psi = fs.get("cycle_mean", "psi")
    v = float(np.max(np.abs(psi))) or 1.0
    im = ax.imshow(psi, origin="lower", extent=(0, g.width, 0, g.height), cmap="RdBu_r", vmin=-v, vmax=v)
    ax.contour(g.x, g.z, psi, levels=np.linspace(-v, v, 13), colors="k", linewidths=0.4)
    for roll in r["metrics"]["rolls"]:
        ax.plot(roll["x"], roll["z"], "k+" if roll["sense"] == "ccw" else "kx", ms=7)
    ax.set_title(f"{r['model']}: {g.width:g}×{g.height:g}, max|ψ| = {v:.3g}", fontsize=8)
    ax.tick_params(labelsize=7)
    return im


def make_figures(results_json: Path, out: Path) -> list[Path]:
    data = json.loads(Path(results_json).read_text())
    res = [r for r in data["runs"] if "metrics" in r]
    out.mkdir(parents=True, exist_ok=True)
    main = [r for r in res if r["study"] in ("vertical", "horizontal")]
    paths = []
    # (1) vertical maps
    vert = sorted([r for r in main if r["W"] == 10], key=lambda r: (r["model"], r["H"]))
    Hs = sorted({r["H"] for r in vert})
    if vert:
        fig, axes = plt.subplots(2, len(Hs), figsize=(2.6 * len(Hs), 6.5), squeeze=False)
        for r in vert:
            ax = axes["AB".index(r["model"]), Hs.index(r["H"])]
            _psi_panel(ax, r)
        fig.suptitle("cycle-averaged stream function ψ (red ccw, blue cw; + ccw / x cw roll centres), W = 10", fontsize=9)
        fig.tight_layout()
        p = out / "aspect_vertical.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    # (2) horizontal maps
    hor = sorted([r for r in main if r["H"] == 10], key=lambda r: (r["model"], r["W"]))
    Ws = sorted({r["W"] for r in hor})
    if hor:
        fig, axes = plt.subplots(len(Ws), 2, figsize=(11, 1.9 * len(Ws) + 0.8), squeeze=False,
                                 gridspec_kw={"hspace": 0.5})
        for r in hor:
            _psi_panel(axes[Ws.index(r["W"]), "AB".index(r["model"])], r)
        fig.suptitle("cycle-averaged ψ, H = 10, W/H = " + ", ".join(f"{w / 10:g}" for w in Ws), fontsize=9)
        p = out / "aspect_horizontal.png"
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(p)
    # sensitivity maps (model B: denser fill, τ a decade either side)
    n0 = min((r["N"] for r in main), default=0)
    c0 = min((r["cycles"] for r in main), default=0)
    sens = [r for r in res if r["study"] in ("density", "tau") and r["N"] == n0 and r["cycles"] == c0]
    if sens:
        def label(r):
            return ", ".join(f"{k.split('.')[-1]} = {v:g}" for k, v in r.get("extra", {}).items())
        cols = sorted({label(r) for r in sens})
        boxes = sorted({(r["W"], r["H"]) for r in sens})
        fig, axes = plt.subplots(len(boxes), len(cols), figsize=(4.2 * len(cols), 3.2 * len(boxes)), squeeze=False)
        used = set()
        for r in sens:
            used.add((boxes.index((r["W"], r["H"])), cols.index(label(r))))
        for (i, j), ax in np.ndenumerate(axes):
            if (i, j) not in used:
                ax.set_axis_off()
        for r in sens:
            ax = axes[boxes.index((r["W"], r["H"])), cols.index(label(r))]
            _psi_panel(ax, r)
            ax.set_title(f"B, {label(r)}: {r['W']:g}×{r['H']:g}, max|ψ| = {r['metrics']['circulation']:.3g}", fontsize=8)
        fig.suptitle("model B sensitivity (defaults otherwise: mean density 0.36, τ = 1)", fontsize=9)
        fig.tight_layout()
        p = out / "aspect_sensitivity.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    # (3) trends
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for model, mk in (("A", "o-"), ("B", "s-")):
        v = sorted([r for r in vert if r["model"] == model], key=lambda r: r["H"])
        if v:
            x = [r["H"] / r["W"] for r in v]
            axes[0].plot(x, [r["metrics"]["psi_weighted_height_frac"] for r in v], mk, label=f"{model}: |ψ|-weighted z/H")
            axes[0].plot(x, [r["metrics"]["strongest_height_frac"] for r in v], mk, alpha=0.5, mfc="none",
                         label=f"{model}: strongest roll z/H")
        for r in v:
            prof = np.array(r["metrics"]["mean_flux_profile"])
            z = (np.arange(len(prof)) + 0.5) / len(prof)
            axes[1].plot(prof / max(prof.max(), 1e-300), z, "-" if model == "A" else "--",
                         label=f"{model} H/W={r['H'] / r['W']:g}")
        h = sorted([r for r in hor if r["model"] == model], key=lambda r: r["W"])
        if h:
            x = [r["W"] / r["H"] for r in h]
            axes[2].plot(x, [r["metrics"]["psi_weighted_wall_dist_frac_H"] for r in h], mk,
                         label=f"{model}: |ψ|-weighted wall distance / H")
            axes[2].plot(x, [r["metrics"]["bulk_max_psi_ratio"] for r in h], mk, alpha=0.5, mfc="none",
                         label=f"{model}: bulk max|ψ| / max|ψ|")
    axes[0].set_xlabel("H/W")
    axes[0].set_ylabel("height / H")
    axes[1].set_xlabel("row mean |j| / its max")
    axes[1].set_ylabel("z / H")
    axes[2].set_xlabel("W/H")
    for a in axes:
        a.legend(fontsize=6)
        a.grid(alpha=0.3)
    axes[0].set_title("(1) where the rolls sit", fontsize=9)
    axes[1].set_title("(1) mean mass-flux profile", fontsize=9)
    axes[2].set_title("(2) bulk vs side-wall circulation", fontsize=9)
    fig.tight_layout()
    p = out / "aspect_trends.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
