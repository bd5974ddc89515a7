"""Processes of a sweep (the stage subprocesses tagged with the sweep directory in their environment)
and what identical results of two sweeps mean for an HDF5 artifact."""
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


def h5_numbers(p: Path) -> dict:
    """Every dataset and the input hash: what 'identical results' means for an HDF5 artifact."""
    import h5py

    out = {}
    with h5py.File(p, "r") as f:
        out["input_hash"] = f.attrs["input_hash"]
        f.visititems(lambda n, o: out.__setitem__(n, o[()].tobytes()) if isinstance(o, h5py.Dataset) else None)
    return out
