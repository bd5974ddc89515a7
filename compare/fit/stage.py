"""The fit stage: coarse-grained fields → a model's coefficients → FIT.json (+ FIT_constitutive.h5).

    from compare.fit.stage import run_fit
    run_fit("A", "runs/tiny/fields.h5", "runs/tiny/case.toml", "runs/tiny/fit_A.json", method="both")

Method 1 equation-based (compare.fit.equation), method 2 forward through the solver
(compare.fit.forward), started from method 1; method 3 constitutive (compare.fit.constitutive),
each coefficient from its own relation in the measured total stress (several fields files =
seeds of one case). `best` is the forward result when it ran and converged, else the
constitutive one, else the equation result; a fit that does not converge keeps its best
estimate and says so (`converged: false`). The lifecycle (`granconv.stage`) hashes, skips,
sets aside and writes atomically, the residual maps of method 3 included.
"""
from __future__ import annotations

import json
from pathlib import Path

from granconv.artifacts import check_kind, open_artifact
from granconv.case import load_case
from granconv.errors import InputError
from granconv.fields import read_fields
from granconv.stage import Inputs, Stage, Writer

from compare.comparison.same_case import check_same_case
from compare.fit.common import case_value, parse_free
from compare.fit.equation import N_BOOT, fit_equation

ALGO_VERSION = 4  # bump when a fit method changes, so older fit files count as stale
METHODS = ("equation", "forward", "both", "constitutive", "all")
FIELD_SOURCES = ("cg", "seeds", "solve")  # coarse-grained DEM fields, or a solution (twin experiments)


def _positive(name, v, lo=1):
    if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < lo):
        raise InputError(f"--{name} = {v} is invalid; allowed: an integer >= {lo}")


def forward_settings(case: dict, options: dict) -> dict:
    """Solver grid and cycles for the forward fit: the options, else the case's own solver settings.

    The solver's convergence criterion (docs/continuum.md: one cell per Stokes layer sqrt(2/R))
    is the floor, enforced by the solver itself (InputError naming the smallest nx/nz). The
    default is the case grid — the grid of solution_X.h5 and, by default, of fields.h5 — not that
    floor: the twin benchmark (docs/compare.md) shows a forward fit on a grid twice coarser
    than the data's converged solution is off by ~5 % in T and ~8 % in c0².
    """
    c, o = case["continuum"], options
    return {"nx": o["nx"] or c["nx"], "nz": o["nz"] or c["nz"], "cycles": o["cycles"] or c["cycles"],
            "average_cycles": o["average_cycles"] or min(c["average_cycles"], o["cycles"] or c["cycles"])}


def pick_best(methods: dict, eq) -> tuple[str, dict]:
    """forward if it ran and converged, else constitutive, else equation (the first with values)."""
    order = [m for m in ("forward", "constitutive", "equation") if m in methods]
    name = next((m for m in order if methods[m]["converged"] and methods[m]["params"]), order[0])
    if not methods[name]["params"] and eq is not None:
        return "equation", eq.to_dict()
    return name, methods[name]


