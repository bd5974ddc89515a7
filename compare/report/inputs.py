"""What the report reads: case directories, checked up front, and the optional extras
(fit results, stability_A.h5, benchmark tables). Nothing is written here."""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from granconv.case import load_case
from granconv.errors import InputError
from granconv.fields import read_fields

from compare.comparison.run_dir import require


SENSES = ("ccw", "cw")


def check_compare_record(cj: Path, cmp: dict) -> None:
    """What the report dereferences in compare.json has its kind: models a list of names, every roll
    a sense in SENSES at finite x, z (a foreign or hand-edited file: one line, never a traceback)."""
    models = cmp.get("models")
    if not isinstance(models, list) or not all(isinstance(m, str) for m in models):
        raise InputError(f"{cj}: models = {models!r} is invalid; allowed: a list of model names")
    rolls = cmp.get("rolls")
    if not isinstance(rolls, dict):
        raise InputError(f"{cj}: rolls = {str(rolls)[:40]!r} is invalid; allowed: a table of roll lists per source")
    for src, rec in rolls.items():
        for i, r in enumerate((rec or {}).get("rolls", []) if isinstance(rec, dict) else [None]):
            if not isinstance(r, dict) or r.get("sense") not in SENSES:
                got = r.get("sense") if isinstance(r, dict) else r
                raise InputError(f"{cj}: rolls.{src}.rolls[{i}].sense = {got!r} is invalid; allowed: one of "
                                 f"{', '.join(map(repr, SENSES))}")
            for k in ("x", "z"):
                v = r.get(k)
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                    raise InputError(f"{cj}: rolls.{src}.rolls[{i}].{k} = {v!r} is invalid; allowed: a finite number")


class Case:
    """Everything the report needs from one case directory, checked up front."""

    def __init__(self, d: Path):
        self.dir = d
        self.case = load_case(require(d, "case.toml"))
        self.fields = read_fields(require(d, "fields.h5"), "fields")
        cj = d / "compare.json"
        if not cj.exists():
            raise InputError(f"run dir {d}: missing compare.json (made by: granconv compare {d})")
        try:
            self.cmp = json.loads(cj.read_text())
        except ValueError:
            raise InputError(f"{cj}: not valid JSON") from None
        if self.cmp.get("stage") != "compare" or self.cmp.get("case") != self.case["name"]:
            raise InputError(f"{cj}: not the compare result of case {self.case['name']!r}")
        if self.cmp.get("inputs", {}).get("fields") != str(self.fields.attrs.get("input_hash", "")):
            raise InputError(f"{cj}: made from other fields than {d / 'fields.h5'}; "
                             f"allowed: rerun granconv compare {d}")
        check_compare_record(cj, self.cmp)
        self.models = list(self.cmp["models"])
        self.sols = {}
        for m in self.models:
            s = read_fields(require(d, f"solution_{m}.h5"), f"solution {m}")
            if self.cmp["inputs"].get(f"solution_{m}") != str(s.attrs.get("input_hash", "")):
                raise InputError(f"{cj}: made from another solution_{m}.h5; allowed: rerun granconv compare {d}")
            self.sols[m] = s
        self.fits = {}
        for m in self.models:
            p = d / f"fit_{m}.json"
            if p.exists():
                try:
                    self.fits[m] = json.loads(p.read_text())
                except ValueError:
                    raise InputError(f"{p}: not valid JSON") from None
        self.stability = d / "stability_A.h5" if (d / "stability_A.h5").exists() else None

    @property
    def name(self) -> str:
        return self.case["name"]


def read_stability(path: Path):
    """σ_eff(q) curves, Γc, q_m and the parameters (T, R, height, width) from stability_A.h5.

    Layout of docs/model_a_stability.md: q (nq), sigma_eff (nΓ, nq) with gamma (nΓ), gamma_c, q_m;
    per-Γ groups are accepted too.
    """
    curves, gc, qm, attrs = [], None, None, {}
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: f.attrs[k] for k in ("T", "R", "height", "width") if k in f.attrs}
            def scalar(name):
                if name in f:
                    return float(np.asarray(f[name][()]).ravel()[0])
                if name in f.attrs:
                    return float(np.asarray(f.attrs[name]).ravel()[0])
                return None
            gc, qm = scalar("gamma_c"), scalar("q_m")
            if "sigma_eff" in f and isinstance(f["sigma_eff"], h5py.Dataset):
                s = np.asarray(f["sigma_eff"][()], float)
                q = np.asarray(f["q"][()], float)
                gam = np.atleast_1d(np.asarray(f["gamma"][()], float)) if "gamma" in f else \
                    np.atleast_1d(np.asarray(f["sigma_eff"].attrs.get("gamma", np.nan), float))
                s2 = np.atleast_2d(s)
                if s2.shape[-1] != q.size and s2.shape[0] == q.size:
                    s2 = s2.T
                for g, row in zip(gam, s2):
                    curves.append({"gamma": float(g), "q": q, "sigma": row})
            else:
                grp = f["sigma_eff"] if "sigma_eff" in f else f
                for k in grp:
                    obj = grp[k]
                    if isinstance(obj, h5py.Group) and "sigma_eff" in obj and "q" in obj:
                        g = obj.attrs.get("gamma", obj["gamma"][()] if "gamma" in obj else np.nan)
                        curves.append({"gamma": float(np.asarray(g).ravel()[0]), "q": obj["q"][()],
                                       "sigma": obj["sigma_eff"][()]})
                    elif isinstance(obj, h5py.Dataset) and "q" in f and k not in ("q", "gamma_c", "q_m"):
                        g = obj.attrs.get("gamma")
                        if g is not None:
                            curves.append({"gamma": float(g), "q": f["q"][()], "sigma": obj[()]})
    except (OSError, KeyError, ValueError):
        raise InputError(f"{path}: not a readable stability file (expected q, sigma_eff per Γ, gamma_c, q_m)") from None
    curves.sort(key=lambda c: c["gamma"])
    return curves, gc, qm, attrs


def bench_rows(docs: Path) -> list[dict]:
    """docs/bench/*.json flattened to (key, value) rows, one table per file; unreadable files noted."""
    out = []
    for p in sorted((docs / "bench").glob("*.json")) if (docs / "bench").is_dir() else []:
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError):
            out.append({"title": p.stem, "error": f"{p.name}: unreadable JSON, skipped", "rows": []})
            continue
        out.append({"title": p.stem, "error": None, "rows": _flatten(data)[:60]})
    return out


def _flatten(d, prefix=""):
    rows = []
    if isinstance(d, dict):
        for k, v in d.items():
            rows.extend(_flatten(v, f"{prefix}{k}." if not isinstance(v, (int, float, str, bool)) and v is not None
                                 else f"{prefix}{k}"))
    elif isinstance(d, list):
        if all(isinstance(x, (int, float)) for x in d) and len(d) <= 12:
            rows.append((prefix.rstrip("."), ", ".join(f"{float(x):.3g}" for x in d)))
        else:
            for i, v in enumerate(d[:20]):
                rows.extend(_flatten(v, f"{prefix}{i}."))
    else:
        rows.append((prefix.rstrip("."), d))
    return rows
