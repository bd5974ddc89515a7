"""The low-level artifact layer: hashes, the provenance record, the one atomic writer, set-aside.

Every artifact (HDF5 root attributes, or top-level keys of a JSON object) carries the same
provenance record (`PROVENANCE_KEYS`): `stage`, `stage_version`, `input_hash` (hash of
everything that determined it), `code_version`, `case_json`, `case_hash`, `upstream_json`
(the input hashes of the artifacts it was made from) and `settings_json`. The stage
lifecycle (`granconv.stage`) decides from the record whether an output is up to date; an
output made from other inputs is never silently overwritten: it is moved to
`NAME.superseded-<hash8>.EXT` and the move is reported.

All writes go through `atomic_paths` (one writer): temporary files beside their
destinations, fsynced, renamed in order, the directory fsynced; on any exception the
temporaries are removed and the destinations are untouched.
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Callable, Iterator

import h5py

from granconv.errors import InputError

PROVENANCE_KEYS = ("stage", "stage_version", "input_hash", "code_version", "case_json", "case_hash",
                   "upstream_json", "settings_json")


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_current_umask()  # what open() would give a new file (mkstemp makes it 0600)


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


def provenance(*, stage: str, input_hash: str, case: dict | None = None, stage_version="",
               upstream: dict | None = None, settings: dict | None = None) -> dict:
    """The provenance record of an artifact: string values, identical in HDF5 attributes and JSON keys.

    `case` is the case config without its derived part (`granconv.case.case_config`).
    """
    from granconv import code_version

    rec = {"stage": stage, "stage_version": str(stage_version), "input_hash": input_hash,
           "code_version": code_version(), "upstream_json": canonical_json(upstream or {}),
           "settings_json": canonical_json(settings or {})}
    if case is not None:
        rec["case_json"] = canonical_json(case)
        rec["case_hash"] = config_hash(case)
    return rec


def _text(v):
    return v.decode() if isinstance(v, bytes) else v


def read_record(path: str | os.PathLike) -> dict | None:
    """The provenance record of an HDF5 or JSON artifact, or None if absent, unreadable or not an artifact."""
    p = Path(path)
    if not p.is_file() or p.stat().st_size == 0:
        return None
    try:
        if p.suffix == ".json":
            obj = json.loads(p.read_text())
            attrs = obj if isinstance(obj, dict) else {}
        else:
            with h5py.File(p, "r") as f:
                attrs = {k: _text(f.attrs[k]) for k in PROVENANCE_KEYS if k in f.attrs}
    except (OSError, ValueError):
        return None
    rec = {k: attrs[k] for k in PROVENANCE_KEYS if k in attrs}
    return rec if isinstance(rec.get("input_hash"), str) else None


def artifact_kind(path: str | os.PathLike) -> dict | None:
    """`stage` and `model` an HDF5 or JSON artifact records (either may be None), or None when the
    file carries no provenance record (absent, unreadable, a plain file)."""
    p = Path(path)
    if read_record(p) is None:
        return None
    try:
        if p.suffix == ".json":
            obj = json.loads(p.read_text())
        else:
            with h5py.File(p, "r") as f:
                obj = {k: _text(f.attrs[k]) for k in ("stage", "model") if k in f.attrs}
    except (OSError, ValueError):
        return None
    return {k: (str(obj[k]) if obj.get(k) not in (None, "") else None) for k in ("stage", "model")}


def check_kind(path: str | os.PathLike, what: str, stages: tuple[str, ...], model: str | None = None) -> None:
    """InputError (one line) when the artifact at `path` was made by another stage than `stages`,
    or for another model than `model`; a file without a provenance record is left to its reader."""
    kind = artifact_kind(path)
    if kind is None:
        return
    allowed = " or ".join(stages)
    if kind["stage"] is not None and kind["stage"] not in stages:
        raise InputError(f"{what} {path}: made by the {kind['stage']} stage, not by {allowed}; allowed: "
                         f"the output of {allowed}{f' for model {model}' if model else ''}")
    if model is not None and kind["model"] is not None and kind["model"] != model:
        raise InputError(f"{what} {path}: made for model {kind['model']}, not model {model}; allowed: "
                         f"the output of {allowed} for model {model}")


def stored_hash(path: str | os.PathLike) -> str | None:
    """The `input_hash` of an HDF5 or JSON artifact, or None if absent/unreadable."""
    rec = read_record(path)
    return rec["input_hash"] if rec else None


def up_to_date(path: str | os.PathLike, input_hash: str) -> bool:
    """True when `path` exists and was made from exactly these inputs: the stage may be skipped."""
    return stored_hash(path) == input_hash


def _say(msg: str) -> None:
    print(msg, file=sys.stderr)


def set_aside(path: str | os.PathLike, log=None, old_hash: str | None = None,
              why: str = "was made from other inputs") -> Path | None:
    """Move an existing artifact out of the way (never delete it): made from other inputs, or `why`."""
    p = Path(path)
    if not p.exists():
        return None
    old = old_hash or stored_hash(p) or "unknown0"
    dest = p.with_name(f"{p.stem}.superseded-{old[:8]}{p.suffix}")
    n = 1
    while dest.exists():
        dest = p.with_name(f"{p.stem}.superseded-{old[:8]}-{n}{p.suffix}")
        n += 1
    os.replace(p, dest)
    (log or _say)(f"granconv: {p} {why}; kept as {dest.name}")
    return dest


def _check_writable_dir(d: Path) -> None:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"output directory {d}: cannot create ({e.strerror})") from None
    if not os.access(d, os.W_OK):
        raise InputError(f"output directory {d}: not writable ({why_not_writable(d)}); nothing was written")


def why_not_writable(d: Path) -> str:
    try:
        if os.statvfs(d).f_flag & os.ST_RDONLY:
            return "read-only file system"
    except OSError:
        pass
    return "permission denied"


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class AtomicBatch:
    """Temporary files beside their destinations, made visible together by `commit` (in the order asked)."""

    def __init__(self):
        self.pending: list[tuple[Path, Path]] = []  # (temporary, destination)

    def path(self, dest: str | os.PathLike) -> Path:
        """A fresh temporary path beside `dest` (a dot-file ending .part, never read by anyone)."""
        dest = Path(dest)
        if any(d == dest for _, d in self.pending):
            raise ValueError(f"{dest} is written twice in one batch")
        _check_writable_dir(dest.parent)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".part", dir=dest.parent)
        os.close(fd)
        self.pending.append((Path(tmp), dest))
        return Path(tmp)

    @property
    def destinations(self) -> list[Path]:
        return [d for _, d in self.pending]

    def temporary(self, dest: Path) -> Path:
        return next(t for t, d in self.pending if d == dest)

    def commit(self, before_rename: Callable[[list[Path]], None] | None = None, last: Path | None = None) -> None:
        """fsync every temporary, call `before_rename(destinations)`, rename them (`last` last)."""
        for tmp, _ in self.pending:
            _fsync_file(tmp)
            os.chmod(tmp, FILE_MODE)
        if before_rename is not None:
            before_rename(self.destinations)
        order = sorted(self.pending, key=lambda td: td[1] == last)
        for tmp, dest in order:
            os.replace(tmp, dest)
        for d in {dest.parent for _, dest in order}:
            _fsync_dir(d)
        self.pending = []

    def discard(self) -> None:
        for tmp, _ in self.pending:
            tmp.unlink(missing_ok=True)
        self.pending = []


@contextlib.contextmanager
def atomic_paths() -> Iterator[AtomicBatch]:
    """The one atomic writer. Write each output to `batch.path(dest)`; on success all are committed.

    The caller may commit earlier (`batch.commit(before_rename=..., last=...)`); on any exception
    the temporaries are removed and no destination is touched, so a later stage can never
    read a half-written artifact. A full disk is an InputError saying nothing was written.
    """
    batch = AtomicBatch()
    try:
        yield batch
        batch.commit()
    except OSError as e:
        dests = ", ".join(str(d) for d in batch.destinations) or "output"
        batch.discard()
        if e.errno == errno.ENOSPC:
            raise InputError(f"{dests}: no space left on device; nothing was written") from None
        raise
    except BaseException:
        batch.discard()
        raise


def remove_stale_temporaries(dest: str | os.PathLike) -> None:
    """Delete the temporaries a killed writer of `dest` left beside it (`.NAME.*.part`, never read by
    anyone). Only for a writer that owns `dest` (a stage before its commit, a sweep under its lock)."""
    d = Path(dest)
    for part in d.parent.glob(f".{d.name}.*.part"):
        part.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is fsynced and renamed onto `path`."""
    with atomic_paths() as batch:
        yield batch.path(path)


def write_h5_record(f: h5py.File, record: dict, extra_attrs: dict | None = None) -> None:
    """Put the provenance record (and any extra attributes) on an open HDF5 file's root."""
    for k, v in record.items():
        f.attrs[k] = v
    for k, v in (extra_attrs or {}).items():
        f.attrs[k] = v


@contextlib.contextmanager
def atomic_h5(path: str | os.PathLike, *, input_hash: str, case: dict | None = None,
              stage: str = "", extra_attrs: dict | None = None) -> Iterator[h5py.File]:
    """A new HDF5 artifact written atomically with its provenance record (for artifacts made
    outside a stage, e.g. synthetic test data; stages write through `granconv.stage`)."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            write_h5_record(f, provenance(stage=stage, input_hash=input_hash, case=case), extra_attrs)
            yield f


def json_text(obj) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n"


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json_text(obj))


def append_text(path: str | os.PathLike, text: str) -> None:
    """Append to a log (never erase earlier attempts' records), fsynced."""
    p = Path(path)
    _check_writable_dir(p.parent)
    with open(p, "a") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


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
