"""The paper's units (length g/ω², time 1/ω, velocity g/ω) and their SI values.

The DEM layer works in SI and converts once, at its edge, with a `Units` object;
every artifact stores `Units.attrs()` so the conversion is always recorded.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

G_STANDARD = 9.81  # m/s², the value LIGGGHTS runs are given


@dataclass(frozen=True)
class Units:
    frequency_hz: float
    g: float = G_STANDARD

    @property
    def omega(self) -> float:
        return 2.0 * math.pi * self.frequency_hz

    @property
    def length_m(self) -> float:
        """One paper length unit, g/ω², in metres."""
        return self.g / self.omega**2

    @property
    def time_s(self) -> float:
        """One paper time unit, 1/ω, in seconds."""
        return 1.0 / self.omega

    @property
    def velocity_m_s(self) -> float:
        """One paper velocity unit, g/ω, in m/s."""
        return self.g / self.omega

    def length(self, metres):
        return metres / self.length_m

    def time(self, seconds):
        return seconds / self.time_s

    def velocity(self, m_per_s):
        return m_per_s / self.velocity_m_s

    def attrs(self) -> dict:
        """HDF5 attributes recording the conversion (paper unit → SI)."""
        return {
            "units": "paper: length g/omega^2, time 1/omega, velocity g/omega; density = solid volume fraction",
            "unit_length_m": self.length_m,
            "unit_time_s": self.time_s,
            "unit_velocity_m_per_s": self.velocity_m_s,
            "frequency_hz": self.frequency_hz,
            "g_m_per_s2": self.g,
        }


LENGTH_M = {"m": 1.0, "metre": 1.0, "meter": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "micrometer": 1e-6,
            "nm": 1e-9, "Angstrom": 1e-10, "angstrom": 1e-10, "A": 1e-10, "pm": 1e-12, "fm": 1e-15}
TIME_S = {"s": 1.0, "second": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "ps": 1e-12, "fs": 1e-15}
_POW = re.compile(r"^([A-Za-z]+)\^?(-?\d+)?$")


def si_value(text: str, kind: str) -> float:
    """One `text` unit ("nm", "0.000397 m", "Angstrom ps-1", "m/s") in SI (m, s or m/s) for kind
    length, time or velocity; ValueError when it is not such a unit (the H5MD units module's forms)."""
    words = str(text).replace("/", " /").split()
    factor = 1.0
    if words and re.fullmatch(r"[-+0-9.eE]+", words[0]):
        factor, words = float(words[0]), words[1:]
    want = {"length": (1, 0), "time": (0, 1), "velocity": (1, -1)}[kind]
    powers, scale, sign = [0, 0], factor, 1
    for w in words:
        if w.startswith("/"):
            sign, w = -1, w[1:]
        m = _POW.match(w)
        if not m:
            raise ValueError(f"unit {text!r}")
        name, p = m.group(1), sign * int(m.group(2) or 1)
        if name in LENGTH_M:
            powers[0] += p
            scale *= LENGTH_M[name] ** p
        elif name in TIME_S:
            powers[1] += p
            scale *= TIME_S[name] ** p
        else:
            raise ValueError(f"unit {text!r}")
    if tuple(powers) != want:
        raise ValueError(f"unit {text!r} is not a {kind}")
    return scale
