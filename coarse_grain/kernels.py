"""Coarse-graining kernels and the particle → grid deposit (the hot loop, in numba).

Kernels (2D, radial, width w in paper units):
  lucy      φ ∝ (1 + 3q)(1 − q)³, q = r/c, cut-off c = 2w (Weinhart et al. convention);
            per-component standard deviation 0.598 w.
  gaussian  φ ∝ exp(−r²/2w²), cut off at c = 3w; standard deviation ≈ w.

Normalisation is discrete and exact: each particle's weights over the grid cells
are divided by their own sum × cell area, so Σ_cells φ_i dA = 1 to round-off for
every particle wherever it sits relative to the grid.

Walls (mirror images): the deposit goes onto a grid padded with ghost cells
beyond each wall; the ghost cells are then folded back onto their mirror cells.
Cell centres are symmetric about each wall, so a ghost cell is exactly the
image of a real cell: folding = adding the particle's mirror image. Mass folds
with +, the momentum component normal to a wall with − (the image moves the
other way: no flux through the wall, j_n = 0 at the wall), and the xz component
of a flux tensor with − across either wall. Nothing leaks out of the box.
"""
from __future__ import annotations

import math
import os

from granconv.numba_import import numba as nb
import numpy as np

from coarse_grain.kernel_spec import KERNEL_STD, KERNELS, PARITY_X, PARITY_Z, cutoff, kind_code  # noqa: F401


@nb.njit(inline="always", fastmath=True, nogil=True)
def _add_weights(out, a, i, weights, s, dA, l0, k0, nl, nk):
    """out[f, l0:l0+nl, k0:k0+nk] += a[i, f] · weights / (s·dA): one particle's normalised deposit."""
    norm = 1.0 / (s * dA)
    for f in range(a.shape[1]):
        af = a[i, f] * norm
        if af == 0.0:
            continue
        for l in range(nl):
            row = out[f, l0 + l]
            for k in range(nk):
                row[k0 + k] += af * weights[l, k]


@nb.njit(cache=True, fastmath=True, nogil=True)
def _deposit(px, pz, a, out, x0, z0, dx, dz, c, w, kind, buf):
    """Add Σ_i a[i, f] φ̂_i(cell) to out[f] for all particles (φ̂ exactly normalised).

    px, pz: (N,) positions; a: (N, nf) per-particle amounts; out: (nf, NZ, NX)
    padded grid whose cell (l, k) has centre (x0 + (k + ½)dx, z0 + (l + ½)dz);
    buf: (LZ, LX) scratch at least as large as a kernel stencil.
    """
    n = px.shape[0]
    NZ = out.shape[1]
    NX = out.shape[2]
    c2 = c * c
    invc = 1.0 / c
    inv2w2 = 0.5 / (w * w)
    dA = dx * dz
    wx = np.empty(buf.shape[1])
    for i in range(n):
        xi = px[i]
        zi = pz[i]
        k0 = int(math.ceil((xi - c - x0) / dx - 0.5))
        k1 = int(math.floor((xi + c - x0) / dx - 0.5))
        l0 = int(math.ceil((zi - c - z0) / dz - 0.5))
        l1 = int(math.floor((zi + c - z0) / dz - 0.5))
        if k0 < 0:
            k0 = 0
        if l0 < 0:
            l0 = 0
        if k1 > NX - 1:
            k1 = NX - 1
        if l1 > NZ - 1:
            l1 = NZ - 1
        nk = k1 - k0 + 1
        nl = l1 - l0 + 1
        if nk <= 0 or nl <= 0:
            continue
        for k in range(nk):
            ddx = x0 + (k0 + k + 0.5) * dx - xi
            wx[k] = ddx * ddx
        s = 0.0
        for l in range(nl):
            ddz = z0 + (l0 + l + 0.5) * dz - zi
            dz2 = ddz * ddz
            if kind == 0:
                for k in range(nk):
                    r2 = wx[k] + dz2
                    q = math.sqrt(r2) * invc
                    omq = 1.0 - q
                    v = (1.0 + 3.0 * q) * omq * omq * omq
                    if r2 >= c2:
                        v = 0.0
                    buf[l, k] = v
                    s += v
            else:
                for k in range(nk):
                    r2 = wx[k] + dz2
                    v = math.exp(-r2 * inv2w2)
                    if r2 >= c2:
                        v = 0.0
                    buf[l, k] = v
                    s += v
        if s <= 0.0:
            continue
        _add_weights(out, a, i, buf, s, dA, l0, k0, nl, nk)


