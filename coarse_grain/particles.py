"""Streaming reader of an H5MD `particles.h5` (the layout of COMMON.md / docs/dem.md).

Opens the file, checks the layout once (every failure → one-line InputError),
keeps only the small per-frame metadata (phase, cycle, time: a few numbers per
frame) and hands out one frame at a time, so memory does not grow with the
number of frames.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from granconv.artifacts import open_artifact
from granconv.errors import InputError
from granconv.units import si_value

WHAT = "particles.h5"


@dataclass
class Frame:
    index: int
    time: float
    phase: float
    cycle: int
    pos: np.ndarray   # (N, 3) box frame, paper units
    vel: np.ndarray   # (N, 3)
    ids: np.ndarray   # (N,)


class ParticleStore:
    """An open particles.h5, or any H5MD trajectory with a case; use as a context manager.

    A file without granconv's record (e.g. from MDAnalysis' H5MDWriter) needs `case` (a validated
    case dict: box, drive, grains). `unit` attributes (H5MD units module) are converted to the
    paper's units; absent units mean paper units (granconv's own files). `radius_mm` stands in for a
    missing radius element; phase and cycle follow from ωt (ω of `frequency_hz`, else the case's)
    when /observables has none.
    """

    def __init__(self, path: str | Path, *, case: dict | None = None, radius_mm: float | None = None,
                 frequency_hz: float | None = None):
        self.path = Path(path)
        self.case_override, self.radius_mm, self.frequency_hz = case, radius_mm, frequency_hz
        self.f = _open(self.path, foreign_ok=case is not None)
        try:
            self._check()
        except InputError:
            self.f.close()
            raise
        except (KeyError, ValueError, TypeError, OSError) as e:
            self.f.close()
            raise InputError(f"{WHAT} {self.path}: unreadable H5MD layout ({e.__class__.__name__}: "
                             f"{str(e).splitlines()[0] if str(e) else ''})") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()

    def _need(self, name: str):
        if name not in self.f:
            raise InputError(f"{WHAT} {self.path}: missing {name} (not an H5MD particle store)")
        return self.f[name]

    def _case(self) -> None:
        f, p = self.f, self.path
        if self.case_override is not None:
            from granconv.case import case_config

            self.case_config = case_config(self.case_override)
        elif "case_json" not in f.attrs:
            raise InputError(f"{WHAT} {p}: no case_json attribute; give the case (--case CASE.toml)")
        else:
            try:
                self.case_config = json.loads(f.attrs["case_json"])
            except (TypeError, ValueError):
                raise InputError(f"{WHAT} {p}: case_json attribute is not valid JSON") from None
        v = f.attrs.get("input_hash")
        self.input_hash = None if v is None else (v.decode() if isinstance(v, bytes) else str(v))
        from granconv.units import Units

        self.units = Units(float(self.case_config["drive"]["frequency_hz"]))

    def _check(self) -> None:
        self._case()
        self.group = g = _particle_group(self.f, self.path)
        self.base = f"particles/{g}"
        self._scales()
        self._box()
        self.pos = self._need(f"{self.base}/position/value")
        self.vel = self._need(f"{self.base}/velocity/value")
        p = self.path
        if self.pos.ndim != 3 or self.pos.shape[2] != 3:
            raise InputError(f"{WHAT} {p}: position/value has shape {self.pos.shape}; allowed: (frames, N, 3)")
        if self.vel.shape != self.pos.shape:
            raise InputError(f"{WHAT} {p}: velocity/value shape {self.vel.shape} differs from position "
                             f"{self.pos.shape}")
        self.n_frames, self.n = int(self.pos.shape[0]), int(self.pos.shape[1])
        if self.n_frames < 1 or self.n < 1:
            raise InputError(f"{WHAT} {p}: no frames or no particles (position shape {self.pos.shape})")
        self._radius()
        self._id()
        self._clock()
        self._check_fill()
        self.has_contacts = "contacts" in self.f

    def _unit(self, d, kind: str, scale: float) -> float:
        """Factor taking dataset `d`'s values to paper units: from its `unit` attribute, 1 without one."""
        if "unit" not in d.attrs:
            return 1.0
        text = d.attrs["unit"]
        text = text.decode() if isinstance(text, bytes) else str(text)
        try:
            return si_value(text, kind) / scale
        except ValueError:
            raise InputError(f"{WHAT} {self.path}: {d.name} has unit {text!r}; allowed: a {kind} in SI or "
                             "its multiples (m, mm, nm, Angstrom; s, ps; m s-1, Angstrom ps-1), or none "
                             "(paper units)") from None

    def _scales(self) -> None:
        u, b = self.units, self.base
        self.length_scale = self._unit(self._need(f"{b}/position/value"), "length", u.length_m)
        self.velocity_scale = self._unit(self._need(f"{b}/velocity/value"), "velocity", u.velocity_m_s)

    def _box(self) -> None:
        p, box = self.path, self._need(f"{self.base}/box")
        bound = [x.decode() if isinstance(x, bytes) else str(x) for x in np.ravel(box.attrs.get("boundary", []))]
        periodic = [ax for ax, b in zip("xyz", bound) if b.strip().lower() != "none"]
        if set(periodic) & {"x", "z"}:  # y (across the slab) is averaged out: periodic there is harmless
            raise InputError(f"{WHAT} {p}: box boundary {bound} is periodic in {', '.join(periodic)}; cg does not "
                             "unwrap periodic images; allowed: none (walls) in x and z")
        scale = self.length_scale
        if "edges" in box.attrs:  # granconv before H5MD units: [W, gap, H] as an attribute too
            edges = np.asarray(box.attrs["edges"], float)
        else:
            e = self._need(f"{self.base}/box/edges")
            d = e["value"] if isinstance(e, h5py.Group) else e
            scale = self._unit(d, "length", self.units.length_m) if "unit" in d.attrs else scale
            edges = np.asarray(d[()], float)
            if isinstance(e, h5py.Group):
                if not np.allclose(edges, edges[0], rtol=1e-9, atol=0):
                    raise InputError(f"{WHAT} {p}: the box changes between frames; allowed: a fixed box")
                edges = edges[0]
        if edges.shape == (3, 3):  # H5MD's matrix form: the box vectors as rows; a cuboid is diagonal
            if np.any(np.abs(edges - np.diag(np.diag(edges))) > 1e-12 * np.abs(edges).max()):
                raise InputError(f"{WHAT} {p}: box/edges is triclinic; allowed: a cuboid (diagonal) box")
            edges = np.diag(edges)
        edges = np.asarray(edges, float).ravel() * scale
        if edges.shape != (3,) or not np.all(np.isfinite(edges)) or np.any(edges <= 0):
            raise InputError(f"{WHAT} {p}: {self.base}/box/edges = {edges.tolist()} is invalid; "
                             "allowed: three positive finite lengths [W, gap, H]")
        self.width, self.gap, self.height = map(float, edges)

    def _radius(self) -> None:
        p, name = self.path, f"{self.base}/radius"
        if name in self.f:
            d = self.f[name]
            d = d["value"] if isinstance(d, h5py.Group) else d
            r = np.asarray(d[()], float) * self._unit(d, "length", self.units.length_m)
            if r.ndim == 2:  # time-dependent radius written as (F, N): take the first frame
                r = r[0]
        elif self.radius_mm is not None:
            r = np.full(self.n, self.units.length(self.radius_mm * 1e-3))
        else:
            d_mm = self.case_config.get("grains", {}).get("diameter_mm")
            raise InputError(f"{WHAT} {p}: no {name}; give the grain radius (--radius-mm, the case says "
                             f"diameter {d_mm} mm)")
        if r.shape != (self.n,) or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise InputError(f"{WHAT} {p}: {name} must be {self.n} positive finite values")
        self.radius = r

    def _id(self) -> None:
        name = f"{self.base}/id"
        if name not in self.f:  # optional in H5MD: the rows are the particles, in a fixed order
            self._ids, self._static_ids = None, np.arange(self.n)
            return
        ids = self.f[name]
        if isinstance(ids, h5py.Group):
            ids = self._need(f"{name}/value")
        self._ids = ids
        if ids.ndim == 1:
            if ids.shape != (self.n,):
                raise InputError(f"{WHAT} {self.path}: {name} has shape {ids.shape}; expected ({self.n},)")
            self._static_ids = np.asarray(ids[()])
        else:
            if ids.shape != (self.n_frames, self.n):
                raise InputError(f"{WHAT} {self.path}: id/value has shape {ids.shape}; "
                                 f"expected {(self.n_frames, self.n)}")
            self._static_ids = None

    def _series(self, d) -> np.ndarray:
        """An H5MD step/time dataset, per frame or scalar (fixed interval, optional `offset`)."""
        if d.shape == ():
            return float(d.attrs.get("offset", 0.0)) + float(d[()]) * np.arange(self.n_frames)
        return np.asarray(d[()], float)

    def _clock(self) -> None:
        p, f = self.path, self.f
        td = self._need(f"{self.base}/position/time")
        t = self._series(td)
        omega_hz = self.frequency_hz or float(self.case_config["drive"]["frequency_hz"])
        if "unit" in td.attrs:  # seconds (or ps …) → ωt
            t = t * self._unit(td, "time", 1.0) * 2 * np.pi * omega_hz
        self.time = t
        have = "observables/phase/value" in f and "observables/cycle/value" in f
        if have:
            self.phase = np.asarray(f["observables/phase/value"][()], float)
            self.cycle = np.asarray(f["observables/cycle/value"][()])
        else:  # ωt since the vibration started: phase ωt mod 2π, cycle ⌊ωt / 2π⌋
            # (a frame a rounding error before a cycle's start, as float32 times give, is at its start)
            self.cycle = np.floor(t / (2 * np.pi) + 1e-6)
            self.phase = np.maximum(t - 2 * np.pi * self.cycle, 0.0)
        for name, arr in (("position/time", self.time), ("phase", self.phase), ("cycle", self.cycle)):
            if arr.shape != (self.n_frames,):
                raise InputError(f"{WHAT} {p}: {name} has shape {arr.shape}; expected ({self.n_frames},) "
                                 "one value per frame")
            if not np.all(np.isfinite(arr)):
                raise InputError(f"{WHAT} {p}: {name} has non-finite values")
        if np.any(self.phase < -1e-9) or np.any(self.phase > 2 * np.pi + 1e-9):
            raise InputError(f"{WHAT} {p}: observables/phase/value outside [0, 2π]")
        self.cycle = self.cycle.astype(np.int64)
        if np.any(np.diff(self.time) <= 0):
            raise InputError(f"{WHAT} {p}: position/time is not strictly increasing")

    def _check_fill(self) -> None:
        """The grains must fit in the box: their solid volume fraction of it ≤ 1 (else units disagree)."""
        frac = float(np.sum(self.volumes) / (self.width * self.gap * self.height))
        if not frac <= 1.0:
            raise InputError(f"{WHAT} {self.path}: the grains fill {frac:.3g} of the box volume; allowed: ≤ 1 "
                             "(radius, box and positions in inconsistent units?)")

    def ids_static(self) -> np.ndarray:
        """Grain ids of the rows (frame 0 when ids are stored per frame)."""
        return self._static_ids if self._static_ids is not None else np.asarray(self._ids[0])

    @property
    def volumes(self) -> np.ndarray:
        return 4.0 / 3.0 * np.pi * self.radius**3

    def frame(self, k: int) -> Frame:
        pos = np.asarray(self.pos[k], np.float64)
        vel = np.asarray(self.vel[k], np.float64)
        if self.length_scale != 1.0:
            pos *= self.length_scale
        if self.velocity_scale != 1.0:
            vel *= self.velocity_scale
        ids = self._static_ids if self._static_ids is not None else np.asarray(self._ids[k])
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            raise InputError(f"{WHAT} {self.path}: frame {k} has non-finite positions or velocities")
        return Frame(k, float(self.time[k]), float(self.phase[k]) % (2 * np.pi), int(self.cycle[k]), pos, vel, ids)


def _open(path: Path, foreign_ok: bool) -> h5py.File:
    """A granconv artifact, or (with a case given) any HDF5 file: every failure one line."""
    try:
        return open_artifact(path, WHAT)
    except InputError as e:
        if not (foreign_ok and "no input_hash" in str(e)):
            raise
    return h5py.File(path, "r")


def _particle_group(f: h5py.File, path: Path) -> str:
    """The particle group holding the trajectory: `all` if there, else the only one with a position."""
    if "particles" not in f:
        raise InputError(f"{WHAT} {path}: missing /particles (not an H5MD file)")
    names = [n for n, g in f["particles"].items() if isinstance(g, h5py.Group) and "position" in g]
    if "all" in names:
        return "all"
    if len(names) != 1:
        raise InputError(f"{WHAT} {path}: /particles has {len(names)} groups with a position ({names}); "
                         "allowed: exactly one")
    return names[0]
