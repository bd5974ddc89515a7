"""The solve stage: a case → continuum model A, B, ... → CASE_DIR/solution_<model>.h5.

    from continuum.stage import run_solve
    run_solve("case.toml", "A", "runs/tiny", cycles=40)   # or a case dict; returns the path

`fit=FIT.json` solves at a fit's best estimate: its values override the case's model
parameters, and a fit made by `granconv fit` is an upstream artifact (its input hash is
part of the solution's).
The lifecycle (`granconv.stage`) hashes, skips, sets aside and writes atomically.
"""
from __future__ import annotations

from pathlib import Path

from granconv.errors import InputError
from granconv.fields import xdmf_text
from granconv.stage import Inputs, Stage, Writer, case_argument

from continuum.api import SOLVER_VERSION, resolution_grid, run_options, solve_case
from continuum.fv.integrators import policy_settings


def convergence_line(cv: dict) -> str:
    """One line: the criterion met (or NOT CONVERGED), its residual against its tolerance, periods used."""
    if cv["convergence"] == "none":
        return (f"NOT CONVERGED after {cv['periods']} periods (cap {cv['max_cycles']}): periodic residual "
                f"{cv['periodic_residual']:.3g} (tol {cv['periodic_tol']:g}), stationary residual "
                f"{cv['stationary_residual']:.3g} (tol {cv['stationary_tol']:g}); flagged, not to be judged")
    return (f"{cv['convergence']} to {cv['convergence_residual']:.3g} (tol {cv['convergence_tol']:g}) after "
            f"{cv['periods']} periods, mean over periods {cv['window_first'] + 1}-{cv['window_end']}")


class SolveStage(Stage):
    """One continuum solve; the solver options default to the case's [continuum] section."""

    name = "solve"
    version = SOLVER_VERSION

    def __init__(self, case, model: str, out_dir, *, nx=None, nz=None, cycles=None, average_cycles=None,
                 integrator=None, converge=None, max_cycles=None, accelerator=None, fit=None, grid="case",
                 log=None):
        super().__init__(log=log)
        if grid not in ("case", "auto"):
            raise InputError(f"--grid = {grid!r} is invalid; allowed: 'case' or 'auto'")
        self.case_source, self.model, self.out_dir, self.fit, self.grid = case, model, Path(out_dir), fit, grid
        self.requested = {"nx": nx, "nz": nz, "cycles": cycles, "average_cycles": average_cycles,
                          "integrator": integrator, "converge": converge, "max_cycles": max_cycles,
                          "accelerator": accelerator}

    def outputs(self) -> list[Path]:
        h5 = self.out_dir / f"solution_{self.model}.h5"
        return [h5, h5.with_suffix(".xdmf")]  # the sidecar: ParaView opens the solution directly

    def declare(self) -> Inputs:
        from continuum.fitted import case_at_fit

        case = case_argument(self.case_source)
        fitted, self.source = {}, {"parameter_source": "case"}
        if self.fit:
            case, fitted, self.source = case_at_fit(case, self.fit, self.model)
        self.case, self.fitted = case, fitted
        c, r = case["continuum"], self.requested
        nx, nz = resolution_grid(case, self.model) if self.grid == "auto" else (c["nx"], c["nz"])
        self.source["grid_source"] = ("auto: one cell per Stokes layer at these parameters" if self.grid == "auto"
                                      else "case")
        # the run length stays as given (None: the case's convergence criterion decides, see run_options)
        self.options = {**r, "nx": r["nx"] or nx, "nz": r["nz"] or nz, "integrator": r["integrator"] or c["integrator"]}
        run_options(case, **{k: r[k] for k in ("cycles", "average_cycles", "converge", "max_cycles",
                                               "accelerator")})  # bad values: InputError before any work
        settings = {"model": self.model, **self.options, "fitted": fitted, "grid": self.grid,
                    **({"source": self.source} if self.fit else {}), **policy_settings(self.options["integrator"])}
        return Inputs(case=case, upstream={"fit": Path(self.fit)} if self.fit else {}, settings=settings)

    def _compute(self):
        sol = solve_case(self.case, self.model, progress=self.progress is not False, **self.options)
        sol.provenance.update(self.source)
        return sol

    def _write(self, sol, out: Writer) -> None:
        h5, xdmf = self.outputs()
        with out.h5(h5, attrs=sol.file_attrs(self.case)) as f:
            sol.write_layout(f)
            out.text(xdmf, xdmf_text(f, h5.name))

    def _conclude(self, sol) -> None:
        at = ", ".join(f"{k.split('.')[1]} = {v:.4g}" for k, v in self.fitted.items())
        self.log(f"model {self.model} at the {self.source['parameter_source']} parameters"
                 f"{' (' + at + ')' if at else ''} on {self.options['nx']} x {self.options['nz']} cells "
                 f"({self.source['grid_source']})")
        self.log(convergence_line(sol.convergence))
        s = sol.stats
        uni = "stayed horizontally uniform (a 1D column stands for it)" if sol.horizontally_uniform else \
            f"horizontal non-uniformity {s['nonuniformity_max']:.3g}"
        self.log(f"wrote {self.outputs()[0]}: {s['steps']} steps in {s['wall_s']:.1f} s, "
                 f"mass drift {s['mass_drift_max']:.2g}, circulation max|psi| = {s['circulation']:.4g}, {uni}")


def run_solve(case, model: str, out_dir, *, force: bool = False, progress: bool | None = None, **options) -> Path:
    """Solve `model` for a case (file path or dict) into OUT_DIR/solution_<model>.h5 and return that path."""
    return SolveStage(case, model, out_dir, **options).run(force=force, progress=progress).outputs[0]
