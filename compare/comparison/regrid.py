"""Move cell-centred fields between grids (space) and phase bins (time) for comparisons.

Space: bilinear interpolation of the cell-centred values, clamped to the edge cells
beyond the outermost centres (identity when the grids coincide). Phase: trigonometric
(Fourier) interpolation of a periodic sampling, exact for band-limited signals.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from granconv.errors import InputError
from granconv.fields import Grid


def same_grid(a: Grid, b: Grid) -> bool:
    return a.nx == b.nx and a.nz == b.nz and np.isclose(a.width, b.width) and np.isclose(a.height, b.height)


def check_same_box(a: Grid, b: Grid, what: str) -> None:
    if not (np.isclose(a.width, b.width, rtol=1e-6) and np.isclose(a.height, b.height, rtol=1e-6)):
        raise InputError(f"{what}: box {a.width:g} x {a.height:g} differs from {b.width:g} x {b.height:g}; "
                         "allowed: the same continuum box (same case)")


def regrid(arr: np.ndarray, src: Grid, dst: Grid) -> np.ndarray:
    """Field(s) [..., nz, nx] on `src` → values at the cell centres of `dst`."""
    arr = np.asarray(arr, float)
    if same_grid(src, dst):
        return arr
    zq = np.clip(dst.z, src.z[0], src.z[-1])
    xq = np.clip(dst.x, src.x[0], src.x[-1])
    Zq, Xq = np.meshgrid(zq, xq, indexing="ij")
    pts = np.stack([Zq.ravel(), Xq.ravel()], axis=1)
    lead = arr.shape[:-2]
    flat = arr.reshape((-1,) + arr.shape[-2:])
    out = np.empty((flat.shape[0], dst.nz, dst.nx))
    for i, a in enumerate(flat):
        f = RegularGridInterpolator((src.z, src.x), a, method="linear", bounds_error=False, fill_value=None)
        out[i] = f(pts).reshape(dst.nz, dst.nx)
    return out.reshape(lead + (dst.nz, dst.nx))


def fourier_phase_interp(arr: np.ndarray, src_phase: np.ndarray, dst_phase: np.ndarray) -> np.ndarray:
    """Periodic samples along axis 0 at uniform `src_phase` → values at `dst_phase`."""
    src_phase = np.asarray(src_phase, float)
    dst_phase = np.asarray(dst_phase, float)
    if src_phase.shape == dst_phase.shape and np.allclose(src_phase, dst_phase):
        return arr
    n = src_phase.size
    F = np.fft.fft(arr, axis=0) / n
    k = np.fft.fftfreq(n, d=1.0 / n)
    shift = np.exp(-1j * k * src_phase[0])       # samples start at src_phase[0], not 0
    out = np.zeros((dst_phase.size,) + arr.shape[1:])
    for j, ph in enumerate(dst_phase):
        e = shift * np.exp(1j * k * ph)
        if n % 2 == 0:
            e[n // 2] = np.cos(k[n // 2] * (ph - src_phase[0]))  # Nyquist: real part only
        out[j] = np.real(np.tensordot(e, F, axes=(0, 0)))
    return out
