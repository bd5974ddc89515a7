"""Atomic writes, config hashes and the skip-if-up-to-date rule shared by every stage.

Every artifact carries the attributes `input_hash` (hash of everything that
determined it), `code_version`, `case_json` and `case_hash`. A stage whose output
exists with the same `input_hash` is skipped; an output with a different hash is
never silently overwritten: it is moved aside to `NAME.superseded-<hash8>.EXT`
and the move is reported.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Iterator

import h5py

from granconv.errors import InputError


def canonical_json(obj) -> str:
    """Deterministic JSON (sorted keys, no whitespace) for hashing and for attributes."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def config_hash(*parts) -> str:
    """SHA-256 hex digest over the canonical JSON of `parts` (configs, upstream hashes)."""
    h = hashlib.sha256()
    for p in parts:
        h.update(canonical_json(p).encode())
        h.update(b"\0")
    return h.hexdigest()


def file_hash(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def stored_hash(path: str | os.PathLike) -> str | None:
    """The `input_hash` attribute of an HDF5 artifact, or None if absent/unreadable."""
    p = Path(path)
    if not p.is_file():
        return None
    try:
        with h5py.File(p, "r") as f:
            v = f.attrs.get("input_hash")
    except OSError:
        return None
    if isinstance(v, bytes):
        v = v.decode()
    return v


def up_to_date(path: str | os.PathLike, input_hash: str) -> bool:
    """True when `path` exists and was made from exactly these inputs: the stage may be skipped."""
    return stored_hash(path) == input_hash


def set_aside(path: str | os.PathLike, log=None) -> Path | None:
    """Move an existing artifact made from other inputs out of the way (never delete it)."""
    p = Path(path)
    if not p.exists():
        return None
    old = stored_hash(p) or "unknown0"
    dest = p.with_name(f"{p.stem}.superseded-{old[:8]}{p.suffix}")
    n = 1
    while dest.exists():
        dest = p.with_name(f"{p.stem}.superseded-{old[:8]}-{n}{p.suffix}")
        n += 1
    os.replace(p, dest)
    (log or (lambda m: print(m, file=sys.stderr)))(f"granconv: {p} was made from other inputs; kept as {dest.name}")
    return dest


def _check_writable_dir(d: Path) -> None:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"output directory {d}: cannot create ({e.strerror})") from None
    if not os.access(d, os.W_OK):
        raise InputError(f"output directory {d}: not writable")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is fsynced and renamed onto `path`.

    On any exception the temporary file is removed and `path` is untouched, so a
    later stage can never read a half-written artifact.
    """
    dest = Path(path)
    _check_writable_dir(dest.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".part", dir=dest.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, dest)
    except OSError as e:
        tmp_path.unlink(missing_ok=True)
        if e.errno == 28:  # ENOSPC
            raise InputError(f"{dest}: no space left on device; nothing was written") from None
        raise
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_h5(path: str | os.PathLike, *, input_hash: str, case: dict | None = None,
              stage: str = "", extra_attrs: dict | None = None) -> Iterator[h5py.File]:
    """Open a new HDF5 file for writing atomically, pre-filled with the provenance attributes."""
    from granconv import code_version

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["input_hash"] = input_hash
            f.attrs["code_version"] = code_version()
            f.attrs["stage"] = stage
            if case is not None:
                f.attrs["case_json"] = canonical_json(case)
                f.attrs["case_hash"] = config_hash(case)
            for k, v in (extra_attrs or {}).items():
                f.attrs[k] = v
            yield f


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def open_artifact(path: str | os.PathLike, what: str) -> h5py.File:
    """Open an upstream HDF5 artifact for reading, turning every failure into an InputError."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} {p}: file not found")
    if p.stat().st_size == 0:
        raise InputError(f"{what} {p}: empty file")
    try:
        f = h5py.File(p, "r")
    except OSError:
        raise InputError(f"{what} {p}: not a readable HDF5 file (corrupt or truncated)") from None
    if "input_hash" not in f.attrs:
        f.close()
        raise InputError(f"{what} {p}: no input_hash attribute, not a granconv artifact")
    return f


def case_of(f: h5py.File) -> dict:
    """The case config recorded in an artifact."""
    raw = f.attrs.get("case_json")
    if raw is None:
        raise InputError(f"{f.filename}: no case_json attribute")
    return json.loads(raw)
