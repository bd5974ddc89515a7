"""What both fit methods share: the parameters of each model and the result record."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from granconv.case import MODEL_PARAMETERS, with_overrides
from granconv.errors import InputError

# model → parameters that may be fitted, in order; DEFAULT_FREE are fitted unless told otherwise
PARAMS = {model: tuple(keys) for model, keys in MODEL_PARAMETERS.items()}
DEFAULT_FREE = {"A": ("T", "R"), "B": ("c0_sq", "mu", "tau")}
# where each parameter lives in the case file (one home: granconv.case.MODEL_PARAMETERS)
CASE_KEY = {name: tuple(key.split(".")) for keys in MODEL_PARAMETERS.values() for name, key in keys.items()}


def parse_free(model: str, text: str | None) -> tuple[str, ...]:
    """`--free T,R,chi` → a checked tuple of parameter names of `model`."""
    if not text:
        return DEFAULT_FREE[model]
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    for n in names:
        if n not in PARAMS[model]:
            raise InputError(f"--free: {n!r} is not a parameter of model {model}; allowed: {', '.join(PARAMS[model])}")
    if model == "A" and "T" not in names:
        raise InputError("--free: model A fits need T among the free parameters")
    if model == "B" and "c0_sq" not in names:
        raise InputError("--free: model B fits need c0_sq among the free parameters")
    return names


def case_value(case: dict, name: str) -> float:
    """Current (prior) value of a parameter from the case, model B's defaults resolved via `derived`."""
    if name in ("c0_sq", "mu"):
        return float(case["derived"][name])
    sec, key = CASE_KEY[name]
    return float(case[sec][key])


def with_params(case: dict, params: dict) -> dict:
    """A validated copy of `case` with the given parameter values written into their sections."""
    return with_overrides(case, {".".join(CASE_KEY[n]): float(v) for n, v in params.items()})


@dataclass
class MethodResult:
    """One method's answer: values, uncertainties, misfit, cost, and whether it converged."""
    method: str
    model: str
    values: dict
    stderr: dict                      # from the (linearised) covariance
    stderr_bootstrap: dict = field(default_factory=dict)
    fixed: dict = field(default_factory=dict)
    misfit: float = float("nan")      # method-specific, defined in `misfit_definition`
    misfit_definition: str = ""
    n_data: int = 0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0           # process CPU time: the cost measure that survives a shared machine
    converged: bool = True
    message: str = ""
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        def f(x):
            x = float(x)
            return x if np.isfinite(x) else None
        return {
            "method": self.method, "model": self.model,
            "params": {n: {"value": f(v), "stderr": f(self.stderr.get(n, np.nan)),
                           "stderr_bootstrap": f(self.stderr_bootstrap.get(n, np.nan))}
                       for n, v in self.values.items()},
            "fixed": {n: f(v) for n, v in self.fixed.items()},
            "misfit": f(self.misfit), "misfit_definition": self.misfit_definition,
            "n_data": int(self.n_data), "wall_time_s": f(self.wall_time_s), "cpu_time_s": f(self.cpu_time_s),
            "converged": bool(self.converged), "message": self.message, "extra": self.extra,
        }
