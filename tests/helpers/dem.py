"""A tiny LIGGGHTS case for the DEM, CG-on-DEM and cross-check tests."""
from __future__ import annotations

from pathlib import Path

TINY = """
name = "tiny"
[drive]
gamma = 3.0
frequency_hz = 25.0
[box]
width_mm = 15.0
height_mm = 20.0
gap_mm = 1.2
[grains]
diameter_mm = 1.0
[fill]
n_grains = 200
[run]
settle_time_s = 0.1
cycles = {cycles}
transient_cycles = 1
phases_per_cycle = 8
frame = "{frame}"
record_contacts = {contacts}
"""

# issue 14's repro case, tiny.toml (284 grains, 6 cycles): the probes and the resume tests
ISSUE14_CASE = """name = "tiny"
drive = {gamma = 3.0, frequency_hz = 25.0}
box = {width_mm = 20.0, height_mm = 30.0, gap_mm = 1.2}
fill = {layers = 14}
run = {settle_time_s = 0.1, cycles = 6, transient_cycles = 1, phases_per_cycle = 8, seed = 1}
cg = {nx = 10, nz = 15}
continuum = {T = 10.0, R = 0.5, nx = 28, nz = 40, cycles = 2, average_cycles = 1}
"""


def edited(text: str, replace=(), extra: str = "") -> str:
    """`text` with each (old, new) replaced (each old must be there) and `extra` appended."""
    for a, b in replace:
        assert a in text, a
        text = text.replace(a, b)
    return text + extra


def tiny_case(tmp: Path, frame="box", cycles=3, contacts="false", name=None) -> Path:
    """Write the tiny case (200 grains, a 15 × 20 mm box) as tmp/NAME.toml; returns its path."""
    p = tmp / f"{name or 'tiny_' + frame}.toml"
    p.write_text(TINY.format(frame=frame, cycles=cycles, contacts=contacts))
    return p
