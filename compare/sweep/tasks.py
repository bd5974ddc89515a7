"""What one Dask task does: run one stage of one case as a `granconv` subprocess.

Worker-side and self-contained (workers import only this module). A task

1. refuses to start if an upstream stage did not succeed (status "blocked");
2. kills leftovers of an earlier, killed sweep still running this very stage
   (processes whose environment holds exactly this stage's marker; never by path prefix);
3. checks its inputs are complete artifacts (never reads a partial file);
4. asks the stage for the input hash its output would carry — in-process through the stage
   API (`granconv.stage.Stage.input_hash`), or `STAGE ... --input-hash` when another program
   runs the stages — and skips it when up to date by the stage's own rule (the record carries
   this hash and every output exists: "up-to-date"); there is no second ledger. Otherwise it
   runs `granconv STAGE ...` with stdout/stderr appended to CASE_DIR/logs/<stage>.log;
5. classifies the exit: 0 → "done" (the record checked to carry the hash), 2 with "not
   available in this build" → "unavailable", 2/3 → "failed" with the stage's one-line reason;
   anything else (a crash, a signal) raises `StageCrash` so that Dask retries it.
"""
from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

OK = ("done", "up-to-date")
UNAVAILABLE_MARK = "is not available in this build"
MARKER_ENV = "GRANCONV_SWEEP_STAGE"   # CASE_DIR::STAGE of the task that started the process
SWEEP_DIR_ENV = "GRANCONV_SWEEP_DIR"  # the sweep directory (resolved) the process works for
SWEEP_RUN_ENV = "GRANCONV_SWEEP_RUN"  # the id of the sweep run that started it
CLI_ENV = "GRANCONV_SWEEP_CLI"  # command that runs a stage (default: this Python's `-m granconv.cli`)


class StageCrash(RuntimeError):
    """A stage died abnormally (signal, traceback): Dask may retry it."""

    def __init__(self, case: str, stage: str, msg: str):
        super().__init__(f"{stage}: {msg}")
        self.case, self.stage, self.msg = case, stage, msg

    def __reduce__(self):
        return (StageCrash, (self.case, self.stage, self.msg))


# stage → (argv after `granconv`, input files, output files); paths relative to CASE_DIR,
# "{dir}" is the absolute case directory
STAGES = {
    "dem": (["dem", "case.toml", "--out", "{dir}"], ["case.toml"], ["particles.h5"]),
    "cg": (["cg", "particles.h5", "--out", "fields.h5"], ["particles.h5"], ["fields.h5"]),
    "solve_A": (["solve", "A", "case.toml", "--out", "{dir}"], ["case.toml"], ["solution_A.h5"]),
    "solve_B": (["solve", "B", "case.toml", "--out", "{dir}"], ["case.toml"], ["solution_B.h5"]),
    "solve_C": (["solve", "C", "case.toml", "--out", "{dir}"], ["case.toml"], ["solution_C.h5"]),
    "stability_A": (["stability", "A", "case.toml", "--out", "{dir}"], ["case.toml"], ["stability_A.h5"]),
    "fit_A": (["fit", "A", "fields.h5", "--case", "case.toml", "--out", "fit_A.json"],
              ["case.toml", "fields.h5"], ["fit_A.json"]),
    "fit_B": (["fit", "B", "fields.h5", "--case", "case.toml", "--out", "fit_B.json"],
              ["case.toml", "fields.h5"], ["fit_B.json"]),
    "compare": (["compare", "{dir}"], ["case.toml", "fields.h5"],  # + the solutions the sweep makes (engine)
                ["compare.json", "compare.csv"]),
}
# upstream stages whose outputs a stage reads (only those selected in the sweep count)
# (the solves read the fits: models are solved at the fitted parameters unless the sweep says solve_at = "case")
DEPENDS = {"dem": (), "cg": ("dem",), "fit_A": ("cg",), "fit_B": ("cg",), "solve_A": ("fit_A",),
           "solve_B": ("fit_B",), "solve_C": (), "stability_A": (),  # model C: nothing fitted, solved at the grains
           "compare": ("cg", "solve_A", "solve_B", "solve_C", "fit_A", "fit_B")}


