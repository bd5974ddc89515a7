"""When a solve has converged: a periodic orbit, a statistically stationary flow, or neither.

After every period the time loop hands its cycle-mean state C_k (and the phase bins) to a
`ConvergenceJudge`, which tests two criteria (docs/formats.md, "convergence"):

* **periodic**: the period map has a fixed point to `periodic_tol`: the largest of
  the change of the state over the period, the change of the cycle-mean fields from the
  previous period, each relative to its scale (max ρ̄; max |j| met in the period), and the net
  mass flux through every row, max_z |∫ C_k[jz] dx| / (max|j| W).
* **stationary**: after a transient cut by MSER (the truncation that minimises the variance of
  the remaining mean, searched over the first half of the run) on per-period summaries (the
  circulation max|ψ(C_k)| and the centre-of-mass height), with no drift left (Geweke-like z of
  the first 10 % against the last 50 % of the remainder, |z| < 3, variances scaled by the
  integrated autocorrelation time τ), over a window of at least 50 τ (and 50 periods), the
  standard error of the mean flow from batch means (≥ `min_batches` batches, each ≥ 2τ long)
  is below `stationary_tol` of max |ψ̄|, and so is the window-mean net row flux.

The per-period cycle means are kept as sums over blocks of equal length; when there are more
than `budget` blocks adjacent pairs are merged, so memory stays bounded for any cap.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from granconv.fields import Grid, stream_function

GEWEKE_Z_MAX = 3.0
TWO_PI = 2.0 * math.pi
WINDOW_TAUS = 50.0   # a stationary mean needs a window of at least 50 autocorrelation times (≥ 50 periods)
CRITERIA = ("periodic", "stationary")


@dataclass(frozen=True)
class Criteria:
    """What ends a run: `mode` auto | periodic | stationary | off, with the tolerances and the cap."""
    mode: str = "auto"
    min_cycles: int = 20
    max_cycles: int = 400
    periodic_tol: float = 1e-6
    stationary_tol: float = 0.1
    min_batches: int = 10

    def may_stop(self, criterion: str) -> bool:
        return self.mode == "auto" or self.mode == criterion


# ------------------------------------------------------------------------------ scalar series

def mser_cut(y) -> int:
    """MSER truncation point d ≤ n/2 minimising Σ_{i≥d}(y_i − ȳ_d)² / (n − d)²."""
    y = np.asarray(y, float)
    n = y.size
    if n < 4:
        return 0
    s1 = np.cumsum(y[::-1])[::-1]
    s2 = np.cumsum((y * y)[::-1])[::-1]
    d = np.arange(n // 2 + 1)
    m = n - d
    ss = s2[d] - s1[d] ** 2 / m
    score = np.maximum(ss, 0.0) / m**2
    return int(d[np.argmin(score)])


def autocorrelation_time(y) -> float:
    """Integrated autocorrelation time τ = 1 + 2 Σ ρ(t) (Sokal's window M ≥ 5 τ(M)); 1 for no correlation."""
    y = np.asarray(y, float)
    n = y.size
    if n < 4:
        return 1.0
    x = y - y.mean()
    var = float(x @ x)
    if var <= 1e-300 * max(1.0, float(np.abs(y).max()) ** 2) or var == 0.0:
        return 1.0
    f = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n] / var
    taus = 1.0 + 2.0 * np.cumsum(acf[1:n // 2 + 1])
    ok = np.nonzero(np.arange(1, taus.size + 1) >= 5.0 * taus)[0]
    tau = taus[ok[0]] if ok.size else np.max(taus)   # no window fits: the series is too short, be conservative
    return max(1.0, float(tau))


def geweke_z(y, tau: float) -> float:
    """z of the first 10 % mean against the last 50 % mean, variances inflated by τ."""
    y = np.asarray(y, float)
    n = y.size
    a, b = y[: max(2, n // 10)], y[n - max(2, n // 2):]
    diff = a.mean() - b.mean()
    var = tau * (a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
    scale = max(float(np.abs(y).max()), 1e-300)
    if var <= (1e-14 * scale) ** 2:
        return 0.0 if abs(diff) <= 1e-12 * scale else math.inf
    return float(diff / math.sqrt(var))


# ------------------------------------------------------------------------------ block store

class BlockStore:
    """Per-period arrays kept as sums over consecutive blocks of `size` periods (≤ `budget` blocks)."""

    def __init__(self, budget: int = 128):
        self.budget = int(budget)
        self.size = 1
        self.blocks: list[list] = []   # [first period, count, sum]
        self.pending: list | None = None

    def add(self, k: int, arr: np.ndarray) -> None:
        if self.pending is None:
            self.pending = [k, 0, np.zeros_like(arr)]
        self.pending[1] += 1
        self.pending[2] += arr
        if self.pending[1] >= self.size:
            self.blocks.append(self.pending)
            self.pending = None
            if len(self.blocks) > self.budget:
                self._merge()

    def _merge(self) -> None:
        b = self.blocks
        merged = [[b[i][0], b[i][1] + b[i + 1][1], b[i][2] + b[i + 1][2]] for i in range(0, len(b) - 1, 2)]
        self.pending = b[-1] if len(b) % 2 else None
        self.blocks = merged
        self.size *= 2

    def since(self, k0: int) -> tuple[list, list | None]:
        """Full blocks starting at or after period k0, and the partial pending block (if it does)."""
        full = [blk for blk in self.blocks if blk[0] >= k0]
        pend = self.pending if self.pending is not None and self.pending[0] >= k0 else None
        return full, pend

    def first_start_at_or_after(self, k0: int) -> int | None:
        for blk in self.blocks + ([self.pending] if self.pending else []):
            if blk[0] >= k0:
                return int(blk[0])
        return None


# ------------------------------------------------------------------------------ the judge

@dataclass
class Verdict:
    """The outcome of a run: the criterion met, residuals, the averaging window and error samples."""
    criterion: str                 # periodic | stationary | none
    residual: float                # of the criterion met; NaN for none
    periodic_residual: float       # of the last period
    stationary_residual: float     # of the final window (inf when there are too few batches)
    periods: int                   # periods integrated
    window: tuple                  # periods [first, end) in the cycle mean
    phase_window: tuple            # periods [first, end) in the phase bins
    mean: np.ndarray               # mean state over the window (3, nz, nx)
    phase: np.ndarray              # phase-bin means (nph, 3, nz, nx)
    samples: list                  # batch means (stationary/none) or the last two cycle means (periodic)
    error_kind: str                # batch_means | period_change | none
    transient: int = 0
    autocorrelation_periods: float = 1.0
    batch_periods: int = 0
    geweke_z: float = 0.0
    history: dict = field(default_factory=dict)
    phase_points: np.ndarray | None = None  # states at the phases 2πk/N over the same window as `phase`

    def stderr(self, fields_of) -> dict:
        """Standard error of every field fields_of(U) gives: batch means, or |ΔC| of a periodic orbit."""
        return sample_stderr(self.samples, self.error_kind, fields_of)

    def attrs(self) -> dict:
        return {"convergence": self.criterion, "convergence_residual": float(self.residual),
                "periodic_residual": float(self.periodic_residual),
                "stationary_residual": float(self.stationary_residual), "periods": int(self.periods),
                "window_first": int(self.window[0]), "window_end": int(self.window[1]),
                "phase_window_first": int(self.phase_window[0]), "transient_periods": int(self.transient),
                "autocorrelation_periods": float(self.autocorrelation_periods),
                "batches": len(self.samples) if self.error_kind == "batch_means" else 0,
                "batch_periods": int(self.batch_periods), "error_bars": self.error_kind,
                "geweke_z": float(self.geweke_z)}


def sample_stderr(samples, kind: str, fields_of) -> dict:
    """Per-field standard errors from samples of the state: batch means (std/√n) or a period change |ΔC|."""
    if kind == "none" or len(samples) < 2:
        return {}
    per = [fields_of(s) for s in samples]
    out = {}
    for name in per[0]:
        stack = np.stack([p[name] for p in per])
        if kind == "period_change":
            out[name] = np.abs(stack[-1] - stack[-2])
        else:
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # cells masked (NaN) in every batch
                out[name] = np.nanstd(stack, axis=0, ddof=1) / math.sqrt(len(per))
    return out


class ConvergenceJudge:
    """Decides after every period whether the run is periodic or stationary (see module doc)."""

    def __init__(self, criteria: Criteria, grid: Grid, phase_bins: int, budget: int = 128):
        self.c = criteria
        self.grid = grid
        self.nph = int(phase_bins)
        self.cycles = BlockStore(budget)
        self.phases = BlockStore(8)
        self.points = BlockStore(8)
        self.last_points = None
        self.circulation: list[float] = []
        self.centre_of_mass: list[float] = []
        self.periodic_history: list[float] = []
        self.mass_moved: list[np.ndarray] = []   # cumulative mass moved up through each row, per period
        self.prev_C = self.last_C = self.last_phase = None
        self.jmax = 0.0
        self.stopped_by: str | None = None

    @property
    def periods(self) -> int:
        return len(self.circulation)

    def flow(self, U: np.ndarray) -> np.ndarray:
        """ψ of the mass flux of state U (jz itself in a 1D column)."""
        if self.grid.nx < 2:
            return U[2]
        return stream_function(U[1], U[2], self.grid)[0]

    def end_period(self, U_start, U_end, C, phase_bins, jmax: float, phase_points=None) -> bool:
        """Record period k (states at its ends, cycle mean C, phase bins and, optionally, the states at
        the phases 2πk/N); True when the run may stop."""
        k = self.periods
        self.jmax = max(self.jmax, float(jmax), 1e-300)
        self.prev_C, self.last_C, self.last_phase = self.last_C, C.copy(), phase_bins.copy()
        self.cycles.add(k, C)
        self.phases.add(k, phase_bins)
        if phase_points is not None:
            self.last_points = phase_points.copy()
            self.points.add(k, phase_points)
        self.periodic_history.append(self._periodic_residual(U_start, U_end, C))
        self.circulation.append(float(np.max(np.abs(self.flow(C)))) if self.grid.nx >= 2 else 0.0)
        z = self.grid.z[:, None]
        self.centre_of_mass.append(float(np.sum(C[0] * z) / max(np.sum(C[0]), 1e-300)))
        if k + 1 < self.c.min_cycles:
            return False
        if self.c.may_stop("periodic") and self.periodic_history[-1] < self.c.periodic_tol:
            self.stopped_by = "periodic"
        elif self.c.may_stop("stationary") and self._stationary()["met"]:
            self.stopped_by = "stationary"
        return self.stopped_by is not None

    def _mass_below(self, U) -> np.ndarray:
        """Mass below each interior face between rows (the faces' net flux integrates to its change)."""
        return np.cumsum(U[0].sum(axis=1))[:-1] * self.grid.dx * self.grid.dz

    def _row_flux(self, k0: int, k1: int) -> float:
        """Mean net mass flux through every row over periods [k0, k1), relative to max|j| W."""
        if k1 <= k0:
            return math.inf
        flux = (self.mass_moved[k1] - self.mass_moved[k0]) / (TWO_PI * (k1 - k0))
        return float(np.max(np.abs(flux), initial=0.0) / (self.jmax * self.grid.width))

    def _periodic_residual(self, U_start, U_end, C) -> float:
        rho_scale = max(float(np.max(C[0])), 1e-300)
        moved = self._mass_below(U_end) - self._mass_below(U_start)
        if not self.mass_moved:
            self.mass_moved.append(np.zeros_like(moved))
        self.mass_moved.append(self.mass_moved[-1] + moved)
        k = self.periods
        parts = [np.max(np.abs(U_end[0] - U_start[0])) / rho_scale,
                 np.max(np.abs(U_end[1:3] - U_start[1:3])) / self.jmax, self._row_flux(k, k + 1)]
        if U_end.shape[0] > 3:  # an energy equation: E relative to its largest value
            parts.append(np.max(np.abs(U_end[3] - U_start[3])) / max(float(np.max(np.abs(C[3]))), 1e-300))
        if self.prev_C is not None:
            parts += [np.max(np.abs(C[0] - self.prev_C[0])) / rho_scale,
                      np.max(np.abs(C[1:3] - self.prev_C[1:3])) / self.jmax]
            if C.shape[0] > 3:
                parts += [np.max(np.abs(C[3:] - self.prev_C[3:])) / max(float(np.max(np.abs(C[3:]))), 1e-300)]
        else:
            parts.append(math.inf)
        return float(max(parts))

    def _batches(self, k0: int, batch_periods: int):
        """Mean over periods ≥ k0 and batch means (each ≥ batch_periods long, counted from the end)."""
        full, pend = self.cycles.since(k0)
        total = sum(b[1] for b in full) + (pend[1] if pend else 0)
        mean = (sum(b[2] for b in full) + (pend[2] if pend else 0.0)) / max(total, 1)
        batches, acc, count = [], None, 0
        for blk in reversed(full):
            acc = blk[2].copy() if acc is None else acc + blk[2]
            count += blk[1]
            if count >= batch_periods:
                batches.append(acc / count)
                acc, count = None, 0
        return mean, batches[::-1], total

    def _stationary(self) -> dict:
        """Transient cut, drift test and batch-means standard error of the mean flow."""
        series = [np.asarray(self.circulation), np.asarray(self.centre_of_mass)]
        cut = max(mser_cut(s) for s in series)
        k0 = self.cycles.first_start_at_or_after(cut)
        k0 = cut if k0 is None else k0
        post = [s[k0:] for s in series]
        taus = [autocorrelation_time(p) for p in post]
        z = max(abs(geweke_z(p, t)) for p, t in zip(post, taus)) if post[0].size >= 4 else math.inf
        tau = max(taus)
        bp = max(1, int(math.ceil(2.0 * tau)), self.cycles.size)
        mean, batches, total = self._batches(k0, bp)
        res = math.inf
        if len(batches) >= 2:
            flow_mean = np.max(np.abs(self.flow(mean)))
            flows = np.stack([self.flow(b) for b in batches])
            se = float(np.max(flows.std(axis=0, ddof=1))) / math.sqrt(len(batches))
            floor = 1e-12 * self.jmax * self.grid.height
            scale = flow_mean if flow_mean > floor else self.jmax * (self.grid.height if self.grid.nx >= 2 else 1.0)
            res = max(se / scale, self._row_flux(k0, self.periods))
        long_enough = self.periods - k0 >= WINDOW_TAUS * tau
        met = long_enough and len(batches) >= self.c.min_batches and z < GEWEKE_Z_MAX and res <= self.c.stationary_tol
        return {"met": bool(met), "residual": res, "k0": k0, "cut": cut, "tau": tau, "z": z,
                "mean": mean, "batches": batches, "batch_periods": bp, "total": total}

    def _phase_mean(self, k0: int, store=None, last=None):
        """Mean of the phase-resolved record (`store`: bin means by default) over periods ≥ k0."""
        store = self.phases if store is None else store
        full, pend = store.since(k0)
        blocks = full + ([pend] if pend else [])
        if not blocks:
            return (self.last_phase if last is None else last), (self.periods - 1, self.periods)
        count = sum(b[1] for b in blocks)
        return sum(b[2] for b in blocks) / count, (int(blocks[0][0]), self.periods)

    def verdict(self) -> Verdict:
        """The criterion met at the end of the run (periodic tested first), with its fields."""
        n = self.periods
        if n == 0:
            raise ValueError("no complete period to judge")
        p_res = self.periodic_history[-1]
        hist = {"periodic_residual": list(self.periodic_history), "circulation": list(self.circulation),
                "centre_of_mass": list(self.centre_of_mass)}
        st = self._stationary()
        if p_res < self.c.periodic_tol and self.prev_C is not None:
            return Verdict("periodic", p_res, p_res, st["residual"], n, (n - 1, n), (n - 1, n), self.last_C,
                           self.last_phase, [self.prev_C, self.last_C], "period_change", history=hist,
                           phase_points=self.last_points)
        criterion = "stationary" if st["met"] else "none"
        residual = st["residual"] if st["met"] else math.nan
        phase, pwin = self._phase_mean(st["k0"])
        points = self._phase_mean(st["k0"], self.points, self.last_points)[0] if self.last_points is not None else None
        kind = "batch_means" if len(st["batches"]) >= 2 else "none"
        return Verdict(criterion, residual, p_res, st["residual"], n, (st["k0"], n), pwin, st["mean"], phase,
                       st["batches"], kind, st["k0"], st["tau"], st["batch_periods"], st["z"], hist, points)
