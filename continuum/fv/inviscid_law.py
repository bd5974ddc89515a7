"""The transport law of a gas without transport, μ = λ = κ = 0: the explicit kernels with this law in place of
the model's give the hyperbolic part, body force, cooling and wall losses of an energy model alone (the
explicit part of the implicit-transport stepper, `continuum.fv.implicit_energy`). A file of its own so that
its kernel cache key (the module's source hash, `continuum.fv.jit.law_uuid`) changes only with it."""
from granconv.numba_import import numba


@numba.njit(cache=True)
def no_transport(rho, T, p):
    return 0.0, 0.0, 0.0
