"""What both fit methods share: the parameters of each model (from its declaration) and the result record."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from granconv.case import parameter_values, with_overrides
from granconv.errors import InputError

from continuum.models import case_keys, declaration, fitted_parameters


def parameters(model: str) -> tuple[str, ...]:
    """The parameters of `model` that may be fitted, in declaration order."""
    return tuple(declaration(model).PARAMETERS)


def default_free(model: str) -> tuple[str, ...]:
    """The parameters fitted unless told otherwise (declared `fitted=True`)."""
    return fitted_parameters(declaration(model))


def with_role(model: str, role: str) -> str | None:
    """The parameter of `model` that plays `role` in the momentum equation, or None."""
    return next((n for n, p in declaration(model).PARAMETERS.items() if p.role == role), None)


def parse_free(model: str, text: str | None) -> tuple[str, ...]:
    """`--free T,R,chi` → a checked tuple of parameter names of `model`."""
    if not text:
        return default_free(model)
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    allowed = parameters(model)
    for n in names:
        if n not in allowed:
            raise InputError(f"--free: {n!r} is not a parameter of model {model}; allowed: {', '.join(allowed)}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"--free {text}: {', '.join(twice)} given twice; allowed: each parameter of model {model} "
                         f"at most once ({', '.join(allowed)})")
    pressure = with_role(model, "pressure")
    if pressure is not None and pressure not in names:
        raise InputError(f"--free: model {model} fits need {pressure} among the free parameters")
    return names


def case_value(case: dict, model: str, name: str) -> float:
    """Current (prior) value of a parameter of `model` in the case, defaults resolved."""
    return float(parameter_values(declaration(model), case)[name])


def with_params(case: dict, model: str, params: dict) -> dict:
    """A validated copy of `case` with the given parameter values written into their sections."""
    keys = case_keys(model)
    return with_overrides(case, {keys[n]: float(v) for n, v in params.items()})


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
