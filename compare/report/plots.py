"""The report's figures (matplotlib, Agg): fields side by side, rolls vs aspect ratio, fits, σ_eff(q)."""
from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from granconv.fields import FieldSet, velocity  # noqa: E402
from compare.comparison.matching import UNJUDGED  # noqa: E402

STYLE = {
    "font.size": 9.5, "axes.titlesize": 10.5, "axes.labelsize": 9.5, "legend.fontsize": 8.5,
    "xtick.labelsize": 8.5, "ytick.labelsize": 8.5, "figure.dpi": 110, "savefig.dpi": 140,
    "axes.spines.top": False, "axes.spines.right": False, "font.family": "DejaVu Sans",
}
SOURCE_COLOR = {"dem": "#222222", "A": "#1f77b4", "B": "#d62728"}
MORE_COLORS = ("#2ca02c", "#9467bd", "#8c564b", "#e377c2")  # further models, by name order


class _ModelLabels(dict):
    """DEM, then "model <name>" for any model name."""

    def __missing__(self, key):
        return f"model {key}"


class _ModelColors(dict):
    def __missing__(self, key):
        return MORE_COLORS[sum(map(ord, str(key))) % len(MORE_COLORS)]


SOURCE_COLOR = _ModelColors(SOURCE_COLOR)
SOURCE_LABEL = _ModelLabels({"dem": "DEM"})
MARKERS = ("s", "^", "D", "v", "P")  # models in name order
SENSE_COLOR = {"ccw": "#ff7f0e", "cw": "#17becf"}


def png_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight", facecolor="white")
    plt.close(fig)
    return buf.getvalue()


def _mean_v(fs: FieldSet, floor: float):
    cm = fs.groups["cycle_mean"]
    rho = cm["rho"]
    return rho, velocity(rho, cm["jx"], floor), velocity(rho, cm["jz"], floor)


def _mark_rolls(ax, rolls, size=9):
    for r in rolls:
        c = SENSE_COLOR[r["sense"]]
        ax.errorbar(r["x"], r["z"], xerr=r.get("x_err") or 0, yerr=r.get("z_err") or 0, fmt="none",
                    ecolor="white", elinewidth=2.6, capsize=0, zorder=5)
        ax.errorbar(r["x"], r["z"], xerr=r.get("x_err") or 0, yerr=r.get("z_err") or 0, fmt="none",
                    ecolor=c, elinewidth=1.2, capsize=2, zorder=6)
        inside = r.get("in_bed", True)
        ax.plot(r["x"], r["z"], marker="o", ms=size, mfc=c if inside else "none", mec=c if not inside else "white",
                mew=1.5, zorder=7)
        if inside:
            ax.text(r["x"], r["z"], "↺" if r["sense"] == "ccw" else "↻", ha="center", va="center",
                    fontsize=size * 0.8, color="white", zorder=8, fontweight="bold")


def _panel(ax, g, img, cmap, vmin, vmax):
    return ax.imshow(img, origin="lower", extent=(0, g.width, 0, g.height), cmap=cmap, vmin=vmin, vmax=vmax,
                     interpolation="bilinear", aspect="equal")


def _density_panel(ax, fs, rolls, floor, bed_height):
    """Cycle-mean density on its own scale (0 … this source's max) with mean-flow streamlines."""
    g = fs.grid
    rho, vx, vz = _mean_v(fs, floor)
    im = _panel(ax, g, rho, "cividis", 0.0, float(np.nanmax(rho)) or 1.0)
    sp = np.hypot(np.nan_to_num(vx), np.nan_to_num(vz))
    if np.nanmax(sp) > 0:
        ax.streamplot(g.x, g.z, np.nan_to_num(vx), np.nan_to_num(vz), color="white",
                      linewidth=0.4 + 1.4 * sp / np.nanmax(sp), density=0.8, arrowsize=0.7, maxlength=2.5,
                      broken_streamlines=True)
    if bed_height is not None and bed_height < g.height:
        ax.axhline(bed_height, color="white", ls=":", lw=0.8, alpha=0.8)
    _mark_rolls(ax, rolls)
    return im


