"""Running moments of per-cycle means: means, standard errors and ratio (Favre) averages.

Each sample is one whole cycle's mean field (or, for a phase bin, that bin's
field in one cycle), so the standard errors come from cycle-to-cycle scatter.
Velocities and temperatures are ratios of averages (⟨j⟩/⟨ρ⟩, ⟨σ⟩/⟨ρ⟩); their
standard errors use the ratio-estimator (delta-method) variance of the
residuals Q_c − r ρ_c. Everything is kept as running sums of deviations from the
first sample (so memory stays fixed and a constant field has exactly zero error,
without the cancellation of Σq² − n·mean²).
"""
from __future__ import annotations

import numpy as np


class Moments:
    """Running sums over samples Q_c of shape (nf, ...), field 0 being ρ; d = Q_c − Q_first.

    `fused` (class attribute): add in one numba pass (`kernels.moments_add`, bit-identical to the
    numpy expression, 4x faster at 14 x 64 x 64); False: the numpy expression (the reference)."""

    fused = True

    def __init__(self, shape: tuple[int, ...]):
        self.n = 0
        self.ref = np.zeros(shape)
        self.s1 = np.zeros(shape)   # Σ d
        self.s2 = np.zeros(shape)   # Σ d²
        self.cr = np.zeros(shape)   # Σ d_ρ d

    def add(self, q: np.ndarray) -> None:
        if self.n == 0:
            self.ref[...] = q
        self.n += 1
        if self.fused and q.ndim >= 2 and q.flags.c_contiguous and q.dtype == np.float64:
            from coarse_grain.kernels import moments_add  # numba, one fused pass (imported once, when used)

            nf = q.shape[0]
            moments_add(q.reshape(nf, -1), self.ref.reshape(nf, -1), self.s1.reshape(nf, -1),
                        self.s2.reshape(nf, -1), self.cr.reshape(nf, -1))
            return
        d = q - self.ref
        self.s1 += d
        self.s2 += d * d
        self.cr += d[0] * d

    def mean(self) -> np.ndarray:
        if self.n == 0:
            return np.full(self.s1.shape, np.nan)
        return self.ref + self.s1 / self.n

    def stderr(self) -> np.ndarray:
        n = self.n
        if n < 2:
            return np.full(self.s1.shape, np.nan)
        var = np.maximum(self.s2 - self.s1 * self.s1 / n, 0.0) / (n - 1)
        return np.sqrt(var / n)

    def ratio(self, f: int, floor: float, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """r = scale·⟨Q_f⟩/⟨ρ⟩ and its standard error; NaN where ⟨ρ⟩ < floor (or no samples)."""
        n = self.n
        if n == 0:
            nan = np.full(self.s1.shape[1:], np.nan)
            return nan, nan.copy()
        rho = self.ref[0] + self.s1[0] / n
        ok = rho >= floor
        safe = np.where(ok, rho, 1.0)
        r = (self.ref[f] + self.s1[f] / n) / safe
        if n >= 2:
            su = self.s1[f] - r * self.s1[0]                         # Σ (d_f − r d_ρ)
            su2 = self.s2[f] - 2 * r * self.cr[f] + r * r * self.s2[0]  # Σ (d_f − r d_ρ)²
            e2 = su2 - su * su / n                                    # Σ (Q_f − r ρ)², as Σ e = 0
            se = np.sqrt(np.maximum(e2, 0.0) / (n - 1) / n) / safe
        else:
            se = np.full(r.shape, np.nan)
        r = np.where(ok, r * scale, np.nan)
        se = np.where(ok, se * abs(scale), np.nan)
        return r, se
