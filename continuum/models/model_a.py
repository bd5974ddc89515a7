"""Model A (Hayakawa & Hong), in the box frame and the paper's units:

    ∂t ρ + ∇·(ρv) = 0
    ∂t v + (v·∇)v = ẑ(Γ sin t − 1) − ∇P/ρ + (1/R)[∇²v + χ∇(∇·v)],   P = Tρ/(1 − bρ)

Parameters: continuum.T, .R, .chi, .b and drive.gamma.
"""
from __future__ import annotations

import math

import numpy as np

from granconv.errors import InputError

from continuum.models.base import ModelBase, eos_isothermal


class Model(ModelBase):
    name = "A"
    eos = staticmethod(eos_isothermal)

    def __init__(self, case: dict):
        super().__init__(case)
        c = case["continuum"]
        self.T, self.R, self.chi, self.b = float(c["T"]), float(c["R"]), float(c["chi"]), float(c["b"])
        self.gamma = float(case["drive"]["gamma"])
        if not self.T > 0:
            raise InputError(f"continuum.T = {self.T!r} is invalid; allowed: T > 0")
        if not self.R > 0:
            raise InputError(f"continuum.R = {self.R!r} is invalid; allowed: R > 0")
        if not self.gamma >= 0:
            raise InputError(f"drive.gamma = {self.gamma!r} is invalid; allowed: gamma >= 0")
        if self.chi < 0:
            raise InputError(f"continuum.chi = {self.chi!r} is invalid; allowed: chi >= 0")
        if self.b < 0:
            raise InputError(f"continuum.b = {self.b!r} is invalid; allowed: b >= 0")
        self.eos_params = np.array([self.T, self.b])
        self.nu = 1.0 / self.R
        self.rho_max = 1.0 / self.b if self.b > 0 else math.inf

    def body_force(self, t: float) -> tuple[float, float]:
        return 0.0, self.gamma * math.sin(t) - 1.0

    def rest_acceleration(self, rho):
        return -1.0 + 0.0 * rho

    def check_initial(self, rho: np.ndarray) -> None:
        top = float(np.max(rho))
        if self.b * top >= 1:
            raise InputError(f"continuum.b = {self.b:g} is invalid: b * rho_max = {self.b * top:.4g} in the "
                             f"initial (hydrostatic) state; allowed: b < {1 / top:.4g}")

    def describe(self) -> dict:
        return {**super().describe(), "T": self.T, "R": self.R, "chi": self.chi, "b": self.b,
                "gamma": self.gamma}