def cli_command() -> list[str]:
    env = os.environ.get(CLI_ENV)
    return shlex.split(env) if env else [sys.executable, "-m", "granconv.cli"]


def complete(path: Path) -> bool:
    """A complete artifact: an HDF5 file with its provenance, a parseable JSON file, any other non-empty file."""
    from granconv.artifacts import stored_hash

    if not path.is_file() or path.stat().st_size == 0:
        return False
    if path.suffix == ".h5":
        return stored_hash(path) is not None
    if path.suffix == ".json":
        try:
            json.loads(path.read_text())
        except (OSError, ValueError):
            return False
    return True


def _environ(pid: int) -> dict:
    """The environment a process was started with ({} if it is gone or not ours to read)."""
    try:
        raw = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return {}
    return dict(kv.split(b"=", 1) for kv in raw.split(b"\0") if b"=" in kv)


def _matches(env: dict, match: dict, unless: dict) -> bool:
    return all(env.get(k.encode()) == v.encode() for k, v in match.items()) and \
        not any(env.get(k.encode()) == v.encode() for k, v in unless.items())


def leftover_pids(match: dict, unless: dict | None = None) -> list[int]:
    """PIDs on this host whose environment holds every `match` variable with exactly that value
    (never a prefix: a sweep in OUT/inner is not a leftover of a sweep in OUT), except those
    holding an `unless` value (e.g. the current run's id)."""
    me, out = os.getpid(), []
    for d in Path("/proc").glob("[0-9]*") if Path("/proc").is_dir() else ():
        try:
            pid = int(d.name)
        except ValueError:
            continue
        if pid != me and _matches(_environ(pid), match, unless or {}):
            out.append(pid)
    return out


def _kill_exact(pid: int, match: dict, unless: dict) -> bool:
    """SIGKILL pid if it still is the process that matched: a pidfd pins the process, its environment
    is read again through it, so a reused pid is never hit."""
    try:
        fd = os.pidfd_open(pid)
    except OSError:
        return False
    try:
        if not _matches(_environ(pid), match, unless):
            return False
        signal.pidfd_send_signal(fd, signal.SIGKILL)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


def kill_leftovers(match: dict, unless: dict | None = None, log=None) -> list[int]:
    """Kill the processes `leftover_pids(match, unless)` finds: leftovers of a killed run."""
    pids = [p for p in leftover_pids(match, unless) if _kill_exact(p, match, unless or {})]
    if pids and log:
        log(f"killed leftover processes of an interrupted run: {pids}")
    return pids


def kill_stale(marker: str, log=None) -> list[int]:
    """Kill the processes tagged with exactly this stage's marker (CASE_DIR::STAGE): a killed run's."""
    return kill_leftovers({MARKER_ENV: marker}, log=log)


def _missing_module(cli_stage: str) -> str | None:
    """The stage's CLI module when it is not importable in this build (default CLI only)."""
    if os.environ.get(CLI_ENV):
        return None  # another command runs the stages; it reports availability itself
    import importlib.util

    from granconv.cli import SUBCOMMANDS

    mod = dict((n, m) for n, m, _ in SUBCOMMANDS).get(cli_stage)
    try:
        return None if mod is None or importlib.util.find_spec(mod) is not None else mod
    except ModuleNotFoundError:
        return mod


def _write_json_atomic(path: Path, obj) -> None:
    from granconv.artifacts import write_json_atomic

    write_json_atomic(path, obj)


def _reason(text: str) -> str:
    lines = [ln.strip() for ln in text.replace("\r", "\n").splitlines() if ln.strip()]
    for ln in reversed(lines):
        if ln.startswith("granconv:"):
            return ln
    return lines[-1] if lines else "(no output)"