@nb.njit(inline="always", fastmath=True, nogil=True)
def _window_weights(ex, ez, c, w, kind, flat, ox, oz):
    """flat[j] = φ at the window's cell j (offsets ox[j] + ex, oz[j] + ez), 0 past the cut-off; returns Σ."""
    c2 = c * c
    s = 0.0
    if kind == 0:  # two loops, not a branch per cell: each vectorises
        invc = 1.0 / c
        for j in range(flat.shape[0]):
            ddx = ox[j] + ex
            ddz = oz[j] + ez
            r2 = ddx * ddx + ddz * ddz
            q = math.sqrt(r2) * invc
            omq = 1.0 - q
            v = (1.0 + 3.0 * q) * omq * omq * omq
            v = v if r2 < c2 else 0.0
            flat[j] = v
            s += v
    else:
        inv2w2 = 0.5 / (w * w)
        for j in range(flat.shape[0]):
            ddx = ox[j] + ex
            ddz = oz[j] + ez
            r2 = ddx * ddx + ddz * ddz
            v = math.exp(-r2 * inv2w2)
            v = v if r2 < c2 else 0.0
            flat[j] = v
            s += v
    return s


@nb.njit(cache=True, fastmath=True, nogil=True)
def _deposit_window(px, pz, a, out, x0, z0, dx, dz, c, w, kind, ox, oz, win, buf, i0, i1):
    """`_deposit` for particles i0..i1 with a FIXED window of win.shape = (SZ, SX) cells per particle.

    The window starts at the particle's first cell within the cut-off and is as wide as any
    particle's stencil can be (floor(2c/dx) + 1, rounded up to a multiple of WIN), so one flat,
    vectorisable loop computes its weights (cells past the cut-off get 0) and the accumulation rows
    have one length.
    ox, oz: (SZ·SX,) cell-centre offsets (k + ½)dx, (l + ½)dz of the window's cells. The particle
    loop is `_deposit_stencils`'s, with the per-cell weights for either kernel (not separable).
    """
    _deposit_stencils(px, pz, a, out, x0, z0, dx, dz, c, w, kind, False, ox, oz, win, np.empty((4, 1)), buf, i0, i1)


ROW = 8  # the row kernel's windows are a multiple of 8 cells wide: whole vectors, no scalar tail
WIN = 4  # the fixed window's rows are a multiple of 4 cells wide: 8 + 4 lanes, no scalar tail (11 → 12: 1.11-1.14x)


@nb.njit(cache=True, fastmath=True, nogil=True)
def _row_weights(xi, zi, k0, l0, x0, z0, dx, dz, c, w, kind, separable, win, flat, ox, oz, g):
    """win[l, k] = φ(cell (l0 + l, k0 + k) − particle), 0 at and past the cut-off; returns Σ win.

    Lucy (or not `separable`): one flat loop over the window (a square root or exp per cell). Gaussian and
    separable: exp(−Δx²/2w²)·exp(−Δz²/2w²) from one row and one column of factors (no exp per cell).
    flat: win as one (SZ·SP,) array (made once by the caller: a reshape per grain costs reference counts);
    ox, oz: the window's cell-centre offsets, flat (SZ·SP,); g: (4, max(SZ, SP)) scratch.
    """
    SZ, SP = win.shape
    ex = x0 + k0 * dx - xi
    ez = z0 + l0 * dz - zi
    if kind == 0 or not separable:  # the fixed window's flat loop over the window's cells
        return _window_weights(ex, ez, c, w, kind, flat, ox, oz)
    c2 = c * c
    s = 0.0
    inv2w2 = 0.5 / (w * w)
    for k in range(SP):
        d = ox[k] + ex
        g[0, k] = d * d
        g[1, k] = math.exp(-d * d * inv2w2)
    for l in range(SZ):
        d = oz[l * SP] + ez
        g[2, l] = d * d
        g[3, l] = math.exp(-d * d * inv2w2)
    for l in range(SZ):
        z2 = g[2, l]
        gz = g[3, l]
        for k in range(SP):
            v = g[1, k] * gz
            v = v if g[0, k] + z2 < c2 else 0.0
            win[l, k] = v
            s += v
    return s


@nb.njit(cache=True, fastmath=True, nogil=True)
def _deposit_rows(px, pz, a, out, x0, z0, dx, dz, c, w, kind, ox, oz, win, g, buf, i0, i1):
    """`_deposit` for particles i0..i1, each through a window of win.shape = (SZ, SP) cells.

    SP is the widest stencil rounded up to a multiple of ROW, so every accumulation row is
    whole vectors (the cells past the cut-off get weight 0); the Gaussian's weights are separable.
    """
    _deposit_stencils(px, pz, a, out, x0, z0, dx, dz, c, w, kind, True, ox, oz, win, g, buf, i0, i1)


