"""Are two artifacts about the same case? Checked from their recorded case configs and hashes.

Identical `case_hash` → same case. Otherwise the system itself (name, drive, box, grains,
fill) must agree — a difference there means fields and solution describe different
experiments, which is unusable input. Differences only in the stage settings (run, cg,
continuum, model_b: e.g. a solution made with fitted T and R) are allowed and reported.
"""
from __future__ import annotations

import json

from granconv.artifacts import config_hash
from granconv.case import case_config
from granconv.errors import InputError

SYSTEM = ("name", "drive", "box", "grains", "fill")


def _recorded(attrs: dict, path) -> dict:
    raw = attrs.get("case_json")
    if raw is None:
        raise InputError(f"{path}: no case_json attribute; cannot tell which case it belongs to")
    try:
        return json.loads(raw)
    except (TypeError, ValueError):
        raise InputError(f"{path}: case_json attribute is not valid JSON") from None


def _diff(a: dict, b: dict, sections) -> list[str]:
    out = []
    for s in sections:
        va, vb = a.get(s), b.get(s)
        if isinstance(va, dict) and isinstance(vb, dict):
            for k in sorted(set(va) | set(vb)):
                if va.get(k) != vb.get(k):
                    out.append(f"{s}.{k}: {va.get(k)!r} vs {vb.get(k)!r}")
        elif va != vb:
            out.append(f"{s}: {va!r} vs {vb!r}")
    return out


def check_same_case(case: dict, attrs: dict, path, what: str) -> list[str]:
    """Raise InputError when artifact `path` belongs to another case; return allowed setting differences."""
    want = case_config(case)
    if str(attrs.get("case_hash", "")) == config_hash(want):
        return []
    got = _recorded(attrs, path)
    bad = _diff(want, got, SYSTEM)
    if bad:
        raise InputError(f"{what} {path} was made from a different case than {case['name']!r} "
                         f"(recorded case hash {str(attrs.get('case_hash', ''))[:8]}; {bad[0]}); "
                         "allowed: artifacts of the same case only")
    return _diff(want, got, [s for s in want if s not in SYSTEM])
