"""How the kernels receive a model's pressure law: a numba dispatcher that the disk cache can key.

A model file declares its laws with `continuum.models.base.law`: plain Python functions, so that
reading a case imports no numba: a kernel compiles its own copy of a law here (`kernel_eos`), and a
law called from Python compiles itself on its first call.

The kernels take the law `eos(rho, p) -> (P, c²)` as an ARGUMENT, so one kernel source serves
every model file without edits; numba specialises the kernel per law and inlines the law.
Two things stand in the way, and `kernel_eos` removes both:

1. numba keys a dispatcher-typed argument in the on-disk cache index by the dispatcher's uuid,
   which is random per process: every new process would miss the cache, recompile and append
   another entry. `kernel_eos` sets the uuid to "module.qualname:sha1(source)", so the index
   key is the same in every process, and an edited model file gets a new key (numba's own cache
   checks only the kernel's file, and would serve stale code after a change in the model file;
   the key hashes the law's whole module, since a law inlines the helpers it calls).
   Tested: tests/continuum/test_continuum_kernels.py.
2. A law compiled with numba's default error model raises on a division by zero, i.e. a branch
   in every cell that keeps LLVM from vectorising the loops around it. The kernels get their own
   copy compiled with error_model="numpy" (IEEE inf/NaN, which the state scan reports). That copy
   is not cached itself: it is compiled only when a kernel is, and a kernel loaded from the cache
   carries the law's code inside it.

3. A cache index is one pickle per kernel, holding every law it was compiled for, and numba
   unpickles it before checking whether it is stale: one entry naming a law that no longer
   exists (a renamed or deleted function) would make the kernel fail to load in every process.
   `tolerant_cache` makes such an index count as empty: the kernel recompiles and rewrites it.

Alternatives measured (one process each, 1e6 cells): a first-class function-pointer argument
(`types.FunctionType`) caches fine but is an indirect call per evaluation, 3.0–5.6 ns against
1.3–1.9 ns inlined, and blocks vectorisation; a closure per law (the former `build`) cannot be
cached at all.
"""
from __future__ import annotations

import hashlib
import inspect

from granconv.numba_import import numba
from numba.core import types
from numba.core.caching import IndexDataCacheFile
from numba.core.dispatcher import Dispatcher
from numba.core.registry import CPUDispatcher

_FOR_KERNELS: dict = {}


def law_uuid(py_func) -> str:
    """A process-independent identity of a pressure law: module, name and the source hash of the law's
    whole module (a law calls helpers of its file, e.g. model C's g0: an edit there must change the key,
    or a kernel cached with the old helper inlined would be served)."""
    try:
        module = inspect.getmodule(py_func)
        text = inspect.getsource(py_func) + (inspect.getsource(module) if module is not None else "")
    except (OSError, TypeError):
        text = repr((py_func.__code__.co_code, py_func.__code__.co_consts))
    digest = hashlib.sha1(text.encode()).hexdigest()[:20]
    return f"granconv:{py_func.__module__}.{py_func.__qualname__}:{digest}"


class _TypedOnce(CPUDispatcher):
    """A law's dispatcher whose numba type is built once: a kernel call types each argument, and building
    `types.Dispatcher(law)` anew cost 4–6 µs per law argument per call (measured: a call with one law
    argument 5.5 → 0.9 µs); the type is the same interned object either way."""

    @property
    def _numba_type_(self):
        t = self.__dict__.get("_granconv_type")
        if t is None:
            t = self.__dict__["_granconv_type"] = types.Dispatcher(self)
        return t


def kernel_eos(eos):
    """The kernels' copy of a pressure law (a model's `@law`, a numba dispatcher or a Python function),
    keyed stably."""
    py_func = getattr(eos, "py_func", eos)
    jitted = _FOR_KERNELS.get(py_func)
    if jitted is None:
        jitted = numba.njit(error_model="numpy")(py_func)
        if type(jitted) is CPUDispatcher:
            jitted.__class__ = _TypedOnce
        uuid = law_uuid(py_func)
        jitted._MemoMixin__uuid = uuid  # numba 0.68 keeps the uuid here (lazily set, so still unset)
        _FOR_KERNELS[py_func] = jitted
    Dispatcher._memo[jitted._MemoMixin__uuid] = jitted  # unpickled index keys resolve to this dispatcher
    return jitted


class _TolerantIndex(IndexDataCacheFile):
    def _load_index(self):
        try:
            return super()._load_index()
        except Exception:  # noqa: BLE001 — an entry that cannot be unpickled (a law gone): start afresh
            return {}


def tolerant_cache(kernel):
    """`kernel` (a cache=True dispatcher) treats an index it cannot read as empty (see the module doc)."""
    kernel._cache._cache_file.__class__ = _TolerantIndex
    return kernel