def _psi_panel(ax, g, psi, rolls):
    """Stream function ψ on its own symmetric scale, with contours at ±(k + ½)/7 of its max."""
    pmax = float(np.nanmax(np.abs(psi))) or 1.0
    im = _panel(ax, g, psi, "RdBu_r", -pmax, pmax)
    if np.nanmax(np.abs(psi)) > 0:
        ax.contour(g.x, g.z, psi, levels=pmax * (np.arange(-7, 7) + 0.5) / 7, colors="k", linewidths=0.45, alpha=0.6)
    _mark_rolls(ax, rolls, size=7)
    return im


def _legend(fig):
    handles = [Line2D([], [], marker="o", ls="", mfc=SENSE_COLOR["ccw"], mec="white", ms=8,
                      label="roll centre, counter-clockwise"),
               Line2D([], [], marker="o", ls="", mfc=SENSE_COLOR["cw"], mec="white", ms=8, label="roll centre, clockwise"),
               Line2D([], [], marker="o", ls="", mfc="none", mec="grey", ms=8, mew=1.5,
                      label="roll above the bed (not compared)"),
               Line2D([], [], color="grey", lw=1.2, label="mean-flow streamlines (width ∝ speed)")]
    fig.legend(handles=handles, loc="lower center", ncol=4, frameon=False, bbox_to_anchor=(0.5, -0.04))


def _temperature_panel(ax, fs, floor):
    """Cycle-mean granular temperature T_g (cells with ρ ≥ floor) on its own scale; a note without one."""
    cm = fs.groups["cycle_mean"]
    if "T_g" not in cm:
        ax.text(0.5, 0.5, "no granular temperature field\n(no temperature equation)", transform=ax.transAxes,
                ha="center", va="center", color="grey")
        return None
    T = np.where(cm["rho"] >= floor, cm["T_g"], np.nan)
    top = float(np.nanmax(T)) if np.isfinite(T).any() else 1.0
    return _panel(ax, fs.grid, T, "magma", 0.0, top or 1.0)


def fig_case_fields(title: str, sources: dict, rolls: dict, floor: float, bed_height: float | None = None,
                    subtitles: dict | None = None):
    """Per case: columns DEM | model A | model B | …; top row density + mean-flow streamlines + roll centres,
    then the stream function ψ, and the granular temperature T_g when a model has one. Each panel has its
    own colour scale and bar: a model whose density overshoots (ρ > 1) must not flatten the DEM's 0–0.5
    panel, nor strong model rolls its ψ."""
    plt.rcParams.update(STYLE)
    names = list(sources)
    g0 = sources[names[0]].grid
    with_T = any("T_g" in sources[n].groups["cycle_mean"] for n in names[1:])
    nrow, colw = 3 if with_T else 2, 3.9
    fig, axes = plt.subplots(nrow, len(names), figsize=(colw * len(names) + 0.4,
                                                        nrow * colw * g0.height / g0.width * 0.86 + 1.3),
                             squeeze=False, constrained_layout=True)
    for k, n in enumerate(names):
        fs = sources[n]
        ax, ax2 = axes[0, k], axes[1, k]
        im = _density_panel(ax, fs, rolls[n]["rolls"], floor, bed_height)
        fig.colorbar(im, ax=ax, shrink=0.85, pad=0.02, aspect=30).set_label("cycle-mean solid fraction ρ")
        im2 = _psi_panel(ax2, fs.grid, np.asarray(rolls[n]["_psi"]), rolls[n]["rolls"])
        cb = fig.colorbar(im2, ax=ax2, shrink=0.85, pad=0.02, aspect=30)
        cb.set_label("stream function ψ of ⟨j⟩  [g²/ω³]")
        cb.formatter.set_powerlimits((-2, 3))
        if with_T:
            im3 = _temperature_panel(axes[2, k], fs, floor)
            if im3 is not None:
                fig.colorbar(im3, ax=axes[2, k], shrink=0.85, pad=0.02, aspect=30).set_label(
                    "granular temperature T_g  [(g/ω)²]")
        for a in axes[:, k]:
            a.set_xlim(0, fs.grid.width)
            a.set_ylim(0, fs.grid.height)
            a.set_xlabel("x  [g/ω²]")
            if k == 0:
                a.set_ylabel("z  [g/ω²]")
        ax.set_title(SOURCE_LABEL.get(n, n) + (f"\n{subtitles[n]}" if subtitles and n in subtitles else ""))
    _legend(fig)
    fig.suptitle(title, fontsize=11.5, fontweight="bold")
    return fig


