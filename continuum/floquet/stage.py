"""The stability stage: σ_eff(q) of model A's bouncing state, its maximum, q_m and Γc.

    from continuum.floquet.stage import StabilityStage
    StabilityStage("case.toml", "runs/tiny", gamma_scan=(1.0, 1.4, 3), find_gamma_c=True).run()

Parameters: model A's declared defaults, then the case, then the keyword values. With an output
directory the result is CASE_DIR/stability_A.h5 (layout in docs/model_a_stability.md), written
by the lifecycle (`granconv.stage`); without one the stage only computes and prints.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from granconv.errors import InputError
from granconv.stage import Inputs, Stage, Writer

STABILITY_VERSION = "stability-A/1 (staggered FV + RK4 tangent linear, ARPACK)"
REFERENCE = {"mean_density": 0.5, "H": 10.0, "W": 10.0, "gamma": 1.2}  # beside model A's declared defaults


@dataclass
class StabilityResult:
    scans: list
    gamma_c: float | None = None
    q_m: float | None = None
    search: list = field(default_factory=list)   # every (Γ, σ_max, q_max) the root finder evaluated
    base: tuple | None = None                    # (t, z, zf, rho0, w0) over one period at the first Γ
    seconds: float = 0.0


def stability_params(case: dict | None, overrides: dict) -> dict:
    """Model parameters: model A's declared defaults, then the case, then the given values (None = not given)."""
    from granconv.case import parameter_values

    from continuum.models import declaration

    model_a = declaration("A")
    p = {**{n: f.default for n, f in model_a.PARAMETERS.items()}, **{k: v for k, v in REFERENCE.items()
                                                                    if k not in model_a.PARAMETERS}}
    if case is not None:
        d = case["derived"]
        p.update(parameter_values(model_a, case), mean_density=d["mean_density"],
                 H=d["continuum_height"], W=d["continuum_width"], gamma=case["drive"]["gamma"])
    p.update({k: float(v) for k, v in overrides.items() if v is not None})
    if not (p["W"] > 0 and math.isfinite(p["W"])):
        raise InputError(f"stability: width = {p['W']!r} is invalid; allowed: width > 0")
    return p


