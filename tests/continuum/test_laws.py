"""A model's laws (`@law`): plain Python until first used, so that reading a case imports no numba."""
import subprocess
import sys

import numpy as np

from continuum.models import declaration
from continuum.models.base import Law
from tests.helpers.cli import EXAMPLES, ROOT

NO_NUMBA = f"""
import os, sys
os.environ["GRANCONV_ALL_ARGS"] = "1"
from granconv.case import load_case
from granconv.cli import build_parser
from continuum.models import get_model, model_names
build_parser()  # every subcommand's module and arguments: what `--help` and a bad option load
for path in sorted(__import__("pathlib").Path({str(EXAMPLES)!r}).glob("*.toml")):
    case = load_case(path)
    for name in model_names():
        get_model(name, case)
print("numba" in sys.modules)
"""


def test_reading_cases_and_building_models_imports_no_numba():
    proc = subprocess.run([sys.executable, "-c", NO_NUMBA], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False"], proc.stdout


def test_a_law_is_its_python_function_compiled_with_the_disk_cache():
    from continuum.fv.jit import kernel_eos

    eos = declaration("A").eos
    assert isinstance(eos, Law) and eos.__doc__ == eos.py_func.__doc__
    rho, p = np.linspace(0.0, 0.5, 7), np.array([2.0, 0.7])
    compiled, plain = eos(rho, p), eos.py_func(rho, p)
    assert all(np.array_equal(a, b) for a, b in zip(compiled, plain))
    assert type(eos.dispatcher._cache).__name__ == "FunctionCache"  # cache=True (NullCache without)
    assert kernel_eos(eos) is kernel_eos(eos.py_func)  # the kernels' one copy of the law
    assert declaration("B").eos is eos  # model B's pressure law is model A's, the same object
