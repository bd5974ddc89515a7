"""One lifecycle for every stage of the chain (dem, cg, solve, stability, fit, compare, report).

The idea of MDAnalysis's `AnalysisBase`: a stage says what determines its output and how to
compute it; `Stage.run()` owns the flow, the same for every stage:

1. `declare()` → `Inputs`: the validated case, the upstream artifacts the stage reads
   (role → path) and its settings (everything else that changes the output). Bad input
   raises InputError here, before anything is computed or written.
2. `input_hash()`: SHA-256 of (stage name, stage version, case config, the upstream
   artifacts' own input hashes, settings). Callable without running: the sweep asks it.
3. skip: when the record (the first of `outputs()`) carries this input hash and every
   declared output exists, nothing runs (unless `force`).
4. `_prepare()`, then `_compute()`: the work; nothing is written yet.
5. `_write(result, out)`: every output goes to a temporary file through `out` (a `Writer`);
   HDF5 and JSON outputs get the provenance record (`granconv.artifacts.provenance`).
6. commit: temporaries fsynced; existing outputs made from other inputs are set aside
   (NAME.superseded-<hash8>.EXT) only now that the new result is known good; then renamed,
   the record last, so a record on disk means every output beside it is complete.
7. `_conclude(result)`: the summary line, clean-up of scratch files.

A stage with no outputs (e.g. `granconv stability` without --out) only computes and concludes.
"""
from __future__ import annotations

import contextlib
import errno
import filecmp
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ClassVar, Iterator

import h5py

from granconv.artifacts import (AtomicBatch, atomic_paths, file_hash, json_text, provenance, set_aside,
                                stored_hash, write_h5_record)
from granconv.errors import InputError


@dataclass
class Inputs:
    """What determines a stage's output (all of it goes into the input hash and the provenance record)."""
    case: dict | None = None                               # validated case (its config is recorded)
    upstream: dict[str, Path] = field(default_factory=dict)  # role → artifact (or plain file) the stage reads
    settings: dict = field(default_factory=dict)           # options, algorithm choices (JSON-able)


@dataclass
class StageRun:
    """What `Stage.run()` returns: the hash, the outputs, whether it was skipped, the computed result."""
    stage: str
    input_hash: str
    outputs: list[Path]
    skipped: bool
    result: Any = None

    @property
    def record(self) -> Path | None:
        return self.outputs[0] if self.outputs else None


def _same_path(a: Path, b: Path) -> bool:
    return os.path.abspath(a) == os.path.abspath(b)


class Writer:
    """Where `Stage._write` puts its outputs: temporary files committed by the lifecycle."""

    def __init__(self, batch: AtomicBatch, record: dict):
        self.batch, self.record = batch, record

    def file(self, path) -> Path:
        """A temporary path for `path`, for writers of other libraries (savefig, shutil.copyfile)."""
        return self.batch.path(path)

    @contextlib.contextmanager
    def h5(self, path, attrs: dict | None = None) -> Iterator[h5py.File]:
        """A new HDF5 output with the provenance record (and `attrs`) on its root."""
        with h5py.File(self.file(path), "w") as f:
            write_h5_record(f, self.record, attrs)
            yield f

    def json(self, path, obj: dict) -> None:
        """A JSON output: `obj` with the provenance record as top-level keys."""
        self.file(path).write_text(json_text({**obj, **self.record}))

    def text(self, path, text: str) -> None:
        self.file(path).write_text(text)

    def bytes(self, path, data: bytes) -> None:
        self.file(path).write_bytes(data)


