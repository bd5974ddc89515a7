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

from granconv.artifacts import (AtomicBatch, artifact_kind, atomic_paths, check_kind, file_hash, json_text,
                                provenance, remove_stale_temporaries, set_aside, stored_hash, why_not_writable,
                                write_h5_record)
from granconv.errors import InputError


@dataclass
class Inputs:
    """What determines a stage's output (all of it goes into the input hash and the provenance record)."""
    case: dict | None = None                               # validated case (its config is recorded)
    upstream: dict[str, Path] = field(default_factory=dict)  # role → artifact (or plain file) the stage reads
    settings: dict = field(default_factory=dict)           # options, algorithm choices (JSON-able)
    expect: dict[str, tuple] = field(default_factory=dict)  # role → (stages, model) it must come from
                                                            # (default: by the role's name, `role_kind`)


# the stages an upstream role's artifact must come from; "solution_A" / "fit_A": also model A;
# a suffix after a dot numbers several of one role ("fields.2", "compare.case-1")
ROLE_STAGES = {"particles": ("dem",), "fields": ("cg", "seeds"), "solution": ("solve",), "fit": ("fit",),
               "compare": ("compare",), "stability": ("stability",)}


def role_kind(role: str) -> tuple[tuple[str, ...], str | None] | None:
    """(stages, model) an upstream role names by convention, or None when it names none."""
    base = role.split(".")[0]
    name, _, model = base.partition("_")
    stages = ROLE_STAGES.get(name)
    return None if stages is None else (stages, model or None)


def case_argument(case) -> dict:
    """A stage's case given as a file path or as a (raw or validated) dict → the validated case."""
    from granconv.case import case_config, load_case, validate

    if isinstance(case, (str, os.PathLike)):
        return load_case(case)
    if isinstance(case, dict):
        return validate(case_config(case), source="case")
    raise InputError(f"case = {case!r} is invalid; allowed: a case file path or a case dict")


def _blocked_parent(p: Path) -> Path | None:
    """The nearest existing ancestor of `p` when it is not a directory (then nothing can be written)."""
    a = _nearest_existing(p)
    return None if a is None or a.is_dir() else a


def _nearest_existing(p: Path) -> Path | None:
    return next((a for a in Path(os.path.abspath(p)).parents if a.exists()), None)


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
    same_kind: ClassVar[tuple[str, ...]] = ()  # further stage names whose outputs this stage may set aside
    scratch: ClassVar[str | None] = None  # a working directory beside the record (dem: "dem"), see work_dir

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

    def scratch_hash(self, d: Path) -> str | None:
        """The input hash whose work the scratch directory `d` holds (None: unknown)."""
        return None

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
        """role → the upstream artifact's recorded input hash ("sha256:<content>" for a plain file);
        an artifact made by another stage or for another model than its role names is refused."""
        hashes = {}
        inputs = self.inputs()
        for role, path in inputs.upstream.items():
            kind = inputs.expect.get(role) or role_kind(role)
            if kind is not None:
                check_kind(path, role.replace("_", " "), *kind)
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

    def work_dir(self) -> Path:
        """The scratch directory of this input hash: OUT/<scratch> when it is empty or already holds
        this hash's work, else a hidden OUT/.<scratch>.<hash12>.work that replaces it only after the
        outputs are committed (a failed run leaves the old one untouched)."""
        final = Path(self.outputs()[0]).parent / self.scratch
        h = self.input_hash()
        if not final.exists() or (final.is_dir() and not any(final.iterdir())) or self.scratch_hash(final) == h:
            return final
        return final.parent / f".{self.scratch}.{h[:12]}.work"

    def _adopt_work_dir(self) -> None:
        """Make this hash's hidden scratch directory the stage's scratch directory (after a commit)."""
        if self.scratch is None or not self.outputs():
            return
        work, final = self.work_dir(), Path(self.outputs()[0]).parent / self.scratch
        if work == final or not work.is_dir():
            return
        if final.exists():
            shutil.rmtree(final) if final.is_dir() else final.unlink()
            self.log(f"{final} (scratch of other inputs) replaced by this run's")
        os.replace(work, final)

    def check_outputs(self, outs: list[Path]) -> None:
        """InputError unless every existing output is recognisably this stage's: a directory, a file
        of another stage or, at the record's place, a file with no provenance is never set aside."""
        for i, p in enumerate(outs):
            blocked = _blocked_parent(p)
            if blocked is not None:
                raise InputError(f"{p}: {blocked} is a file, not a directory; allowed: an output path whose "
                                 "parent is a directory (nothing was changed)")
            if p.is_dir():
                raise InputError(f"{p}: is a directory, not a {self.name} output; allowed: a file path "
                                 "(nothing was changed)")
            where = _nearest_existing(p)
            if where is not None and not os.access(where, os.W_OK):
                raise InputError(f"{p}: {where} is not writable ({why_not_writable(where)}); nothing was changed")
            if not p.exists():
                continue
            kind = artifact_kind(p)
            if kind is None and (i == 0 or p.suffix in (".h5", ".json")):
                raise InputError(f"{p}: exists and is not a granconv {self.name} artifact (no provenance "
                                 "record); allowed: a new path or an earlier output of this stage (nothing was changed)")
            if kind is not None and kind["stage"] not in (None, self.name, *self.same_kind):
                raise InputError(f"{p}: exists and was made by the {kind['stage']} stage, not {self.name}; "
                                 "allowed: a new path or an earlier output of this stage (nothing was changed)")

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
                self._adopt_work_dir()
                self.log(f"{outs[0]} is up to date (input hash {h[:12]}); skipped")
                return StageRun(self.name, h, outs, skipped=True)
            self.check_outputs(outs)
            self._prepare()
            result = self._compute()
            if outs:
                self._commit(result, h, outs)
            self._conclude(result)
            return StageRun(self.name, h, outs, skipped=False, result=result)

    def _commit(self, result, input_hash: str, outs: list[Path]) -> None:
        for p in outs:  # temporaries of a killed earlier run of this stage
            remove_stale_temporaries(p)
        with atomic_paths() as batch:
            self._write(result, Writer(batch, self.record(input_hash)))
            written = batch.destinations
            missing = [p for p in outs if not any(_same_path(p, d) for d in written)]
            if missing:
                raise RuntimeError(f"stage {self.name} did not write its declared outputs {missing}")
            record = next(d for d in written if _same_path(d, outs[0]))
            self.check_outputs([record] + [d for d in written if d != record])
            batch.commit(before_rename=lambda dests: self._set_aside_old(dests, record, batch, input_hash), last=record)
        self._adopt_work_dir()

    def _set_aside_old(self, dests: list[Path], record: Path, batch: AtomicBatch, input_hash: str) -> None:
        """Existing outputs move aside (named by the old record's hash): made from other inputs, or from
        the same ones by a forced re-run (said so); a secondary output identical to its replacement is
        simply replaced."""
        old = stored_hash(record)
        same = old == input_hash
        why = "was made from the same inputs (a forced re-run)" if same else "was made from other inputs"
        for d in dests:
            if not d.exists():
                continue
            if not _same_path(d, record) and filecmp.cmp(d, batch.temporary(d), shallow=False):
                continue
            set_aside(d, log=self._emit, old_hash=old, why=why)
