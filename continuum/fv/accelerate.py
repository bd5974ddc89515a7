"""Periodic-orbit accelerators of the period map U ↦ P(U) (one period of the time loop).

A periodic state is a fixed point U* = P(U*). Plain stepping converges like λⁿ, λ the
largest Floquet multiplier of the orbit; when λ is close to 1 that takes hundreds of
periods. `Anderson` (Anderson mixing, "type II", Walker & Ni 2011) extrapolates the next
start state from the last `depth` periods' residuals f = P(U) − U:

    γ = argmin ‖W(f_k − ΔF γ)‖₂,   U_{k+1} = P(U_k) − ΔG γ

(ΔF, ΔG the differences of successive residuals and period-end states; W scales density and
mass flux to their own magnitudes). Every ΔG column conserves mass, so the mixed state does
too. It starts once the plain residual is below `start_below` and has fallen in each of the
last `contracting` periods (far from the orbit, or in an irregular transient, the period map is
no contraction to extrapolate: started at 1e-2 alone, it took the fitted square bed 225 periods
instead of plain stepping's 121), and restarts from plain stepping whenever a mixed state
is not admissible (the scheme's state check: ρ > 0, ρ < ρmax, finite) or the residual grows
more than `grow` times its best. The time loop evaluates convergence on the true period map
(the residual of the period started from the mixed state), so acceleration never changes
what is called periodic.
"""
from __future__ import annotations

import numpy as np

ACCELERATORS = ("none", "anderson")


class Anderson:
    """Anderson mixing of the period map (see the module doc)."""

    def __init__(self, scheme, depth: int = 6, start_below: float = 1e-2, grow: float = 10.0, contracting: int = 5):
        self.scheme = scheme
        self.contracting = int(contracting)
        self.plain: list[float] = []
        self.engaged = False
        self.depth = int(depth)
        self.start_below = float(start_below)
        self.grow = float(grow)
        self.F: list[np.ndarray] = []
        self.G: list[np.ndarray] = []
        self.best = np.inf
        self.mixed = 0
        self.restarts = 0

    def _weights(self, U):
        w = np.empty(U.shape[0])
        w[0] = 1.0 / max(float(np.max(np.abs(U[0]))), 1e-300)
        w[1:3] = 1.0 / max(float(np.max(np.abs(U[1:3]))), 1e-300)
        if U.shape[0] > 3:  # an energy equation
            w[3:] = 1.0 / max(float(np.max(np.abs(U[3:]))), 1e-300)
        return w[:, None, None]

    def restart(self):
        self.F, self.G, self.best = [], [], np.inf
        self.engaged = False
        self.restarts += 1

    def __call__(self, U_start: np.ndarray, U_end: np.ndarray) -> np.ndarray:
        w = self._weights(U_end)
        f = (U_end - U_start) * w
        res = float(np.max(np.abs(f)))
        self.plain.append(res)
        if not self.engaged:   # wait for a contracting approach: an irregular transient is no orbit to extrapolate
            recent = self.plain[-self.contracting - 1:]
            if res > self.start_below or len(recent) <= self.contracting or \
                    any(b >= a for a, b in zip(recent, recent[1:])):
                return U_end
            self.engaged = True
        if res > self.grow * self.best:
            self.restart()
            return U_end
        self.best = min(self.best, res)
        self.F.append(f.ravel())
        self.G.append(U_end.ravel().copy())
        if len(self.F) > self.depth + 1:
            self.F.pop(0)
            self.G.pop(0)
        if len(self.F) < 2:
            return U_end
        dF = np.diff(np.array(self.F), axis=0).T
        dG = np.diff(np.array(self.G), axis=0).T
        gamma, *_ = np.linalg.lstsq(dF, self.F[-1], rcond=1e-10)
        U_new = (self.G[-1] - dG @ gamma).reshape(U_end.shape)
        if self.scheme.scan(U_new)[3]:
            self.restart()
            return U_end
        self.mixed += 1
        return U_new


def make_accelerator(name: str, scheme):
    """The accelerator called `name` for this scheme, or None for plain stepping."""
    if name == "none":
        return None
    if name == "anderson":
        return Anderson(scheme)
    raise ValueError(f"unknown accelerator {name!r}")