class StabilityStage(Stage):
    """Floquet analysis of model A; `gamma_scan` = (lo, hi, n), `gamma_range` = (lo, hi) for Γc."""

    name = "stability"
    version = STABILITY_VERSION

    def __init__(self, case=None, out_dir=None, *, model="A", T=None, R=None, chi=None, b=None, mean_density=None,
                 height=None, width=None, gamma=None, gamma_scan=None, nz=300, qmin=0.05, qmax=2.0, nq=16,
                 side_walls=False, adaptive=True, q_tol=2e-3, find_gamma_c=False, gamma_range=(1.0, 1.6), log=None):
        super().__init__(log=log)
        if str(model).upper() != "A":
            raise InputError(f"stability: model = {model!r} is invalid; allowed: 'A' "
                             "(model B has no bouncing-state analysis)")
        self.case_source, self.out_dir = case, None if out_dir is None else Path(out_dir)
        self.overrides = {"T": T, "R": R, "chi": chi, "b": b, "mean_density": mean_density, "H": height,
                          "W": width, "gamma": gamma}
        self.gamma_scan, self.gamma_range, self.nz = gamma_scan, tuple(gamma_range), nz
        self.qmin, self.qmax, self.nq = qmin, qmax, nq
        self.side_walls, self.find_gamma_c = bool(side_walls), bool(find_gamma_c)
        if not (0 < q_tol < 1):
            raise InputError(f"stability: --q-tol = {q_tol!r} is invalid; allowed: 0 < q-tol < 1")
        self.adaptive, self.q_tol = bool(adaptive) and not self.side_walls, q_tol  # side walls: only n pi/W

    def outputs(self) -> list[Path]:
        return [] if self.out_dir is None else [self.out_dir / "stability_A.h5"]

    def declare(self) -> Inputs:
        from continuum.floquet.base_state import Column, check_grid
        from continuum.models import declaration
        from granconv.stage import case_argument

        case = None if self.case_source is None else case_argument(self.case_source)
        p = self.params = stability_params(case, self.overrides)
        self.gammas = [p["gamma"]]
        if self.gamma_scan:
            lo, hi, n = self.gamma_scan
            self.gammas = [float(g) for g in np.linspace(lo, hi, int(n))]
        if self.nq < 1 or not (0 <= self.qmin <= self.qmax) or not math.isfinite(self.qmax):
            raise InputError(f"stability: q range qmin = {self.qmin}, qmax = {self.qmax}, nq = {self.nq} is invalid; "
                             "allowed: 0 <= qmin <= qmax, nq >= 1")
        self.model = Column.of("A", gamma=max(self.gammas), H=p["H"], mean_density=p["mean_density"],
                               **{n: p[n] for n in declaration("A").PARAMETERS})
        for g in self.gammas:
            self.model.with_(gamma=float(g)).check()
        check_grid(self.model, self.nz)
        self.qs = self.wavenumbers()
        return Inputs(case=case, settings={
            "params": p, "gammas": self.gammas, "nz": self.nz, "q": [float(q) for q in self.qs],
            "side_walls": self.side_walls, "find_gamma_c": self.find_gamma_c,
            "gamma_range": list(self.gamma_range), "adaptive": self.adaptive, "q_tol": self.q_tol})

    def wavenumbers(self) -> np.ndarray:
        """The q of the scan: evenly spaced, or the modes n π/W of a box with side walls."""
        if not self.side_walls:
            return np.linspace(self.qmin, self.qmax, self.nq)
        W = self.params["W"]
        qs = np.arange(1, max(1, int(self.qmax * W / math.pi)) + 1) * math.pi / W
        return qs[qs >= self.qmin] if np.any(qs >= self.qmin) else qs[:1]

    def _compute(self) -> StabilityResult:
        from continuum.floquet.base_state import base_state

        t0 = time.perf_counter()
        p = self.params
        print(f"model A: T = {p['T']:g}, R = {p['R']:g}, chi = {p['chi']:g}, b = {p['b']:g}, H = {p['H']:g}, "
              f"W = {p['W']:g}, nz = {self.nz}{', side-wall modes q = n pi/W' if self.side_walls else ''}")
        res = StabilityResult(scans=[self._scan(g) for g in self.gammas])
        if self.find_gamma_c:
            self._search_gamma_c(res)
        if self.outputs():
            bs = base_state(self.model.with_(gamma=float(self.gammas[0])), self.nz)
            t, rho, w = bs.sample(64)
            res.base = (t, bs.grid.zc, bs.grid.zf, rho, w)
        res.seconds = time.perf_counter() - t0
        print(f"\n(total {res.seconds:.1f} s)")
        return res

    def _scan(self, gamma: float):
        from continuum.floquet.monodromy import scan_gamma

        s = scan_gamma(self.model, gamma, self.nz, qs=self.qs, refine=not self.side_walls, adaptive=self.adaptive,
                       q_tol=self.q_tol)
        print(f"\nGamma = {gamma:.4f}  (base state: {s.base_info['nsteps_per_period']} steps/period, "
              f"periodic to {s.base_info['periodicity_residual']:.1e}; {s.seconds:.1f} s)")
        print("      q     sigma_eff")
        for q, sg in zip(s.q, s.sigma):
            print(f"  {q:7.4f}  {sg:+.6f}")
        if s.refined is not None:
            a = s.refined
            inner = "none" if a.interior_max is None else f"{a.interior_max:+.6f} at q = {a.q_interior:.4f}"
            print(f"  adaptive refinement: {len(a.samples)} q values (q_tol {self.q_tol:g}); interior maximum {inner}")
        print(f"  max sigma_eff = {s.sigma_max:+.6f} at q_m = {s.q_max:.4f}")
        return s

    def _search_gamma_c(self, res: StabilityResult) -> None:
        """Γc by brentq: in the scanned Γ range where max_q σ_eff changes sign, else in gamma_range."""
        from continuum.floquet.monodromy import find_gamma_c

        if len(self.gammas) > 1:
            sm = np.array([s.sigma_max for s in res.scans])
            idx = np.nonzero(np.sign(sm[:-1]) != np.sign(sm[1:]))[0]
            lo, hi = (self.gammas[idx[0]], self.gammas[idx[0] + 1]) if idx.size else (self.gammas[0], self.gammas[-1])
        else:
            lo, hi = self.gamma_range
        res.gamma_c, res.q_m, res.search = find_gamma_c(self.model, self.nz, lo, hi, qs=self.qs,
                                                        refine=not self.side_walls, adaptive=self.adaptive,
                                                        q_tol=self.q_tol, scan0=res.scans[-1].refined)
        if res.gamma_c is None:
            print(f"\nGamma_c: max_q sigma_eff does not change sign on [{lo:g}, {hi:g}] "
                  f"(values {', '.join(f'{e[1]:+.4f}' for e in res.search)}): no Gamma_c there")
        else:
            print(f"\nGamma_c = {res.gamma_c:.4f}, q_m = {res.q_m:.4f}")

    def file_attrs(self) -> dict:
        from granconv.artifacts import canonical_json

        p = self.params
        return {"model": "A", "solver": STABILITY_VERSION, "params_json": canonical_json(p),
                "T": p["T"], "R": p["R"], "chi": p["chi"], "b": p["b"], "height": p["H"], "width": p["W"],
                "mean_density": p["mean_density"], "nz": self.nz, "side_walls": int(self.side_walls),
                "sigma_definition": "sigma_eff = ln|mu_max| / (2 pi), mu = Floquet multiplier over one period 2 pi",
                "units": "paper: length g/omega^2, time 1/omega"}

    def _write(self, res: StabilityResult, out: Writer) -> None:
        scans = res.scans
        with out.h5(self.outputs()[0], attrs=self.file_attrs()) as f:
            f.create_dataset("gamma", data=np.array(self.gammas, float))
            f.create_dataset("q", data=np.asarray(self.qs, float))
            f.create_dataset("sigma_eff", data=np.array([s.sigma for s in scans]))
            f.create_dataset("sigma_max", data=np.array([s.sigma_max for s in scans]))
            f.create_dataset("q_max", data=np.array([s.q_max for s in scans]))
            f.create_dataset("mu_abs", data=np.array([[abs(m[0]) for m in s.multipliers] for s in scans]))
            f.create_dataset("gamma_c", data=np.nan if res.gamma_c is None else res.gamma_c)
            f.create_dataset("q_m", data=np.nan if res.q_m is None else res.q_m)
            if res.search:
                f.create_dataset("gamma_c_search", data=np.array(res.search, float))
                f["gamma_c_search"].attrs["columns"] = "gamma, sigma_max, q_max"
            _write_refined(f, scans)
            conv = f.create_group("convergence")
            for k in ("nsteps_per_period", "dt", "periodicity_residual", "max_cfl", "newton_iterations"):
                conv.create_dataset(k, data=np.array([s.base_info[k] for s in scans]))
            conv.attrs["nz"] = self.nz
            conv.attrs["dz"] = self.params["H"] / self.nz
            b = f.create_group("base")
            b.attrs["gamma"] = float(self.gammas[0])
            for name, arr in zip(("t", "z", "zf", "rho0", "w0"), res.base):
                b.create_dataset(name, data=arr)

    def _conclude(self, res: StabilityResult) -> None:
        if self.outputs():
            print(f"wrote {self.outputs()[0]}")


def _write_refined(f, scans) -> None:
    """The adaptive refinement's samples per Γ (refined/<i>: q, sigma, branch, phase; interior maximum)."""
    for i, sc in enumerate(scans):
        if sc.refined is None:
            continue
        a = f.create_group(f"refined/{i}")
        a.attrs["gamma"] = sc.gamma
        for name in ("q", "sigma", "branch", "phase"):
            a.create_dataset(name, data=sc.refined.column(name))
        a.attrs["interior_max"] = np.nan if sc.refined.interior_max is None else sc.refined.interior_max
        a.attrs["q_interior"] = np.nan if sc.refined.q_interior is None else sc.refined.q_interior
