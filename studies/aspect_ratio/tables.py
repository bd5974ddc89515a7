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


def vertical_table(main: list[dict]) -> list[str]:
    lines = ["### Vertical aspect ratio (W = 10)", "",
             "| model | H/W | grid | rolls (ccw/cw) | max abs psi | psi-weighted z/H | psi share top half | "
             "strongest roll z/H | highest roll z/H | lowest roll z/H | flux²-weighted z/H |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted([r for r in main if r["W"] == 10], key=lambda r: (r["model"], r["H"])):
        m = r["metrics"]
        lines.append(f"| {r['model']} | {r['H'] / r['W']:g} | {r['nx']}×{r['nz']} | {_rolls(m)} | "
                     f"{_f(m['circulation'], '.4g')} | {_f(m['psi_weighted_height_frac'])} | "
                     f"{_f(m['psi_share_top_half'])} | {_f(m['strongest_height_frac'])} | "
                     f"{_f(m['highest_roll_height_frac'])} | {_f(m['lowest_roll_height_frac'])} | "
                     f"{_f(m['flux_sq_weighted_height_frac'])} |")
    return lines


def horizontal_table(main: list[dict]) -> list[str]:
    lines = ["### Horizontal aspect ratio (H = 10)", "",
             "| model | W/H | grid | rolls (ccw/cw) | max abs psi | rolls > H from walls | "
             "bulk max abs psi / max abs psi | psi-weighted wall distance / H | "
             "strongest roll wall distance / H | strongest roll z/H |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted([r for r in main if r["H"] == 10], key=lambda r: (r["model"], r["W"])):
        m = r["metrics"]
        lines.append(f"| {r['model']} | {r['W'] / r['H']:g} | {r['nx']}×{r['nz']} | {_rolls(m)} | "
                     f"{_f(m['circulation'], '.4g')} | {m['bulk_rolls']} | {_f(m['bulk_max_psi_ratio'])} | "
                     f"{_f(m['psi_weighted_wall_dist_frac_H'])} | {_f(m['strongest_wall_dist_frac_H'])} | "
                     f"{_f(m['strongest_height_frac'])} |")
    return lines


def convergence_table(ok: list[dict]) -> list[str]:
    lines = ["### Convergence (grid N cells per length 10; cycles C, last A averaged)", "",
             "| model | change | W×H | N | C/A | rolls | max abs psi | psi-weighted z/H | "
             "psi-weighted wall dist / H | strongest roll (wall dist, z) | rel. stderr of mean flux | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    keys = {(r["model"], r["W"], r["H"]) for r in ok if r["study"] in ("grid", "cycles")}
    for k in sorted(keys):
        group = [r for r in ok if (r["model"], r["W"], r["H"]) == k]
        for r in sorted(group, key=lambda r: (change_label(r), r["N"], r["cycles"])):
            m = r["metrics"]
            s = m["rolls"][0] if m["rolls"] else {"wall_dist": float("nan"), "z": float("nan")}
            lines.append(f"| {r['model']} | {change_label(r) or '-'} | {r['W']:g}×{r['H']:g} | {r['N']} | "
                         f"{r['cycles']}/{r['avg']} | {m['n_rolls']} | {_f(m['circulation'], '.4g')} | "
                         f"{_f(m['psi_weighted_height_frac'])} | {_f(m['psi_weighted_wall_dist_frac_H'])} | "
                         f"({_f(s['wall_dist'], '.2f')}, {_f(s['z'], '.2f')}) | "
                         f"{_f(r['flux_rel_stderr'], '.2g')} | {_f(r['wall_s'], '.0f')} |")
    return lines


def sensitivity_table(sens: list[dict]) -> list[str]:
    lines = ["### Sensitivity of model B: a denser fill (mean density 0.5) and tau a decade either side", "",
             "| change | W×H | N | C/A | rolls (ccw/cw) | max abs psi | psi-weighted z/H | strongest roll z/H | "
             "bulk max abs psi / max abs psi | psi-weighted wall distance / H | strongest roll wall distance / H | "
             "cycle-mean rho bottom / top | bed surface z/H | locked rows up to z/H | psi share in locked rows |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(sens, key=lambda r: (change_label(r), r["W"], r["H"], r["N"], r["cycles"])):
        m = r["metrics"]
        lines.append(f"| {change_label(r)} | {r['W']:g}×{r['H']:g} | {r['N']} | {r['cycles']}/{r['avg']} | "
                     f"{_rolls(m)} | {_f(m['circulation'], '.4g')} | {_f(m['psi_weighted_height_frac'])} | "
                     f"{_f(m['strongest_height_frac'])} | {_f(m['bulk_max_psi_ratio'])} | "
                     f"{_f(m['psi_weighted_wall_dist_frac_H'])} | {_f(m['strongest_wall_dist_frac_H'])} | "
                     f"{_f(m['rho_profile'][0])} / {_f(m['rho_profile'][-1])} | "
                     f"{_f(m.get('bed_surface_frac'))} | {_f(m.get('locked_top_frac'))} | "
                     f"{_f(m.get('psi_share_locked_rows'))} |")
    return lines


def tables(res: list[dict]) -> str:
    """All tables of the study as one markdown text."""
    main = [r for r in res if r["study"] in ("vertical", "horizontal")]
    lines = vertical_table(main) + [""] + horizontal_table(main) + [""] + convergence_table(res)
    sens = [r for r in res if r["study"] in ("density", "tau")]
    if sens:
        lines += [""] + sensitivity_table(sens)
    return "\n".join(lines) + "\n"