@nb.njit(cache=True, fastmath=True, nogil=True)
def _deposit_stencils(px, pz, a, out, x0, z0, dx, dz, c, w, kind, separable, ox, oz, win, g, buf, i0, i1):
    """The particle loop of both window routes: each particle's weights on its window (`_row_weights`),
    then accumulated; a particle whose window leaves the padded grid goes through `_deposit` (clipped)."""
    NZ = out.shape[1]
    NX = out.shape[2]
    SZ, SP = win.shape
    flat = win.reshape(SZ * SP)
    dA = dx * dz
    for i in range(i0, i1):
        xi = px[i]
        zi = pz[i]
        k0 = int(math.ceil((xi - c - x0) / dx - 0.5))
        l0 = int(math.ceil((zi - c - z0) / dz - 0.5))
        if k0 < 0 or l0 < 0 or k0 + SP > NX or l0 + SZ > NZ:
            _deposit(px[i:i + 1], pz[i:i + 1], a[i:i + 1], out, x0, z0, dx, dz, c, w, kind, buf)
            continue
        s = _row_weights(xi, zi, k0, l0, x0, z0, dx, dz, c, w, kind, separable, win, flat, ox, oz, g)
        if s <= 0.0:
            continue
        _add_weights(out, a, i, win, s, dA, l0, k0, SZ, SP)


@nb.njit(cache=True, fastmath=True, nogil=True)
def _frames_block(X, Z, A, out, pad, x0, z0, dx, dz, c, w, kind, rows, ox, oz, win, g, buf, fold, f0, f1):
    """Frames f0..f1: X[f], Z[f], A[f] → out[f] (folded) through one padded grid and one scratch.

    rows: `_deposit_rows` (else `_deposit_window`, whose ox, oz, win are then passed);
    fold = (px, pz, nx, nz, sx..., sz...) as in `_fold`. win, g, buf give the scratch's shapes: the block
    allocates its own, because two threads' windows side by side in one array share a cache line (11 × 12
    doubles = 16.5 lines) that both rewrite for every grain (2 threads 1.41-1.56x slower for Lucy).
    """
    n = X.shape[1]
    nf = A.shape[2]
    gpx, gpz, nx, nz = int(fold[0]), int(fold[1]), int(fold[2]), int(fold[3])
    sx = fold[4:4 + nf]
    sz = fold[4 + nf:4 + 2 * nf]
    win, g, buf = np.empty(win.shape), np.empty(g.shape), np.empty(buf.shape)  # this thread's own
    for f in range(f0, f1):
        pad[:] = 0.0
        if rows:
            _deposit_rows(X[f], Z[f], A[f], pad, x0, z0, dx, dz, c, w, kind, ox, oz, win, g, buf, 0, n)
        else:
            _deposit_window(X[f], Z[f], A[f], pad, x0, z0, dx, dz, c, w, kind, ox, oz, win, buf, 0, n)
        out[f][:] = 0.0
        _fold(pad, out[f], gpx, gpz, sx, sz, nx, nz)


