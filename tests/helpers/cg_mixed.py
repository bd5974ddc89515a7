"""Mixed-precision Lucy weights, measured beside the double deposit (bench only: not a route of the stage).

Each grain's 121 window weights are computed in float32 (r², the square root and the Lucy polynomial),
widened to float64, summed in double and normalised in double, and accumulated in float64 exactly as
`coarse_grain.kernels` does: Σ φ dA = 1 stays exact to double round-off, and the fields differ from the
double route only by the float32 rounding of the kernel's shape. The same particle loop with the kernel
module's double weights (`mixed=False`) is the control: it must equal the stage's route to round-off and
run at its speed, so a ratio measures the weights' precision and nothing else.
docs/coarse_graining.md (Speed) gives the measurement and why it was not adopted.
"""
import math

import numba as nb
import numpy as np

from coarse_grain.kernels import _add_weights, _deposit, _fold, _use_threads, _window_weights


@nb.njit(inline="always", fastmath=True, nogil=True)
def mixed_weights(ex, ez, c, flat, ox, oz):
    """Lucy's `_window_weights` in float32 (ox, oz float32), each weight widened to float64; returns Σ in double."""
    one, three, zero = np.float32(1.0), np.float32(3.0), np.float32(0.0)
    c2 = np.float32(c * c)
    invc = np.float32(1.0 / c)
    fx, fz = np.float32(ex), np.float32(ez)
    s = 0.0
    for j in range(flat.shape[0]):
        ddx = ox[j] + fx
        ddz = oz[j] + fz
        r2 = ddx * ddx + ddz * ddz
        q = np.sqrt(r2) * invc
        omq = one - q
        v = (one + three * q) * omq * omq * omq
        vd = np.float64(v if r2 < c2 else zero)
        flat[j] = vd
        s += vd
    return s


@nb.njit(cache=False, fastmath=True, nogil=True)
def _block(X, Z, A, out, pad, x0, z0, dx, dz, c, w, mixed, ox, oz, ox32, oz32, win, buf, fold, f0, f1):
    """Frames f0..f1 as `kernels._frames_block` (Lucy, fixed window), weights in float32 if `mixed`."""
    nf = A.shape[2]
    gpx, gpz, nx, nz = int(fold[0]), int(fold[1]), int(fold[2]), int(fold[3])
    NZ, NX = pad.shape[1], pad.shape[2]
    SZ, SX = win.shape
    win, buf = np.empty(win.shape), np.empty(buf.shape)  # this thread's own (as kernels._frames_block)
    flat = win.reshape(SZ * SX)
    dA = dx * dz
    for f in range(f0, f1):
        pad[:] = 0.0
        px, pz, a = X[f], Z[f], A[f]
        for i in range(px.shape[0]):
            xi, zi = px[i], pz[i]
            k0 = int(math.ceil((xi - c - x0) / dx - 0.5))
            l0 = int(math.ceil((zi - c - z0) / dz - 0.5))
            if k0 < 0 or l0 < 0 or k0 + SX > NX or l0 + SZ > NZ:
                _deposit(px[i:i + 1], pz[i:i + 1], a[i:i + 1], pad, x0, z0, dx, dz, c, w, 0, buf)
                continue
            ex, ez = x0 + k0 * dx - xi, z0 + l0 * dz - zi
            s = mixed_weights(ex, ez, c, flat, ox32, oz32) if mixed else _window_weights(ex, ez, c, w, 0, flat, ox, oz)
            if s > 0.0:
                _add_weights(pad, a, i, win, s, dA, l0, k0, SZ, SX)
        out[f][:] = 0.0
        _fold(pad, out[f], gpx, gpz, fold[4:4 + nf], fold[4 + nf:4 + 2 * nf], nx, nz)


@nb.njit(cache=False, fastmath=True, nogil=True, parallel=True)
def _frames(X, Z, A, out, pads, x0, z0, dx, dz, c, w, mixed, ox, oz, ox32, oz32, wins, bufs, fold):
    """`_block` with the frames split into pads.shape[0] contiguous blocks, one per thread (as `_deposit_frames`)."""
    nt = pads.shape[0]
    F = X.shape[0]
    for t in nb.prange(nt):
        _block(X, Z, A, out, pads[t], x0, z0, dx, dz, c, w, mixed, ox, oz, ox32, oz32, wins[t], bufs[t], fold,
               t * F // nt, (t + 1) * F // nt)


def deposit_frames(dep, x, z, amounts, mixed: bool) -> np.ndarray:
    """(F, nf, nz, nx) Lucy fields of F frames through a `Depositor`'s geometry, on dep.threads threads."""
    assert dep.kind == "lucy"
    g = dep.grid
    nt = max(1, min(dep.threads, x.shape[0]))
    a = np.ascontiguousarray(amounts, np.float64)
    out = np.empty((x.shape[0], a.shape[2], g.nz, g.nx))
    pads = np.zeros((nt,) + dep.shape_padded)
    fold = np.r_[dep.px, dep.pz, g.nx, g.nz, dep.sx, dep.sz].astype(float)
    args = (dep.x0, dep.z0, g.dx, g.dz, dep.c, dep.w, mixed, dep.ox, dep.oz, dep.ox.astype(np.float32),
            dep.oz.astype(np.float32))
    if nt == 1:
        _block(x, z, a, out, pads[0], *args, dep.win[0], dep.bufs[0], fold, 0, x.shape[0])
    else:
        _use_threads(nt)
        _frames(x, z, a, out, pads, *args, dep.win[:nt], dep.bufs[:nt], fold)
    return out
