"""Read LIGGGHTS `dump custom` / `dump local` text files into numpy arrays.

`read_dump` is the vectorised reader the stage uses: it finds the frame boundaries once
and parses each frame's number block with numpy's C parser (`np.fromstring(sep=" ")`).
`read_dump_mdanalysis` reads the same file with MDAnalysis' LAMMPSDUMP reader (pure Python
per line, float32, positions shifted by the box's lower bounds) and undoes the shift; it
is kept for the cross-check test and the ingest benchmark. `read_dump_binary` reads the binary
form LIGGGHTS writes for a `dump custom` file named *.bin (full doubles, no text) with
numpy.fromfile: one structured read when every frame has one chunk of the same size.
"""
from __future__ import annotations

import mmap
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from granconv.errors import InputError

_ITEM = re.compile(rb"ITEM: TIMESTEP\n")


@dataclass
class Dump:
    steps: np.ndarray        # (F,) int
    columns: list[str]
    data: np.ndarray         # (F, N, C) float64, rows sorted by id within each frame
    box_lo: np.ndarray       # (F, 3)
    box_hi: np.ndarray       # (F, 3)

    def col(self, name: str) -> np.ndarray:
        return self.data[..., self.columns.index(name)]

    def cols(self, *names: str) -> np.ndarray:
        return self.data[..., [self.columns.index(n) for n in names]]


def _frames(buf) -> list[int]:
    return [m.start() for m in _ITEM.finditer(buf)]


def _header(buf, start: int):
    """Parse one frame header; returns (step, count, lo, hi, columns, offset of first data line)."""
    pos = start
    lines = []
    for _ in range(9):
        nl = buf.find(b"\n", pos)
        if nl < 0:
            raise ValueError("truncated header")
        lines.append(bytes(buf[pos:nl]))
        pos = nl + 1
    step = int(lines[1])
    count = int(lines[3])
    lo, hi = np.empty(3), np.empty(3)
    for k in range(3):
        a = lines[5 + k].split()
        lo[k], hi[k] = float(a[0]), float(a[1])
    cols = [c.decode() for c in lines[8].split()[2:]]
    return step, count, lo, hi, cols, pos


