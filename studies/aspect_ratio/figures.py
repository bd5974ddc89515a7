"""Figures and tables of the aspect-ratio study, from the solutions of its sweeps.

    granconv sweep studies/aspect_ratio/sweep.toml --out runs/aspect
    granconv sweep studies/aspect_ratio/sensitivity_b.toml --out runs/aspect_b
    python -m studies.aspect_ratio.figures --runs runs/aspect runs/aspect_b --out OUT

writes OUT/aspect_vertical.png, aspect_horizontal.png, aspect_sensitivity.png (when the sensitivity
runs are given), aspect_trends.png and aspect_results.json (every measurement), and prints the
tables docs/model_b.md quotes (markdown). Nothing is written anywhere else.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granconv.artifacts import atomic_path, write_json_atomic  # noqa: E402
from granconv.fields import read_fields  # noqa: E402

from studies.aspect_ratio.measure import measure_all  # noqa: E402
from studies.aspect_ratio.tables import change_label, tables  # noqa: E402

MARKERS = (("A", "o-"), ("B", "s-"))


def _psi_panel(ax, r, title: str | None = None):
    """ψ map of one run with its roll centres (+ ccw, x cw)."""
    fs = read_fields(r["path"])
    g = fs.grid
    psi = fs.get("cycle_mean", "psi")
    v = float(np.max(np.abs(psi))) or 1.0
    ax.imshow(psi, origin="lower", extent=(0, g.width, 0, g.height), cmap="RdBu_r", vmin=-v, vmax=v)
    ax.contour(g.x, g.z, psi, levels=np.linspace(-v, v, 13), colors="k", linewidths=0.4)
    for roll in r["metrics"]["rolls"]:
        ax.plot(roll["x"], roll["z"], "k+" if roll["sense"] == "ccw" else "kx", ms=7)
    ax.set_title(title or f"{r['model']}: {g.width:g}×{g.height:g}, max|ψ| = {v:.3g}", fontsize=8)
    ax.tick_params(labelsize=7)


def _save(fig, path: Path, **kw) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", **kw)
    plt.close(fig)
    return path


def vertical_maps(vert: list[dict], out: Path) -> Path:
    Hs = sorted({r["H"] for r in vert})
    fig, axes = plt.subplots(2, len(Hs), figsize=(2.6 * len(Hs), 6.5), squeeze=False)
    for r in vert:
        _psi_panel(axes["AB".index(r["model"]), Hs.index(r["H"])], r)
    fig.suptitle("cycle-averaged stream function ψ (red ccw, blue cw; + ccw / x cw roll centres), W = 10",
                 fontsize=9)
    fig.tight_layout()
    return _save(fig, out / "aspect_vertical.png")


def horizontal_maps(hor: list[dict], out: Path) -> Path:
    Ws = sorted({r["W"] for r in hor})
    fig, axes = plt.subplots(len(Ws), 2, figsize=(11, 1.9 * len(Ws) + 0.8), squeeze=False,
                             gridspec_kw={"hspace": 0.5})
    for r in hor:
        _psi_panel(axes[Ws.index(r["W"]), "AB".index(r["model"])], r)
    fig.suptitle("cycle-averaged ψ, H = 10, W/H = " + ", ".join(f"{w / 10:g}" for w in Ws), fontsize=9)
    return _save(fig, out / "aspect_horizontal.png", bbox_inches="tight")


def sensitivity_maps(sens: list[dict], out: Path) -> Path:
    """Model-B ψ maps with a denser fill and τ a decade either side, one column per change."""
    cols = sorted({change_label(r) for r in sens})
    boxes = sorted({(r["W"], r["H"]) for r in sens})
    fig, axes = plt.subplots(len(boxes), len(cols), figsize=(4.2 * len(cols), 3.2 * len(boxes)), squeeze=False)
    used = {(boxes.index((r["W"], r["H"])), cols.index(change_label(r))) for r in sens}
    for (i, j), ax in np.ndenumerate(axes):
        if (i, j) not in used:
            ax.set_axis_off()
    for r in sens:
        title = f"B, {change_label(r)}: {r['W']:g}×{r['H']:g}, max|ψ| = {r['metrics']['circulation']:.3g}"
        _psi_panel(axes[boxes.index((r["W"], r["H"])), cols.index(change_label(r))], r, title)
    fig.suptitle("model B sensitivity (defaults otherwise: mean density 0.36, τ = 1)", fontsize=9)
    fig.tight_layout()
    return _save(fig, out / "aspect_sensitivity.png")


def _trend_lines(axes, vert: list[dict], hor: list[dict]) -> None:
    for model, mk in MARKERS:
        v = sorted([r for r in vert if r["model"] == model], key=lambda r: r["H"])
        if v:
            x = [r["H"] / r["W"] for r in v]
            axes[0].plot(x, [r["metrics"]["psi_weighted_height_frac"] for r in v], mk,
                         label=f"{model}: |ψ|-weighted z/H")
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


def trends(vert: list[dict], hor: list[dict], out: Path) -> Path:
    """Where the rolls sit against H/W, the mean mass-flux profiles, bulk vs side-wall circulation."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    _trend_lines(axes, vert, hor)
    for ax, xl, yl, title in zip(axes, ("H/W", "row mean |j| / its max", "W/H"), ("height / H", "z / H", ""),
                                 ("(1) where the rolls sit", "(1) mean mass-flux profile",
                                  "(2) bulk vs side-wall circulation")):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=6)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, out / "aspect_trends.png")


def make_figures(res: list[dict], out: Path) -> list[Path]:
    """All figures of the study from its measurements (see measure.measure_all)."""
    out.mkdir(parents=True, exist_ok=True)
    main = [r for r in res if r["study"] in ("vertical", "horizontal")]
    vert = sorted([r for r in main if r["W"] == 10], key=lambda r: (r["model"], r["H"]))
    hor = sorted([r for r in main if r["H"] == 10], key=lambda r: (r["model"], r["W"]))
    n0 = min((r["N"] for r in main), default=0)
    c0 = min((r["cycles"] for r in main), default=0)
    sens = [r for r in res if r["study"] in ("density", "tau") and r["N"] == n0 and r["cycles"] == c0]
    paths = [vertical_maps(vert, out)] if vert else []
    paths += [horizontal_maps(hor, out)] if hor else []
    paths += [sensitivity_maps(sens, out)] if sens else []
    return paths + [trends(vert, hor, out)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.aspect_ratio.figures", description=__doc__.splitlines()[0])
    p.add_argument("--runs", nargs="+", required=True, help="output directories of the study's sweeps")
    p.add_argument("--out", required=True, help="directory for the figures and aspect_results.json")
    a = p.parse_args(argv)
    res = measure_all([Path(d) for d in a.runs])
    if not res:
        print(f"no solution_A.h5 / solution_B.h5 under {' '.join(a.runs)}", file=sys.stderr)
        return 2
    out = Path(a.out)
    for path in make_figures(res, out):
        print(f"wrote {path}", file=sys.stderr)
    write_json_atomic(out / "aspect_results.json", {"runs": res})
    print(tables(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
