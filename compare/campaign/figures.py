"""Campaign figures: DEM, model A and model B against the aspect ratio or Γ, seed error bars."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from compare.campaign.aggregate import present_sources  # noqa: E402

STYLE = {"dem": dict(color="black", marker="o", label="DEM"),
         "A": dict(color="tab:blue", marker="s", label="model A"),
         "B": dict(color="tab:orange", marker="^", label="model B"),
         "C": dict(color="tab:green", marker="D", label="model C"),
         "dem_combined": dict(color="grey", marker="o", mfc="none", label="DEM, seeds combined (roll-finder error)")}
QUANTITIES = [("n_rolls", "rolls in the bed"), ("strongest_height_over_bed", "strongest roll: height / bed height"),
              ("strongest_wall_distance_over_width", "strongest roll: wall distance / width"),
              ("circulation", "circulation max|ψ| (solid fraction × g²/ω³)"), ("walls_down", "side walls with downflow (of 2)"),
              ("wall_layer_over_d", "wall downflow layer / d"), ("wall_layer_over_width", "wall downflow layer / width"), ("centre_decay_over_d", "central upflow decay length λ / d")]


def _series(groups, src, key, xkey):
    xs, ys, es = [], [], []
    for g in groups:
        m = g[src][key]
        if m["mean"] is not None:
            xs.append(g[xkey])
            ys.append(m["mean"])
            es.append(m["err"] or 0.0)
    return np.array(xs), np.array(ys), np.array(es)


def quantity_panels(groups: list[dict], xkey: str, xlabel: str, out: Path, title: str) -> Path:
    """One panel per roll quantity, DEM (per seed, and the seeds combined) / A / B / C side by side
    (small x offsets keep bars apart); every panel spans the whole series."""
    sources = present_sources(groups) + (["dem_combined"] if any(g.get("dem_combined", {}).get("seeds")
                                                                  for g in groups) else [])
    ncol = (len(QUANTITIES) + 1) // 2
    fig, axes = plt.subplots(2, ncol, figsize=(3.3 * ncol, 6.0), constrained_layout=True)
    axes = axes.ravel()
    xs = [g[xkey] for g in groups]
    span = (max(xs) - min(xs)) or 1.0
    for ax, (key, label) in zip(axes, QUANTITIES):
        for k, src in enumerate(sources):
            x, y, e = _series(groups, src, key, xkey)
            if x.size:
                ax.errorbar(x + (k - 1) * 0.012 * span, y, yerr=e, capsize=2, lw=1, ms=4, **STYLE[src])
        ax.set_xlabel(xlabel)
        ax.set_title(label, fontsize=9)
        ax.set_xlim(min(xs) - 0.08 * span, max(xs) + 0.08 * span)
        if key in ("strongest_height_over_bed", "strongest_wall_distance_over_width"):
            ax.set_ylim(0, 1.05 if key == "strongest_height_over_bed" else 0.55)
    for ax in axes[len(QUANTITIES):]:
        ax.axis("off")
    axes[0].legend(fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def onset_figure(groups: list[dict], fit: dict, models: dict, out: Path, title: str) -> Path:
    """DEM circulation against Γ with the fitted threshold law, the models beside it with theirs."""
    from compare.campaign.onset import threshold_law

    fig, ax = plt.subplots(figsize=(5.2, 3.6), constrained_layout=True)
    for src in present_sources(groups):
        x, y, e = _series(groups, src, "circulation", "gamma")
        if x.size:
            ax.errorbar(x, y, yerr=e, capsize=2, lw=1, ms=4, **STYLE[src])
    if fit.get("status") == "ok" and "gamma_c" in fit:
        g = np.linspace(min(fit["gammas"]), max(fit["gammas"]), 200)
        ax.plot(g, threshold_law(g, fit["s0"], fit["amplitude"], fit["gamma_c"], fit["beta"]), "k--", lw=0.8,
                label=f"DEM fit Γc = {fit['gamma_c']:.2f} ± {fit.get('gamma_c_err', float('nan')):.2f}")
    for src, mf in models.items():
        if mf.get("status") == "ok" and "gamma_c" in mf:
            g = np.linspace(min(mf["gammas"]), max(mf["gammas"]), 200)
            ax.plot(g, threshold_law(g, mf["s0"], mf["amplitude"], mf["gamma_c"], mf["beta"]), ":", lw=0.9,
                    color=STYLE[src].get("color", "0.4"),
                    label=f"{src} fit Γc = {mf['gamma_c']:.2f} ± {mf.get('gamma_c_err', float('nan')):.2f}")
    ax.set_xlabel("Γ")
    ax.set_ylabel("circulation max|ψ|")
    ax.legend(fontsize=8, frameon=False)
    ax.set_title(title, fontsize=10)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def _fit_series(groups, model, name, xkey):
    xs, ys, es = [], [], []
    for g in groups:
        p = (g.get("fits", {}).get(model) or {}).get("params", {}).get(name) or {}
        if isinstance(p.get("value"), (int, float)):
            xs.append(g[xkey])
            ys.append(p["value"])
            es.append(p.get("err") or 0.0)
    return np.array(xs), np.array(ys), np.array(es)


def fit_panels(groups: list[dict], xkey: str, xlabel: str, out: Path, title: str) -> Path | None:
    """The fitted constants of each model against the series' axis (±1σ), and the variance their laws explain."""
    from compare.campaign.verdicts import PRIMARY

    models = [m for m in PRIMARY if PRIMARY[m] and any(g.get("fits", {}).get(m) for g in groups)]
    if not models:
        return None
    panels = [(m, n) for m in models for n in PRIMARY[m]] + [("fve", None)]
    fig, axes = plt.subplots(1, len(panels), figsize=(2.9 * len(panels), 3.0), constrained_layout=True)
    for ax, (m, name) in zip(np.atleast_1d(axes), panels):
        if m == "fve":
            for model in models:
                for rel, ls in (("pressure", "-"), ("deviatoric", ":"), ("relaxation", "--")):
                    pts = [(g[xkey], g["fits"][model]["fve"].get(rel)) for g in groups if g.get("fits", {}).get(model)]
                    pts = [(x, y) for x, y in pts if isinstance(y, (int, float))]
                    if pts:
                        x, y = np.array(pts).T
                        ax.plot(x, y, ls=ls, color=STYLE[model]["color"], marker=STYLE[model]["marker"], ms=3,
                                label=f"{model}: {rel}")
            ax.axhline(0.5, color="grey", lw=0.6)
            ax.set_ylabel("variance explained (usable ≥ 0.5)")
            ax.legend(fontsize=6, frameon=False)
        else:
            x, y, e = _fit_series(groups, m, name, xkey)
            if x.size:
                ax.errorbar(x, y, yerr=e, capsize=2, lw=1, ms=4, **STYLE[m])
            ax.axhline(0.0, color="grey", lw=0.5)
            ax.set_ylabel(f"model {m}: fitted {name}")
        ax.set_xlabel(xlabel)
    fig.suptitle(title, fontsize=10)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out
