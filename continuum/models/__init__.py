"""The continuum models: each is ONE file `continuum/models/<name>.py`, found by scanning this package.

A model file is pure data plus small laws (importable without the solver, and without numba):

    NAME = "A"                      # the model's name on the command line (solution_A.h5, fit_A.json)
    SECTION = "continuum"           # the case table holding its parameters
    TITLE = "..."                   # one line for reports
    PARAMETERS = {"T": parameter(10.0, 0.0, 1e6, units=..., doc=..., fitted=True, role="pressure"), ...}
    @law                            # continuum.models.base.law: numba-compiled (cache=True) on first use
    def eos(rho, params): ...       # -> (P, c²); params = eos_parameters(values), a float64 array
    def eos_parameters(values): ... # parameter values (dict) -> that array
    def viscosity(values): ...      # -> (ν, χ) of ν[∇²v + χ∇(∇·v)]
  optional:
    def body_force(t, gamma)        # -> (ax, az), default none
    def rho_max(values)             # density the pressure law forbids (default inf)
    def resolve(values, case)       # fill defaults that depend on the case (model B: c0_sq ← T)
    def check_case(values, case)    # cross checks when a case is loaded
    def check_initial(rho, values)  # the initial state
    def rest_acceleration(rho, values, gamma)   # default body_force(0, gamma)[1]
    def grid_criterion(model, grid, periodic_x, key_prefix)  # default: one cell per Stokes layer
    def resolution(model, width, height)  # the grid of `--grid auto` (default: one cell per Stokes layer)
    relaxation (model B): relax_coefficients(t, h, params) -> c and relax_momentum(rho, mz, c) (laws; the
                          exact update of ρvz over [t, t+h], in place on 2D arrays, a grid or one row),
                          relax_parameters(values, gamma),
                          relaxation_velocity(rho, params) = V0(ρ) of the target V0(ρ)(−1 + Γ sin t)
    energy equation (model C): ENERGY = True; eos(rho, T, params) -> (P, c²) instead, and
                          transport, cooling, wall_loss, pressure_slope (laws of rho, T, params),
                          initial_temperature(values), temperature_floor(values) (see continuum.models.base)

Adding a model is one new file here — nothing else is edited: the case schema, the solver,
the stability analysis, both fits, compare and the report read the declaration. Files
outside the package are added with GRANCONV_MODEL_PATH (os.pathsep-separated files or
directories of model files).
"""
from __future__ import annotations

import functools
import importlib
import importlib.util
import os
import pkgutil
import sys
from pathlib import Path
from types import ModuleType

from granconv.errors import InputError

from continuum.models.base import DeclaredModel

MODEL_PATH_ENV = "GRANCONV_MODEL_PATH"
REQUIRED = ("NAME", "SECTION", "PARAMETERS", "eos", "eos_parameters", "viscosity")
REQUIRED_ENERGY = ("transport", "cooling", "wall_loss", "pressure_slope", "initial_temperature",
                   "temperature_floor")
NOT_MODELS = {"base"}


def _load_file(path: Path) -> ModuleType:
    name = f"granconv_user_models.{path.stem}"
    if name in sys.modules and getattr(sys.modules[name], "__file__", None) == str(path):
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise InputError(f"{MODEL_PATH_ENV}: {path} is not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _extra_files(path_list: str) -> list[Path]:
    files = []
    for entry in filter(None, path_list.split(os.pathsep)):
        p = Path(entry)
        if p.is_dir():
            files.extend(sorted(p.glob("*.py")))
        elif p.suffix == ".py" and p.is_file():
            files.append(p)
        else:
            raise InputError(f"{MODEL_PATH_ENV}: {entry} is neither a model file (.py) nor a directory")
    return files


@functools.lru_cache(maxsize=8)
def _discover(path_list: str) -> dict[str, ModuleType]:
    modules = [importlib.import_module(f"{__name__}.{info.name}")
               for info in pkgutil.iter_modules(__path__) if info.name not in NOT_MODELS]
    modules += [_load_file(p.resolve()) for p in _extra_files(path_list)]
    found: dict[str, ModuleType] = {}
    for m in modules:
        if not hasattr(m, "NAME"):
            continue
        missing = [a for a in REQUIRED + (REQUIRED_ENERGY if getattr(m, "ENERGY", False) else ())
                   if not hasattr(m, a)]
        if missing:
            raise InputError(f"model file {m.__file__}: missing {', '.join(missing)}")
        if m.NAME in found:
            raise InputError(f"model {m.NAME!r} declared twice: {found[m.NAME].__file__} and {m.__file__}")
        found[m.NAME] = m
    return dict(sorted(found.items()))


def declarations() -> dict[str, ModuleType]:
    """Every model's declaration module by name: this package's files plus GRANCONV_MODEL_PATH."""
    return _discover(os.environ.get(MODEL_PATH_ENV, ""))


def model_names() -> list[str]:
    return list(declarations())


def declaration(name: str) -> ModuleType:
    """The declaration of model `name` (InputError naming the known models)."""
    models = declarations()
    if name not in models:
        raise InputError(f"model {name!r} is unknown; allowed: {', '.join(models)}")
    return models[name]


def fitted_parameters(decl: ModuleType) -> tuple[str, ...]:
    """The parameters of a declaration fitted unless told otherwise (declared `fitted=True`); none for
    a model whose constants are the grains' own (it is judged at the case values)."""
    return tuple(n for n, p in decl.PARAMETERS.items() if p.fitted)


def get_model(name: str, case: dict):
    """The solver's model object for a validated case (parameter checks raise InputError)."""
    return DeclaredModel(declaration(name), case)


def case_keys(name: str) -> dict[str, str]:
    """Parameter name → its dotted case key ("T" → "continuum.T") for model `name`."""
    decl = declaration(name)
    return {n: f"{decl.SECTION}.{n}" for n in decl.PARAMETERS}