def fig_rolls_vs_aspect(results: list[dict]):
    """Roll-centre height over bed height and wall distance over width vs the bed aspect ratio;
    the rolls of a solution that could not be judged are drawn faint and labelled so."""
    plt.rcParams.update(STYLE)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9.6, 3.8), constrained_layout=True)
    ars = sorted({r["derived"]["aspect_ratio_bed"] for r in results})
    span = (max(ars) - min(ars)) if len(ars) > 1 else 0.3
    models = sorted({m for res in results for m in res["models"]})
    # the models either side of the DEM in name order: −1, +1, −2, +2, … × 1.5 % of the span
    offs = {"dem": 0.0, **{m: 0.015 * span * (k // 2 + 1) * (1 if k % 2 else -1) for k, m in enumerate(models)}}
    seen = set()
    for res in results:
        ar = res["derived"]["aspect_ratio_bed"]
        W = res["derived"]["width"]
        for who in ["dem"] + list(res["models"]):
            rr = [r for r in res["rolls"][who]["rolls"] if r.get("in_bed", True)]
            if not rr:
                continue
            x = np.full(len(rr), ar + offs.get(who, 0))
            judged = who == "dem" or res["matches"][who]["verdict"] not in UNJUDGED
            name = SOURCE_LABEL.get(who, who) + ("" if judged else " (not judged)")
            lab = name if name not in seen else None
            seen.add(name)
            kw = dict(fmt="o" if who == "dem" else MARKERS[models.index(who) % len(MARKERS)],
                      color=SOURCE_COLOR.get(who, "k"),
                      ms=5.5, capsize=2.5, elinewidth=1, mfc="white" if who != "dem" else SOURCE_COLOR["dem"],
                      mew=1.3, label=lab, alpha=1.0 if judged else 0.3)
            a1.errorbar(x, [r["height_over_bed"] for r in rr], yerr=[r["height_over_bed_err"] or 0 for r in rr], **kw)
            kw["label"] = None
            a2.errorbar(x, [r["wall_distance"] / W for r in rr], yerr=[(r["x_err"] or 0) / W for r in rr], **kw)
    if len(ars) == 1:
        for a in (a1, a2):
            a.set_xlim(ars[0] - 0.15, ars[0] + 0.15)
    a1.set_xlabel("bed aspect ratio  h_bed / W")
    a1.set_ylabel("roll-centre height / bed height")
    a2.set_xlabel("bed aspect ratio  h_bed / W")
    a2.set_ylabel("centre distance to nearest side wall / W")
    a2.set_ylim(0, 0.55)
    for a in (a1, a2):
        a.grid(alpha=0.25)
    if seen:
        a1.legend(frameon=False)
    else:
        for a in (a1, a2):
            a.text(0.5, 0.5, "no significant rolls in any case", transform=a.transAxes, ha="center", color="grey")
    fig.suptitle("Where the rolls sit (every significant roll inside the bed; error bars: 1σ, roll-finder Monte Carlo)",
                 fontsize=10.5)
    return fig


def fig_fit_params(fits: list[tuple[str, str, dict]]):
    """Fitted parameters per case with 1σ error bars, one marker per fit method. fits: (case, model, fit json)."""
    plt.rcParams.update(STYLE)
    params = []
    for _, model, fit in fits:
        for meth in fit.get("methods", {}).values():
            for n in meth["params"]:
                if (model, n) not in params:
                    params.append((model, n))
    if not params:
        return None
    ncol = min(len(params), 4)
    nrow = int(np.ceil(len(params) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.7 * ncol + 0.4, 2.6 * nrow + 0.4), squeeze=False,
                             constrained_layout=True)
    cases = sorted({c for c, _, _ in fits})
    for ax, (model, n) in zip(axes.flat, params):
        for meth, mk, dx in (("equation", "o", -0.16), ("forward", "s", 0.0), ("constitutive", "D", 0.16)):
            xs, ys, es, bad = [], [], [], []
            for c, m, fit in fits:
                p = fit.get("methods", {}).get(meth, {}).get("params", {}).get(n)
                if m != model or p is None or p["value"] is None:
                    continue
                xs.append(cases.index(c) + dx)
                ys.append(p["value"])
                es.append(max(p.get("stderr") or 0, p.get("stderr_bootstrap") or 0))
                bad.append(not fit["methods"][meth]["converged"])
            if xs:
                ax.errorbar(xs, ys, yerr=es, fmt=mk, ms=5, capsize=2.5, color=SOURCE_COLOR[model],
                            mfc="white" if meth != "forward" else SOURCE_COLOR[model], label=meth)
                for x, y, b in zip(xs, ys, bad):
                    if b:
                        ax.plot(x, y, "x", color="red", ms=10, mew=2)
        ax.set_xticks(range(len(cases)))
        ax.set_xlim(-0.6, len(cases) - 0.4)
        ax.set_xticklabels(cases, rotation=30, ha="right")
        ax.set_title(f"model {model}: {n}")
        ax.grid(alpha=0.25)
    for ax in list(axes.flat)[len(params):]:
        ax.axis("off")
    if axes.flat[0].get_legend_handles_labels()[0]:
        axes.flat[0].legend(frameon=False)
    fig.suptitle("Fitted coefficients (1σ: larger of covariance and bootstrap; red × = fit did not converge)",
                 fontsize=10.5)
    return fig


def fig_sigma_eff(curves: list[dict], gamma_c=None, q_m=None, title=""):
    """σ_eff(q) per Γ from a stability file: curves = [{gamma, q, sigma}]."""
    plt.rcParams.update(STYLE)
    fig, ax = plt.subplots(figsize=(6.2, 3.9), constrained_layout=True)
    cmap = plt.get_cmap("viridis")
    gs = [c["gamma"] for c in curves]
    lo, hi = (min(gs), max(gs)) if gs else (0, 1)
    for c in curves:
        f = (c["gamma"] - lo) / (hi - lo) if hi > lo else 0.5
        ax.plot(c["q"], c["sigma"], "-o", ms=3, lw=1.4, color=cmap(0.9 * f), label=f"Γ = {c['gamma']:.3g}")
    ax.axhline(0, color="k", lw=0.8)
    if q_m is not None and np.isfinite(q_m):
        ax.axvline(q_m, color="grey", ls="--", lw=0.9)
        ax.text(q_m, ax.get_ylim()[1], f" q_m = {q_m:.3g}", va="top", fontsize=8.5, color="grey")
    ax.set_xlabel("wavenumber q  [ω²/g]")
    ax.set_ylabel("σ_eff(q)  [ω]")
    t = title + (f"   (Γc = {gamma_c:.4g})" if gamma_c is not None and np.isfinite(gamma_c) else "")
    ax.set_title(t)
    ax.grid(alpha=0.25)
    ax.legend(frameon=False, ncol=2 if len(curves) > 5 else 1, fontsize=8)
    return fig