class Query:
    """The stage a task runs, asked for its would-be input hash without running it."""

    def __init__(self, argv: list[str], cdir: Path, outputs: list[str], env: dict):
        self.argv, self.cdir, self.env = argv, cdir, env
        self.outputs = [cdir / o for o in outputs]  # the record first (a foreign program's rule)
        self.stage = None

    def _in_process(self):
        """The stage built from the argv by its own CLI module (None: not a stage of this build)."""
        import argparse
        import contextlib
        import importlib

        from granconv.cli import SUBCOMMANDS

        module = dict((n, m) for n, m, _ in SUBCOMMANDS).get(self.argv[0])
        mod = importlib.import_module(module) if module else None
        if mod is None or not hasattr(mod, "stage_from_args"):
            return None
        parser = argparse.ArgumentParser(prog=f"granconv {self.argv[0]}", add_help=False)
        mod.add_arguments(parser)
        try:
            args = parser.parse_args(self.argv[1:])
        except SystemExit:  # the stage itself reports bad arguments when it runs
            return None
        with contextlib.chdir(self.cdir):
            stage = mod.stage_from_args(args)
            self.outputs = [self.cdir / o for o in stage.outputs()]
        return stage

    def input_hash(self) -> str | None:
        """The hash, or None when it cannot be asked; InputError when the stage refuses its inputs."""
        import contextlib

        if os.environ.get(CLI_ENV):
            return self._foreign_hash()
        self.stage = self._in_process()
        if self.stage is None:
            return None
        with contextlib.chdir(self.cdir):
            return self.stage.input_hash()

    def _foreign_hash(self) -> str | None:
        from granconv.errors import InputError

        cmd = cli_command() + self.argv + ["--input-hash"]
        p = subprocess.run(cmd, cwd=self.cdir, env=self.env, capture_output=True, text=True,
                           stdin=subprocess.DEVNULL)
        lines = p.stdout.split()
        if p.returncode == 2:
            raise InputError(_reason(p.stderr).removeprefix("granconv: error: "))
        return lines[-1] if p.returncode == 0 and lines else None

    def up_to_date(self, h: str) -> bool:
        """The stage's own rule: its record carries this hash and every declared output exists."""
        from granconv.artifacts import stored_hash

        return stored_hash(self.outputs[0]) == h and all(o.exists() for o in self.outputs)


def _stage_env(spec: dict, marker: str) -> dict:
    env = dict(os.environ)
    env.update(spec.get("env", {}))
    env[MARKER_ENV] = marker
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env.setdefault(var, str(spec.get("threads", 1)))
    return env