@nb.njit(cache=True, fastmath=True, nogil=True, parallel=True)
def _deposit_frames(X, Z, A, out, pads, x0, z0, dx, dz, c, w, kind, rows, ox, oz, wins, gs, bufs, fold):
    """`_frames_block` with the frames split into pads.shape[0] contiguous blocks, one per thread.

    Each block owns its frames, its padded grid, its scratch and its slices of out: no shared
    writes, no reduction.
    """
    nt = pads.shape[0]
    F = X.shape[0]
    for t in nb.prange(nt):
        _frames_block(X, Z, A, out, pads[t], x0, z0, dx, dz, c, w, kind, rows, ox, oz, wins[t], gs[t], bufs[t],
                      fold, t * F // nt, (t + 1) * F // nt)


@nb.njit(cache=True, fastmath=True, nogil=True, parallel=True)
def _deposit_threads(px, pz, a, outs, x0, z0, dx, dz, c, w, kind, ox, oz, wins, gs, bufs):
    """`_deposit_rows` for one frame with the particles split into outs.shape[0] parts, one grid each (prange).

    wins, gs, bufs give the scratch's shapes: each thread allocates its own, as `_frames_block` does (scratch
    side by side in one array shares cache lines between the threads)."""
    nt = outs.shape[0]
    n = px.shape[0]
    for t in nb.prange(nt):
        _deposit_rows(px, pz, a, outs[t], x0, z0, dx, dz, c, w, kind, ox, oz, np.empty(wins.shape[1:]),
                      np.empty(gs.shape[1:]), np.empty(bufs.shape[1:]), t * n // nt, (t + 1) * n // nt)


@nb.njit(cache=True, nogil=True)
def _fold(padded, out, px, pz, sx, sz, nx, nz):
    """Fold a padded grid (nf, nz+2pz, nx+2px) onto out (nf, nz, nx) with mirror parities."""
    nf = padded.shape[0]
    NZ = padded.shape[1]
    NX = padded.shape[2]
    for f in range(nf):
        for L in range(NZ):
            m = L - pz
            szf = 1.0
            if m < 0:
                m = -m - 1
                szf = sz[f]
            elif m >= nz:
                m = 2 * nz - 1 - m
                szf = sz[f]
            for K in range(NX):
                k = K - px
                sxf = 1.0
                if k < 0:
                    k = -k - 1
                    sxf = sx[f]
                elif k >= nx:
                    k = 2 * nx - 1 - k
                    sxf = sx[f]
                out[f, m, k] += szf * sxf * padded[f, L, K]


@nb.njit(cache=True, fastmath=False, nogil=True)
def moments_add(q, ref, s1, s2, cr):
    """One pass of `stats.Moments.add` for (nf, M) views: d = q - ref; s1 += d; s2 += d²; cr += d[0] d."""
    nf, m = q.shape
    for f in range(nf):
        for j in range(m):
            d = q[f, j] - ref[f, j]
            s1[f, j] += d
            s2[f, j] += d * d
            cr[f, j] += (q[0, j] - ref[0, j]) * d


def _omp_first() -> None:
    """Put numba's OpenMP pool first, unless a pool runs already or the user named a layer.

    With numba's default order (TBB first when installed, as here) a prange of two blocks can run both
    on one thread (seen in the continuum's banded stage, `continuum/fv/kernels_fused.py`); OpenMP's
    static schedule gives block t to thread t.
    """
    from numba.np.ufunc import parallel

    if parallel._is_initialized or str(nb.config.THREADING_LAYER).lower() != "default":
        return
    os.environ["NUMBA_THREADING_LAYER_PRIORITY"] = "omp tbb workqueue"
    nb.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


def _use_threads(n: int) -> None:
    _omp_first()
    nb.set_num_threads(min(n, nb.config.NUMBA_NUM_THREADS))


def env_threads() -> int:
    """Cores for one deposit: GRANCONV_THREADS (default 1; sweeps run one process per core)."""
    from granconv.errors import InputError

    text = os.environ.get("GRANCONV_THREADS", "1")
    if not (text.isdigit() and int(text) >= 1):
        raise InputError(f"threads (GRANCONV_THREADS) = {text!r} is invalid; allowed: an integer >= 1")
    return int(text)


class Depositor:
    """Deposits per-particle amounts onto a grid of the box with a fixed kernel and mirror walls.

    `deposit(x, z, amounts)` returns (nf, nz, nx) fields Σ_i a_i φ̂(r − r_i), with components
    ordered as `names` (used for the fold parities); `deposit_frames` does (F, N) frames at once,
    the frames split over `threads` cores (default `env_threads()`). `Depositor.route` selects the
    kernel: "rows" (whole-vector rows, separable Gaussian), "window" (the fixed window: the former
    default and the reference), "clipped" (the clipped stencil), "auto" (default: the fixed window
    for Lucy, the rows for Gaussian; the faster of the two in the bench). All are the exact deposit.
    """

    route = "auto"

    def __init__(self, grid, kind: str, w: float, names: tuple[str, ...], threads: int | None = None):
        self.grid = grid
        self.kind = kind
        self.code = kind_code(kind)
        self.w = float(w)
        self.c = cutoff(kind, w)
        self.names = tuple(names)
        self.threads = env_threads() if threads is None else int(threads)
        sz, sx = int(2 * self.c / grid.dz) + 1, int(2 * self.c / grid.dx) + 1  # widest stencil
        sp = -(-sx // ROW) * ROW
        self.px = int(math.ceil(self.c / grid.dx)) + 1
        self.pz = int(math.ceil(self.c / grid.dz)) + 1
        if self.px > grid.nx or self.pz > grid.nz:
            raise ValueError("kernel cut-off wider than the grid")
        if self.px + sp - sx <= grid.nx:  # room for the row kernel's zero-weight cells at the right wall
            self.px += sp - sx
        self.x0 = -self.px * grid.dx
        self.z0 = -self.pz * grid.dz
        self.shape_padded = (len(names), grid.nz + 2 * self.pz, grid.nx + 2 * self.px)
        self.buf = np.zeros((2 * self.pz + 3, 2 * self.px + 3))
        sw = -(-sx // WIN) * WIN  # the fixed window's row length (cells past the cut-off weigh 0)
        self.win = np.zeros((self.threads, sz, sw))
        self.bufs = np.zeros((self.threads,) + self.buf.shape)
        self.ox = np.tile((np.arange(sw) + 0.5) * grid.dx, sz)
        self.oz = np.repeat((np.arange(sz) + 0.5) * grid.dz, sw)
        self.rwin = np.zeros((self.threads, sz, sp))
        self.rg = np.zeros((self.threads, 4, max(sz, sp)))
        self.rox = np.tile((np.arange(sp) + 0.5) * grid.dx, sz)
        self.roz = np.repeat((np.arange(sz) + 0.5) * grid.dz, sp)
        self.sx = np.array([PARITY_X[n] for n in self.names], float)
        self.sz = np.array([PARITY_Z[n] for n in self.names], float)

    def new_padded(self) -> np.ndarray:
        return np.zeros(self.shape_padded)

    def uses_rows(self) -> bool:
        return self.route == "rows" or (self.route == "auto" and self.kind == "gaussian")

    def _args(self):
        g = self.grid
        return self.x0, self.z0, g.dx, g.dz, self.c, self.w, self.code

    def add(self, padded: np.ndarray, x: np.ndarray, z: np.ndarray, amounts: np.ndarray) -> None:
        """Accumulate onto a padded grid (fold later: folding is linear)."""
        x, z = np.ascontiguousarray(x, np.float64), np.ascontiguousarray(z, np.float64)
        a = np.ascontiguousarray(amounts, np.float64)
        args = self._args()
        if self.route == "clipped":
            _deposit(x, z, a, padded, *args, self.buf)
        elif not self.uses_rows() and self.threads == 1:
            _deposit_window(x, z, a, padded, *args, self.ox, self.oz, self.win[0], self.buf, 0, x.shape[0])
        elif self.threads == 1:
            _deposit_rows(x, z, a, padded, *args, self.rox, self.roz, self.rwin[0], self.rg[0], self.buf,
                          0, x.shape[0])
        else:
            _use_threads(self.threads)
            outs = np.zeros((self.threads,) + padded.shape)
            _deposit_threads(x, z, a, outs, *args, self.rox, self.roz, self.rwin, self.rg, self.bufs)
            padded += outs.sum(axis=0)

    def fold(self, padded: np.ndarray) -> np.ndarray:
        out = np.zeros((padded.shape[0], self.grid.nz, self.grid.nx))
        _fold(padded, out, self.px, self.pz, self.sx, self.sz, self.grid.nx, self.grid.nz)
        return out

    def deposit(self, x, z, amounts) -> np.ndarray:
        """(nf, nz, nx) fields; the padded scratch grid is kept between calls (no page faults per frame)."""
        p = getattr(self, "_pad", None)
        if p is None:
            p = self._pad = self.new_padded()
        else:
            p.fill(0.0)
        self.add(p, x, z, amounts)
        return self.fold(p)

    def deposit_frames(self, x, z, amounts) -> np.ndarray:
        """(F, nf, nz, nx) fields of F frames: x, z (F, N), amounts (F, N, nf); frames split over the threads."""
        x, z = np.ascontiguousarray(x, np.float64), np.ascontiguousarray(z, np.float64)
        a = np.ascontiguousarray(amounts, np.float64)
        if self.route == "clipped":
            return np.stack([self.deposit(x[f], z[f], a[f]) for f in range(x.shape[0])])
        nt = max(1, min(self.threads, x.shape[0]))
        if nt > 1:
            _use_threads(nt)
        pads = getattr(self, "_pads", None)
        if pads is None or pads.shape[0] < nt:
            pads = self._pads = np.zeros((nt,) + self.shape_padded)
        out = np.empty((x.shape[0], len(self.names), self.grid.nz, self.grid.nx))
        fold = np.r_[self.px, self.pz, self.grid.nx, self.grid.nz, self.sx, self.sz].astype(float)
        rows = self.uses_rows()
        ox, oz, wins = (self.rox, self.roz, self.rwin) if rows else (self.ox, self.oz, self.win)
        if nt == 1:  # no parallel runtime to start (a process's start-up)
            _frames_block(x, z, a, out, pads[0], *self._args(), rows, ox, oz, wins[0], self.rg[0], self.bufs[0],
                          fold, 0, x.shape[0])
        else:
            _deposit_frames(x, z, a, out, pads[:nt], *self._args(), rows, ox, oz, wins[:nt], self.rg[:nt],
                            self.bufs[:nt], fold)
        return out
