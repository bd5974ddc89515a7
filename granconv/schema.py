"""The pieces a schema is made of: a typed, bounded key (`Field`) and its check.

Used by the case file (`granconv.case`) and by the model declarations
(`continuum/models/<name>.py`), whose parameters are `Parameter`s: fields that also
carry units, whether they are fitted by default, and how they enter the momentum
equation (`role`, read by the equation-based fit).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from granconv.errors import InputError


@dataclass(frozen=True)
class Field:
    kind: type | tuple  # float, int, bool, str; or a tuple of allowed strings
    default: Any
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    doc: str = ""
    optional: bool = False  # default None allowed

    def range_text(self) -> str:
        if isinstance(self.kind, tuple):
            return "one of " + ", ".join(repr(c) for c in self.kind)
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "a string"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        lb = "(" if self.lo_open or self.lo is None else "["
        rb = ")" if self.hi_open or self.hi is None else "]"
        what = "an integer" if self.kind is int else "a number"
        return f"{what} in {lb}{lo}, {hi}{rb}"

    def contains(self, value: float) -> bool:
        """Is the number inside the field's range?"""
        if self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)):
            return False
        return not (self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi)))


@dataclass(frozen=True)
class Parameter(Field):
    """A model parameter: a float case key with units, a default fit flag and an equation role.

    role (how the equation fit treats it): "pressure" (P is proportional to it),
    "viscosity" (ν = value), "inverse_viscosity" (ν = 1/value), "bulk_ratio" (χ),
    "relaxation_time" (τ of the relaxation source); "" for a parameter that enters
    non-linearly (profiled by the equation fit inside `fit_range`).
    """
    units: str = ""
    fitted: bool = False            # fitted unless the user names the free parameters
    role: str = ""
    fit_range: object = None        # (lo, hi) searched by the fits, or a function of the data's max ρ
                                    # giving it (None: the field's range)
    inf_ok: bool = False            # +inf accepted from Python (not TOML): switches its term off


def number(default, lo=None, hi=None, doc="", lo_open=False, hi_open=False, optional=False) -> Field:
    return Field(float, default, lo, hi, lo_open, hi_open, doc, optional)


def integer(default, lo=None, hi=None, doc="", optional=False) -> Field:
    return Field(int, default, lo, hi, False, False, doc, optional)


def choice(default, *choices, doc="") -> Field:
    return Field(tuple(choices), default, doc=doc)


def parameter(default, lo=None, hi=None, *, units="", doc="", fitted=False, role="", fit_range=None,
              lo_open=False, hi_open=False, optional=False, inf_ok=False) -> Parameter:
    return Parameter(float, default, lo, hi, lo_open, hi_open, doc, optional, units, fitted, role, fit_range, inf_ok)


def invalid(key: str, value, fld: Field | None = None, why: str | None = None) -> InputError:
    rng = why or f"allowed: {fld.range_text()}"
    return InputError(f"case: {key} = {value!r} is invalid; {rng}")


def check_value(key: str, value, fld: Field):
    """The value converted to the field's type, or InputError naming the key and the allowed range."""
    if value is None and fld.optional:
        return None
    if isinstance(fld.kind, tuple):
        if value not in fld.kind:
            raise invalid(key, value, fld)
        return value
    if fld.kind in (bool, str):
        if not isinstance(value, fld.kind):
            raise invalid(key, value, fld)
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise invalid(key, value, fld)
    if fld.kind is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise invalid(key, value, fld)
            value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise invalid(key, value, fld)
    if not fld.contains(value):
        raise invalid(key, value, fld)
    return value


MAX_CELLS = 4096  # cells along one axis of any grid (a fields.h5, a solve, a fit's solves)


def flag(name: str, kind: type = int, lo: float | None = None, hi: float | None = None, *,
         like: Field | None = None, lo_open: bool = False):
    """An argparse `type` for a numeric command-line flag: every number has a range (docs/reliability.md).

    `like`: take the kind and range from a case field (e.g. `--nz` from continuum.nz); `lo`/`hi`
    given beside it override its bounds. Out of range or not a number → argparse's one-line error.
    """
    import argparse

    base = like or Field(kind, None)
    fld = Field(like.kind if like else kind, None, base.lo if lo is None else lo, base.hi if hi is None else hi,
                lo_open or (base.lo_open and lo is None), base.hi_open and hi is None)

    def convert(text: str):
        try:
            value = fld.kind(text) if fld.kind is int else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is invalid; allowed: {fld.range_text()}") from None
        if (fld.kind is float and not math.isfinite(value)) or not fld.contains(value):
            raise argparse.ArgumentTypeError(f"{name} = {text} is invalid; allowed: {fld.range_text()}")
        return value
    convert.__name__ = name  # argparse names the type in its messages
    return convert
