"""Markdown tables of the aspect-ratio study results (docs/model_b.md quotes them)."""
from __future__ import annotations


def _f(v, fmt=".3f"):
    try:
        return format(float(v), fmt)
    except (TypeError, ValueError):
        return str(v)


def _rolls(m) -> str:
    return f"{m['n_rolls']} ({m['n_ccw']}/{m['n_cw']})"


def change_label(r: dict) -> str:
    """'tau = 0.1', 'mean_density = 0.5': what a sensitivity run changes."""
    return ", ".join(f"{k.split('.')[-1]} = {v:g}" for k, v in r.get("extra", {}).items())


def markdown_table(title: str, columns: list[tuple[str, object]], rows) -> list[str]:
    """A titled markdown table: one (header, row -> cell text) per column."""
    return [title, "", "| " + " | ".join(h for h, _ in columns) + " |", "|" + "---|" * len(columns)] + [
        "| " + " | ".join(cell(r) for _, cell in columns) + " |" for r in rows]


def metric(key: str, fmt: str = ".3f"):
    return lambda r: _f(r["metrics"][key], fmt)


def optional_metric(key: str):
    return lambda r: _f(r["metrics"].get(key))


CIRCULATION = ("max abs psi", metric("circulation", ".4g"))
ROLLS = ("rolls (ccw/cw)", lambda r: _rolls(r["metrics"]))
GRID = ("grid", lambda r: f"{r['nx']}×{r['nz']}")
BOX = ("W×H", lambda r: f"{r['W']:g}×{r['H']:g}")
CYCLES = ("C/A", lambda r: f"{r['cycles']}/{r['avg']}")


def vertical_table(main: list[dict]) -> list[str]:
    cols = [("model", lambda r: r["model"]), ("H/W", lambda r: f"{r['H'] / r['W']:g}"), GRID, ROLLS, CIRCULATION,
            ("psi-weighted z/H", metric("psi_weighted_height_frac")),
            ("psi share top half", metric("psi_share_top_half")),
            ("strongest roll z/H", metric("strongest_height_frac")),
            ("highest roll z/H", metric("highest_roll_height_frac")),
            ("lowest roll z/H", metric("lowest_roll_height_frac")),
            ("flux²-weighted z/H", metric("flux_sq_weighted_height_frac"))]
    rows = sorted([r for r in main if r["W"] == 10], key=lambda r: (r["model"], r["H"]))
    return markdown_table("### Vertical aspect ratio (W = 10)", cols, rows)


def horizontal_table(main: list[dict]) -> list[str]:
    cols = [("model", lambda r: r["model"]), ("W/H", lambda r: f"{r['W'] / r['H']:g}"), GRID, ROLLS, CIRCULATION,
            ("rolls > H from walls", lambda r: str(r["metrics"]["bulk_rolls"])),
            ("bulk max abs psi / max abs psi", metric("bulk_max_psi_ratio")),
            ("psi-weighted wall distance / H", metric("psi_weighted_wall_dist_frac_H")),
            ("strongest roll wall distance / H", metric("strongest_wall_dist_frac_H")),
            ("strongest roll z/H", metric("strongest_height_frac"))]
    rows = sorted([r for r in main if r["H"] == 10], key=lambda r: (r["model"], r["W"]))
    return markdown_table("### Horizontal aspect ratio (H = 10)", cols, rows)


def _strongest(r: dict) -> str:
    m = r["metrics"]
    s = m["rolls"][0] if m["rolls"] else {"wall_dist": float("nan"), "z": float("nan")}
    return f"({_f(s['wall_dist'], '.2f')}, {_f(s['z'], '.2f')})"


def convergence_table(ok: list[dict]) -> list[str]:
    cols = [("model", lambda r: r["model"]), ("change", lambda r: change_label(r) or "-"), BOX,
            ("N", lambda r: str(r["N"])), CYCLES, ("rolls", lambda r: str(r["metrics"]["n_rolls"])), CIRCULATION,
            ("psi-weighted z/H", metric("psi_weighted_height_frac")),
            ("psi-weighted wall dist / H", metric("psi_weighted_wall_dist_frac_H")),
            ("strongest roll (wall dist, z)", _strongest),
            ("rel. stderr of mean flux", lambda r: _f(r["flux_rel_stderr"], ".2g")),
            ("wall s", lambda r: _f(r["wall_s"], ".0f"))]
    keys = {(r["model"], r["W"], r["H"]) for r in ok if r["study"] in ("grid", "cycles")}
    rows = [r for k in sorted(keys)
            for r in sorted([r for r in ok if (r["model"], r["W"], r["H"]) == k],
                            key=lambda r: (change_label(r), r["N"], r["cycles"]))]
    return markdown_table("### Convergence (grid N cells per length 10; cycles C, last A averaged)", cols, rows)


def sensitivity_table(sens: list[dict]) -> list[str]:
    cols = [("change", change_label), BOX, ("N", lambda r: str(r["N"])), CYCLES, ROLLS, CIRCULATION,
            ("psi-weighted z/H", metric("psi_weighted_height_frac")),
            ("strongest roll z/H", metric("strongest_height_frac")),
            ("bulk max abs psi / max abs psi", metric("bulk_max_psi_ratio")),
            ("psi-weighted wall distance / H", metric("psi_weighted_wall_dist_frac_H")),
            ("strongest roll wall distance / H", metric("strongest_wall_dist_frac_H")),
            ("cycle-mean rho bottom / top",
             lambda r: f"{_f(r['metrics']['rho_profile'][0])} / {_f(r['metrics']['rho_profile'][-1])}"),
            ("bed surface z/H", optional_metric("bed_surface_frac")),
            ("locked rows up to z/H", optional_metric("locked_top_frac")),
            ("psi share in locked rows", optional_metric("psi_share_locked_rows"))]
    rows = sorted(sens, key=lambda r: (change_label(r), r["W"], r["H"], r["N"], r["cycles"]))
    return markdown_table("### Sensitivity of model B: a denser fill (mean density 0.5) and tau a decade either side",
                          cols, rows)


def tables(res: list[dict]) -> str:
    """All tables of the study as one markdown text."""
    main = [r for r in res if r["study"] in ("vertical", "horizontal")]
    lines = vertical_table(main) + [""] + horizontal_table(main) + [""] + convergence_table(res)
    sens = [r for r in res if r["study"] in ("density", "tau")]
    if sens:
        lines += [""] + sensitivity_table(sens)
    return "\n".join(lines) + "\n"