class FitStage(Stage):
    """Fit `model`'s coefficients to one fields file (several: seeds, constitutive method only)."""

    name = "fit"
    version = ALGO_VERSION

    def __init__(self, model: str, fields, case, out, *, method: str = "both", free: str | None = None,
                 nx=None, nz=None, cycles=None, average_cycles=None, max_solves: int = 40, boot: int = N_BOOT,
                 log=None):
        super().__init__(log=log)
        self.model, self.case_path, self.out, self.method = model, case, Path(out), method
        self.paths = [Path(p) for p in (fields if isinstance(fields, (list, tuple)) else [fields])]
        self.free_text = free
        self.options = {"nx": nx, "nz": nz, "cycles": cycles, "average_cycles": average_cycles,
                        "max_solves": max_solves, "boot": boot}

    @property
    def maps_path(self) -> Path | None:
        return self.out.with_name(self.out.stem + "_constitutive.h5") if self.method in ("constitutive", "all") \
            else None

    def outputs(self) -> list[Path]:
        return [self.out] + ([self.maps_path] if self.maps_path else [])

    def declare(self) -> Inputs:
        if self.method not in METHODS:
            raise InputError(f"--method = {self.method!r} is invalid; allowed: {', '.join(METHODS)}")
        if len(self.paths) > 1 and self.method != "constitutive":
            raise InputError(f"{len(self.paths)} fields files given with --method {self.method}; allowed: several "
                             "fields files only with --method constitutive (one file otherwise)")
        for name, v in self.options.items():
            _positive(name.replace("_", "-"), v, {"nx": 2, "nz": 2, "boot": 0}.get(name, 1))
        self.case = load_case(self.case_path)
        self.free = parse_free(self.model, self.free_text)
        upstream = {("fields" if i == 0 else f"fields.{i + 1}"): p for i, p in enumerate(self.paths)}
        self.notes = []
        for role, p in upstream.items():
            check_kind(p, "fields", FIELD_SOURCES)
            with open_artifact(p, "fields") as f:
                self.notes += check_same_case(self.case, dict(f.attrs), p, "fields")
        settings = {"model": self.model, "method": self.method, "free": list(self.free), **self.options}
        if self.method in ("forward", "both", "all"):  # the forward fit solves with the case's integrator
            from continuum.fv.integrators import policy_settings
            settings.update(policy_settings(self.case["continuum"]["integrator"]))
        return Inputs(case=self.case, upstream=upstream, settings=settings,
                      expect={role: (FIELD_SOURCES, None) for role in upstream})

    def _prepare(self) -> None:
        self.fields = [read_fields(p, "fields") for p in self.paths]

    def _compute(self) -> dict:
        methods, eq = {}, None
        self.maps = []
        if self.method != "constitutive":
            eq = fit_equation(self.fields[0], self.case, self.model, self.free, n_boot=self.options["boot"])
        if self.method in ("equation", "both", "all"):
            methods["equation"] = eq.to_dict()
        if self.method in ("constitutive", "all"):
            from compare.fit.constitutive import fit_constitutive
            methods["constitutive"] = fit_constitutive(self.fields, self.case, self.model, self.free,
                                                       n_boot=self.options["boot"], maps_path=self.maps_path,
                                                       maps=self.maps).to_dict()
        if self.method in ("forward", "both", "all"):
            methods["forward"] = self._forward(eq)
        return self._result(methods, eq)

    def _forward(self, eq) -> dict:
        from compare.fit.forward import default_forward, fit_forward

        st = forward_settings(self.case, self.options)
        prior = {n: case_value(self.case, self.model, n) for n in self.free}
        bar = self.progress_bar(total=self.options["max_solves"], desc="forward fit (solves)", unit="solve")

        def step(n, params, cost):
            bar.update(1)
            bar.set_postfix({k: f"{v:.4g}" for k, v in params.items()} | {"cost": f"{cost:.3g}"})
        try:
            return fit_forward(self.fields[0], self.case, self.model, self.free, eq.values if eq.converged else prior,
                               fallback=prior, forward=default_forward(self.model, **st),
                               max_nfev=self.options["max_solves"], n_boot=self.options["boot"],
                               grid_note=json.dumps(st), progress=step).to_dict()
        except InputError as e:
            if self.method == "forward":
                raise
            # --method both: keep the equation-based result, record why the forward fit did not run
            return {"method": "forward", "model": self.model, "params": {}, "converged": False,
                    "message": f"not run: {e}", "misfit": None, "wall_time_s": None, "cpu_time_s": None,
                    "extra": {"grid": json.dumps(st)}}
        finally:
            bar.close()

    def _result(self, methods: dict, eq) -> dict:
        best_name, best = pick_best(methods, eq)
        return {"model": self.model, "case_name": self.case["name"], "fields": str(self.paths[0]),
                "fields_input_hash": str(self.fields[0].attrs.get("input_hash", "")),
                "more_fields": [str(p) for p in self.paths[1:]], "case_setting_differences": self.notes,
                "free": list(self.free), "methods": methods, "best_method": best_name, "best": best["params"],
                "converged": bool(best["converged"]), "message": best["message"], "misfit": best["misfit"],
                "all_converged": all(m["converged"] for m in methods.values()),
                "not_converged": [k for k, m in methods.items() if not m["converged"]]}

    def _write(self, result: dict, out: Writer) -> None:
        out.json(self.out, {k: v for k, v in result.items() if k != "misfit"})
        for write_maps in self.maps:
            with out.h5(self.maps_path, attrs={"model": self.model}) as f:
                write_maps(f)

    def _conclude(self, result: dict) -> None:
        summary = ", ".join(f"{n} = {v['value']:.4g} ± {(v['stderr'] or 0):.2g}" for n, v in result["best"].items())
        misfit = result["misfit"]
        print(f"granconv fit {self.model}: {summary} ({result['best_method']}; misfit "
              f"{'–' if misfit is None else f'{misfit:.3g}'}) → {self.out}")
        for k in result["not_converged"]:
            self.log(f"warning: {k} fit of model {self.model} did not converge: "
                     f"{result['methods'][k]['message']}; best estimate kept in {self.out}")


def run_fit(model: str, fields, case, out, *, force: bool = False, progress: bool | None = None,
            **options) -> dict:
    """Fit `model` to the fields (path or list of seeds' paths) of `case` into `out`; returns the fit record."""
    FitStage(model, fields, case, out, **options).run(force=force, progress=progress)
    return json.loads(Path(out).read_text())