def iter_dump(path: str | Path, *, sort_by: str | None = "id"):
    """Yield (step, lo, hi, columns, rows (N, C) float64 sorted by `sort_by`) frame by frame.

    Memory stays at one frame: the stage streams multi-GB dumps into HDF5 with this.
    Raises InputError on a truncated frame or a changing atom count. A *.bin file is read as
    a binary dump with the template's columns (`DUMP_COLUMNS`).
    """
    p = Path(path)
    if not p.is_file() or p.stat().st_size == 0:
        raise InputError(f"dump {p}: missing or empty")
    if p.suffix == ".bin":
        yield from _iter_binary(p, sort_by)
        return
    with open(p, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        starts = _frames(buf)
        if not starts:
            raise InputError(f"dump {p}: no 'ITEM: TIMESTEP' frames")
        ends = starts[1:] + [len(buf)]
        cols0, N = None, None
        for f, (s, e) in enumerate(zip(starts, ends)):
            try:
                step, n, lo, hi, cols, d0 = _header(buf, s)
            except (ValueError, IndexError):
                raise InputError(f"dump {p}: frame {f} has a broken header (truncated file?)") from None
            if cols0 is None:
                cols0, N = cols, n
                k = cols0.index(sort_by) if sort_by in cols0 else None
            elif n != N or cols != cols0:
                raise InputError(f"dump {p}: frame {f} (step {step}) has {n} rows, the first had {N}; "
                                 "allowed: a constant atom count (dump after insertion)")
            vals = np.fromstring(buf[d0:e], sep=" ")  # noqa: NPY201 - C text parser, the fast path
            C = len(cols0)
            if vals.size != N * C:
                raise InputError(f"dump {p}: frame {f} (step {step}) is truncated ({vals.size} of {N * C} numbers)")
            rows = vals.reshape(N, C)
            if k is not None and np.any(rows[1:, k] < rows[:-1, k]):
                rows = rows[np.argsort(rows[:, k], kind="stable")]
            yield step, lo, hi, cols0, rows


def read_dump(path: str | Path, *, sort_by: str | None = "id") -> Dump:
    """All frames of a LAMMPS/LIGGGHTS text dump with a constant row count, in one array."""
    steps, los, his, data, cols = [], [], [], [], None
    for step, lo, hi, cols, rows in iter_dump(path, sort_by=sort_by):
        steps.append(step)
        los.append(lo)
        his.append(hi)
        data.append(rows)
    return Dump(np.array(steps, dtype=np.int64), cols, np.stack(data), np.array(los), np.array(his))


@dataclass
class LocalDump:
    steps: np.ndarray        # (F,)
    offsets: np.ndarray      # (F+1,) row ranges per frame
    columns: list[str]
    data: np.ndarray         # (R, C)


def read_local(path: str | Path) -> LocalDump:
    """A `dump local` file (contacts): a varying number of rows per frame, stacked."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"dump {p}: missing")
    with open(p, "rb") as fh:
        raw = fh.read()
    starts = _frames(raw)
    ends = starts[1:] + [len(raw)]
    steps, counts, blocks, cols0 = [], [], [], None
    for f, (s, e) in enumerate(zip(starts, ends)):
        step, n, _, _, cols, d0 = _header(raw, s)
        cols0 = cols0 or cols
        C = len(cols0)
        vals = np.fromstring(raw[d0:e], sep=" ") if n else np.empty(0)  # noqa: NPY201
        if vals.size != n * C:
            raise InputError(f"dump {p}: frame {f} (step {step}) is truncated")
        blocks.append(vals.reshape(n, C))
        steps.append(step)
        counts.append(n)
    data = np.concatenate(blocks) if blocks else np.empty((0, len(cols0 or [])))
    return LocalDump(np.array(steps, dtype=np.int64), np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                     cols0 or [], data)


def read_dump_mdanalysis(path: str | Path):
    """The same dump through MDAnalysis (LAMMPSDUMP): returns steps, ids, positions, velocities, radius.

    MDAnalysis stores float32 and subtracts the box's lower bounds from the positions
    (its "translate the box to the origin"); the lower bounds are returned so callers can
    compare exactly: mda_pos == float32(float32(x) - lo).
    """
    import warnings

    import MDAnalysis as mda

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = mda.Universe(str(path), format="LAMMPSDUMP", topology_format="LAMMPSDUMP",
                         additional_columns=["radius"])
        F, N = len(u.trajectory), len(u.atoms)
        steps = np.empty(F, dtype=np.int64)
        pos = np.empty((F, N, 3), dtype=np.float32)
        vel = np.empty((F, N, 3), dtype=np.float32)
        rad = np.empty((F, N))
        for f, ts in enumerate(u.trajectory):
            steps[f] = ts.data["step"]
            pos[f] = ts.positions
            vel[f] = ts.velocities
            rad[f] = ts.data["radius"]
    return steps, np.sort(u.atoms.ids), pos, vel, rad


DUMP_COLUMNS = ("id", "type", "x", "y", "z", "vx", "vy", "vz", "radius")  # the template's dump custom


def _binary_frames(raw: np.ndarray, p: Path):
    """Offsets of the frames of a binary dump: (step, lo, hi, size_one, [(offset, count) of each chunk]).

    Layout per frame (LAMMPS/LIGGGHTS 3.x): int64 step, int64 natoms, int32 triclinic, int32
    boundary[6], float64 xlo xhi ylo yhi zlo zhi (+ xy xz yz if triclinic), int32 size_one,
    int32 nchunk, then nchunk times: int32 n, float64[n]."""
    out, pos, size = [], 0, raw.size
    while pos < size:
        if pos + 100 > size:
            raise InputError(f"dump {p}: truncated binary frame header at byte {pos}")
        step, natoms = raw[pos:pos + 16].view("<i8")
        tri = int(raw[pos + 16:pos + 20].view("<i4")[0])
        nbox = 9 if tri else 6
        box = raw[pos + 44:pos + 44 + 8 * nbox].view("<f8")
        q = pos + 44 + 8 * nbox
        size_one, nchunk = raw[q:q + 8].view("<i4")
        q += 8
        chunks = []
        for _ in range(int(nchunk)):
            if q + 4 > size:
                raise InputError(f"dump {p}: truncated binary frame at step {int(step)}")
            n = int(raw[q:q + 4].view("<i4")[0])
            if q + 4 + 8 * n > size:
                raise InputError(f"dump {p}: truncated binary frame at step {int(step)}")
            chunks.append((q + 4, n))
            q += 4 + 8 * n
        if sum(n for _, n in chunks) != natoms * size_one:
            raise InputError(f"dump {p}: binary frame at step {int(step)} holds {sum(n for _, n in chunks)} numbers, "
                             f"expected {int(natoms)} x {int(size_one)}")
        out.append((int(step), box[0:6:2].copy(), box[1:6:2].copy(), int(size_one), chunks))
        pos = q
    return out


def _iter_binary(p: Path, sort_by: str | None, columns=DUMP_COLUMNS):
    raw = np.memmap(p, dtype=np.uint8, mode="r")
    C = len(columns)
    k = columns.index(sort_by) if sort_by in columns else None
    N = None
    for step, lo, hi, size_one, chunks in _binary_frames(raw, p):
        rows = np.concatenate([np.array(raw[o:o + 8 * n].view("<f8")) for o, n in chunks])
        if size_one != C:
            raise InputError(f"dump {p}: {size_one} columns per atom, expected {C} ({', '.join(columns)})")
        rows = rows.reshape(-1, C)
        if N is not None and rows.shape[0] != N:
            raise InputError(f"dump {p}: step {step} has {rows.shape[0]} rows, the first had {N}; "
                             "allowed: a constant atom count (dump after insertion)")
        N = rows.shape[0]
        if k is not None and np.any(rows[1:, k] < rows[:-1, k]):
            rows = rows[np.argsort(rows[:, k], kind="stable")]
        yield step, lo, hi, list(columns), rows


def read_dump_binary(path: str | Path, columns=DUMP_COLUMNS, *, sort_by: str | None = "id") -> Dump:
    """All frames of a binary `dump custom` (*.bin); `columns` names the dump's columns (not stored)."""
    p = Path(path)
    if not p.is_file() or p.stat().st_size == 0:
        raise InputError(f"dump {p}: missing or empty")
    raw = np.memmap(p, dtype=np.uint8, mode="r")  # numpy.fromfile without reading what is not used
    frames = _binary_frames(raw, p)
    C = len(columns)
    if any(f[3] != C for f in frames):
        raise InputError(f"dump {p}: {frames[0][3]} columns per atom, {C} names given ({', '.join(columns)})")
    counts = {sum(n for _, n in f[4]) for f in frames}
    if len(counts) != 1:
        raise InputError(f"dump {p}: the atom count changes between frames; allowed: a constant atom count")
    N = counts.pop() // C
    if all(len(f[4]) == 1 for f in frames):  # one chunk per frame, equal sizes: one strided view
        first, stride = frames[0][4][0][0], (frames[1][4][0][0] - frames[0][4][0][0] if len(frames) > 1 else 0)
        idx = first + stride * np.arange(len(frames))
        data = np.stack([raw[i:i + 8 * N * C].view("<f8").reshape(N, C) for i in idx])
    else:
        data = np.stack([np.concatenate([raw[o:o + 8 * n].view("<f8") for o, n in f[4]]).reshape(N, C)
                         for f in frames])
    if sort_by in columns:
        k = columns.index(sort_by)
        order = np.argsort(data[..., k], axis=1, kind="stable")
        if np.any(order != np.arange(N)):
            data = np.take_along_axis(data, order[..., None], axis=1)
    return Dump(np.array([f[0] for f in frames], dtype=np.int64), list(columns), data,
                np.array([f[1] for f in frames]), np.array([f[2] for f in frames]))


def truncate_from_step(path: str | Path, step: int) -> int:
    """Cut a text dump just before its first frame with timestep >= `step` (resume point).

    Also removes a partial last frame written when the run was killed. Returns the number
    of frames kept. A missing file is left missing (0).
    """
    p = Path(path)
    if not p.is_file():
        return 0
    with open(p, "r+b") as fh:
        size = fh.seek(0, 2)
        if size == 0:
            return 0
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            cut, kept = size, 0
            for s in _frames(buf):
                nl = buf.find(b"\n", s + 15)
                try:
                    st = int(buf[s + 15:nl])
                except ValueError:
                    cut = s
                    break
                if st >= step:
                    cut = s
                    break
                kept += 1
        fh.truncate(cut)
    return kept
