"""Model parameters from a `granconv fit` result, and whether that fit can be used.

A fit is usable when its best method converged (no flag) and, where the method states it,
explains at least half of the data's variance (issue 11). An unusable fit is not an error:
`solve --fit` falls back to the case values with a warning and records why
(`parameter_source = "case (fit unusable)"` and `fit_problems` in solution_X.h5).
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

from granconv.case import with_overrides
from granconv.errors import InputError

from continuum.models import case_keys

MIN_VARIANCE_EXPLAINED = 0.5
RELATIVE_RESIDUAL = "relative weighted residual"  # misfit = ||W(Aθ − y)|| / ||W y||: explained = 1 − misfit²


@dataclass
class FittedParameters:
    path: str
    model: str
    method: str                          # the fit's best method
    values: dict                         # parameter name → {"value", "stderr"} (finite values only)
    overrides: dict                      # dotted case keys → fitted values
    variance_explained: float | None
    problems: list = field(default_factory=list)

    @property
    def usable(self) -> bool:
        return not self.problems

    def record(self, source: str) -> dict:
        """What solution_X.h5 stores about where its parameters came from."""
        return {"parameter_source": source, "fit_file": self.path, "fit_method": self.method,
                "fit_values": self.values, "fit_variance_explained": self.variance_explained,
                "fit_problems": list(self.problems)}


def variance_explained(method: dict) -> float | None:
    """Fraction of the data's variance the method explains, if it states it (or its misfit is relative)."""
    for src in (method, method.get("extra") or {}):
        v = src.get("variance_explained")
        if isinstance(v, (int, float)) and math.isfinite(v):
            return float(v)
    m = method.get("misfit")
    if isinstance(m, (int, float)) and math.isfinite(m) and \
            str(method.get("misfit_definition", "")).startswith(RELATIVE_RESIDUAL):
        return 1.0 - float(m) ** 2
    return None


def _stderr(p: dict):
    errs = [p.get(k) for k in ("stderr", "stderr_bootstrap")]
    errs = [float(e) for e in errs if isinstance(e, (int, float)) and math.isfinite(e)]
    return max(errs) if errs else None


def read_fit(path: str | Path, model: str) -> FittedParameters:
    """The fit's best parameters and the reasons (if any) not to use them; InputError if not a fit file."""
    p = Path(path)
    try:
        rec = json.loads(p.read_text())
        best = rec["best"]
        fit_model = rec.get("model", model)
    except FileNotFoundError:
        raise InputError(f"--fit {p}: file not found") from None
    except (OSError, ValueError, KeyError, TypeError):
        raise InputError(f"--fit {p}: not a granconv fit result (no 'best' parameters)") from None
    if fit_model != model:
        raise InputError(f"--fit {p}: a fit of model {fit_model}, not of model {model}")
    keys = case_keys(model)
    name = str(rec.get("best_method", "?"))
    method = (rec.get("methods") or {}).get(name) or {}
    values, overrides = {}, {}
    for n, entry in (best or {}).items():
        value = entry.get("value") if isinstance(entry, dict) else entry
        if n in keys and isinstance(value, (int, float)) and math.isfinite(value):
            values[n] = {"value": float(value), "stderr": _stderr(entry) if isinstance(entry, dict) else None}
            overrides[keys[n]] = float(value)
    ve = variance_explained(method)
    problems = []
    if not overrides:
        problems.append(f"no finite parameter of model {model} in 'best'")
    if rec.get("converged", method.get("converged", True)) is False:
        problems.append(f"{name} fit not converged: {rec.get('message') or method.get('message') or 'no reason given'}")
    if ve is not None and ve < MIN_VARIANCE_EXPLAINED:
        problems.append(f"{name} fit explains {ve:.0%} of the variance (< {MIN_VARIANCE_EXPLAINED:.0%})")
    return FittedParameters(str(p), model, name, values, overrides, ve, problems)


def case_at_fit(case: dict, path: str, model: str) -> tuple[dict, dict, dict]:
    """(case, overrides, record): the case at the fit's best values, or at its own values with a
    warning on stderr when the fit is unusable (not converged, flagged, too little variance explained)."""
    fit = read_fit(path, model)
    if fit.usable:
        try:
            return with_overrides(case, fit.overrides), fit.overrides, fit.record("fit")
        except InputError as e:
            fit.problems.append(f"fitted values unusable: {e}")
    at = []
    for n, key in case_keys(model).items():
        sec, k = key.split(".")
        if n in fit.values and case[sec].get(k) is not None:
            at.append(f"{n} = {case[sec][k]:g}")
    print(f"granconv: warning: fit {path} is unusable ({'; '.join(fit.problems)}); solving model {model} "
          f"at the case values ({', '.join(at) or 'its defaults'}) instead", file=sys.stderr)
    return case, {}, fit.record("case (fit unusable)")