def _launch(cmd: list[str], cdir: Path, env: dict, stage: str, host: str) -> tuple[int, str, float, Path]:
    """Run the stage's command; its output appended to CASE_DIR/logs/<stage>.log. (exit, output, seconds, log)."""
    logs = cdir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    if shutil.which("setpriv"):  # the stage dies with its worker instead of running on orphaned
        cmd = ["setpriv", "--pdeathsig", "KILL", "--"] + cmd
    t0 = time.time()
    log_path = logs / f"{stage}.log"
    console = logs / f".{stage}.console"  # live output; appended to the log when the stage ends
    stamp = time.strftime('%Y-%m-%d %H:%M:%S')
    with open(console, "wb") as out:
        proc = subprocess.run(cmd, cwd=cdir, env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    body = console.read_bytes().decode(errors="replace")
    seconds = round(time.time() - t0, 3)
    with open(log_path, "a") as log:  # the stage may write its own log there too: append, never clobber
        log.write(f"=== granconv sweep, {stamp}, {host}: $ {shlex.join(cmd)}\n{body}"
                  f"{'' if body.endswith(chr(10)) or not body else chr(10)}"
                  f"=== exit {proc.returncode} after {seconds:.1f} s\n")
    console.unlink(missing_ok=True)
    return proc.returncode, body, seconds, log_path


def _hash_mismatch(query: Query, got, declared: str) -> str:
    """Why an output carries another hash than the worker declared. The worker computes the hash with
    the code it imported when the sweep started, the stage runs the code on disk now: if a fresh
    process declares what the output carries, the code changed under the running sweep."""
    what = (f"exit 0 but {query.outputs[0].name} was not made from the inputs the stage declared (it carries "
            f"input hash {str(got)[:12]}, the stage declared {declared[:12]})")
    try:
        fresh = query._foreign_hash()
    except Exception:  # noqa: BLE001 - the diagnosis is optional; the failure stands either way
        fresh = None
    if fresh is not None and fresh == got:
        what += (f": the code on disk changed after this sweep's workers started (a fresh process declares "
                 f"{fresh[:12]}); rerun the sweep")
    return what


def _classify(res: dict, rc: int, body: str, query: Query, h: str | None, log_path: Path) -> dict:
    from granconv.artifacts import stored_hash

    if rc == 0:
        bad = next((o for o in query.outputs if not complete(o)), None)
        if bad is not None:
            return {**res, "status": "failed", "reason": f"exit 0 but {bad.name} missing or incomplete"}
        got = stored_hash(query.outputs[0])
        if h is not None and got != h:
            return {**res, "status": "failed", "reason": _hash_mismatch(query, got, h)}
        return {**res, "status": "done"}
    if rc == 2 and UNAVAILABLE_MARK in body:
        return {**res, "status": "unavailable", "reason": _reason(body)}
    if rc in (2, 3):
        return {**res, "status": "failed", "reason": _reason(body)}
    why = f"killed by signal {-rc}" if rc < 0 else f"exit {rc}"
    raise StageCrash(res["case"], res["stage"], f"{why}: {_reason(body)} (see {log_path})")


def _task_plan(spec: dict) -> tuple[list[str], list[str], list[str]]:
    """(argv, inputs, outputs) of a task: the stage table's, overridden by the spec's own."""
    stage, cdir = spec["stage"], spec["case_dir"]
    argv_t, inputs, outputs = STAGES.get(stage, (spec.get("argv"), spec.get("inputs"), spec.get("outputs")))
    argv = [a.replace("{dir}", str(cdir)) for a in spec.get("argv", argv_t)] + list(spec.get("extra_args", []))
    return argv, spec.get("inputs", inputs), spec.get("outputs", outputs)


def run_stage(spec: dict, *upstream: dict) -> dict:
    """Run one stage of one case (a Dask task); returns a status dict (see module doc)."""
    from granconv.errors import InputError

    case, stage = spec["case"], spec["stage"]
    cdir = Path(spec["case_dir"])
    res = {"case": case, "stage": stage, "status": "", "reason": "", "seconds": 0.0, "host": socket.gethostname()}
    bad = [u for u in upstream if u.get("status") not in OK]
    if bad:
        return {**res, "status": "blocked", "reason": f"needs {bad[0]['stage']} ({bad[0]['status']})"}
    argv, inputs, outputs = _task_plan(spec)
    marker = f"{cdir}::{stage}"
    kill_stale(marker)
    missing_input = next((n for n in inputs if not complete(cdir / n)), None)
    if missing_input is not None:
        return {**res, "status": "failed", "reason": f"input {missing_input} missing or incomplete"}
    missing = _missing_module(argv[0])
    if missing:
        return {**res, "status": "unavailable",
                "reason": f"granconv: error: stage {argv[0]!r} {UNAVAILABLE_MARK} (no module {missing})"}
    env = _stage_env(spec, marker)
    query = Query(argv, cdir, outputs, env)
    try:
        h = query.input_hash()
    except InputError as e:  # asked through another program's CLI, which may lack the stage
        status = "unavailable" if UNAVAILABLE_MARK in str(e) else "failed"
        return {**res, "status": status, "reason": f"granconv: error: {e}"}
    if h is not None and query.up_to_date(h):
        return {**res, "status": "up-to-date"}
    from granconv.artifacts import remove_stale_temporaries

    for o in query.outputs:  # temp files left by a killed writer
        remove_stale_temporaries(o)
    meta = cdir / ".sweep"
    meta.mkdir(parents=True, exist_ok=True)
    _write_json_atomic(meta / f"{stage}.started", {"time": time.time(), "host": res["host"], "pid": os.getpid()})
    rc, body, res["seconds"], log_path = _launch(cli_command() + argv, cdir, env, stage, res["host"])
    (meta / f"{stage}.started").unlink(missing_ok=True)
    return _classify(res, rc, body, query, h, log_path)