class Stage:
    """Base class of every stage; subclasses set `name`, `version` and implement the hooks below."""

    name: ClassVar[str] = ""
    version: ClassVar[str | int] = 1  # bump when the output for the same inputs changes

    def __init__(self, *, log: Callable[[str], None] | None = None):
        self._emit = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.progress: bool | None = None  # None/True: a bar on a terminal, plain lines in a log; False: nothing
        self._inputs: Inputs | None = None
        self._hash: str | None = None
        self._resources: contextlib.ExitStack | None = None

    # ---- what a stage declares -------------------------------------------------------
    def outputs(self) -> list[Path]:
        """The artifacts this stage writes; the first is the record that carries the provenance."""
        return []

    def declare(self) -> Inputs:
        raise NotImplementedError

    def _prepare(self) -> None:
        """Work needed before computing but not for the hash (e.g. checking an executable)."""

    def _compute(self) -> Any:
        raise NotImplementedError

    def _write(self, result, out: Writer) -> None:
        raise NotImplementedError(f"stage {self.name} declares outputs but does not write them")

    def _conclude(self, result) -> None:
        """After the outputs are committed: summary, clean-up."""

    # ---- helpers for stages ----------------------------------------------------------
    def log(self, msg: str) -> None:
        self._emit(f"granconv {self.name}: {msg}")

    def hold(self, context_manager):
        """Enter a context (an open file) that stays open until this run (or hash query) ends."""
        if self._resources is None:
            raise RuntimeError("Stage.hold outside run()/input_hash()")
        return self._resources.enter_context(context_manager)

    def progress_bar(self, **kw):
        """Progress on stderr as run(progress=...) asks: a tqdm bar on a terminal, plain periodic
        lines in a log, nothing with progress=False (granconv.progress)."""
        from granconv.progress import progress_bar

        cols = shutil.get_terminal_size((80, 24)).columns or 80  # a pty without a size reports 0
        kw.setdefault("ncols", min(cols, 100))
        kw.setdefault("leave", False)
        return progress_bar(enabled=self.progress, file=sys.stderr, **kw)

    # ---- the lifecycle -----------------------------------------------------------------
    @contextlib.contextmanager
    def _session(self) -> Iterator[None]:
        if self._resources is not None:
            yield
            return
        with contextlib.ExitStack() as stack:
            self._resources = stack
            try:
                yield
            finally:
                self._resources = None
                self._inputs = None
                self._hash = None

    def inputs(self) -> Inputs:
        if self._inputs is None:
            self._inputs = self.declare()
        return self._inputs

    def upstream_hashes(self) -> dict[str, str]:
        """role → the upstream artifact's recorded input hash ("sha256:<content>" for a plain file)."""
        hashes = {}
        for role, path in self.inputs().upstream.items():
            h = stored_hash(path)
            if h is None:
                if not Path(path).is_file():
                    raise InputError(f"{role} {path}: file not found")
                h = f"sha256:{file_hash(path)}"
            hashes[role] = h
        return hashes

    def _case_config(self) -> dict | None:
        from granconv.case import case_config

        case = self.inputs().case
        return None if case is None else case_config(case)

    def input_hash(self) -> str:
        """The input hash the outputs would carry, computed without running the stage."""
        from granconv.artifacts import config_hash

        with self._session():
            if self._hash is None:
                self._hash = config_hash({"stage": self.name, "version": str(self.version),
                                          "case": self._case_config(), "upstream": self.upstream_hashes(),
                                          "settings": self.inputs().settings})
            return self._hash

    def record(self, input_hash: str) -> dict:
        """The provenance record written into every HDF5 and JSON output of this run."""
        return provenance(stage=self.name, input_hash=input_hash, case=self._case_config(),
                          stage_version=self.version, upstream=self.upstream_hashes(),
                          settings=self.inputs().settings)

    def up_to_date(self, input_hash: str | None = None) -> bool:
        outs = [Path(p) for p in self.outputs()]
        if not outs:
            return False
        h = input_hash or self.input_hash()
        return stored_hash(outs[0]) == h and all(p.exists() for p in outs)

    def run(self, *, force: bool = False, progress: bool | None = None) -> StageRun:
        """Hash, skip if up to date, compute, write atomically with provenance, conclude."""
        self.progress = progress
        try:
            return self._run(force)
        except OSError as e:
            if e.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            where = self.outputs()[0] if self.outputs() else self.name
            raise InputError(f"{where}: no space left on device; no output was written") from None

    def _run(self, force: bool) -> StageRun:
        with self._session():
            h = self.input_hash()
            outs = [Path(p) for p in self.outputs()]
            if outs and not force and self.up_to_date(h):
                self.log(f"{outs[0]} is up to date (input hash {h[:12]}); skipped")
                return StageRun(self.name, h, outs, skipped=True)
            self._prepare()
            result = self._compute()
            if outs:
                self._commit(result, h, outs)
            self._conclude(result)
            return StageRun(self.name, h, outs, skipped=False, result=result)

    def _commit(self, result, input_hash: str, outs: list[Path]) -> None:
        for p in outs:  # temporaries of a killed earlier run of this stage (never read by anyone)
            for part in p.parent.glob(f".{p.name}.*.part"):
                part.unlink(missing_ok=True)
        with atomic_paths() as batch:
            self._write(result, Writer(batch, self.record(input_hash)))
            written = batch.destinations
            missing = [p for p in outs if not any(_same_path(p, d) for d in written)]
            if missing:
                raise RuntimeError(f"stage {self.name} did not write its declared outputs {missing}")
            record = next(d for d in written if _same_path(d, outs[0]))
            batch.commit(before_rename=lambda dests: self._set_aside_old(dests, record, batch), last=record)

    def _set_aside_old(self, dests: list[Path], record: Path, batch: AtomicBatch) -> None:
        """Existing outputs made from other inputs move aside (named by the old record's hash);
        a secondary output identical to its replacement is simply replaced."""
        old = stored_hash(record)
        for d in dests:
            if not d.exists():
                continue
            if not _same_path(d, record) and filecmp.cmp(d, batch.temporary(d), shallow=False):
                continue
            set_aside(d, log=self._emit, old_hash=old)
