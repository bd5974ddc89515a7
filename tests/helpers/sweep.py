"""Processes of a sweep: the stage subprocesses tagged with the sweep directory in their environment."""
from __future__ import annotations

from pathlib import Path


def tagged_pids(out: Path) -> list[int]:
    """PIDs on this host tagged (in their environment) as a stage of the sweep in `out`."""
    needle = f"GRANCONV_SWEEP_STAGE={out}".encode()
    pids = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            if needle in (d / "environ").read_bytes():
                pids.append(int(d.name))
        except OSError:
            pass
    return pids
