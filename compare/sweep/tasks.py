"""What one Dask task does: run one stage of one case as a `granconv` subprocess.

Worker-side and self-contained (workers import only this module). A task

1. refuses to start if an upstream stage did not succeed (status "blocked");
2. kills leftovers of an earlier, killed sweep still running this very stage
   (processes whose environment holds exactly this stage's marker; never by path prefix);
3. checks its inputs are complete artifacts (never reads a partial file);
4. skips the stage when the runner's ledger says its outputs were made from
   exactly these inputs ("up-to-date"); otherwise runs `granconv STAGE ...` with
   stdout/stderr appended to CASE_DIR/logs/<stage>.log — the stage itself also
   skips up-to-date work and writes its artifact atomically;
5. classifies the exit: 0 → "done" (outputs verified, ledger written
   atomically), 2 with "not available in this build" → "unavailable", 2/3 →
   "failed" with the stage's one-line reason; anything else (a crash, a signal)
   raises `StageCrash` so that Dask retries it.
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
    "compare": (["compare", "{dir}"], ["case.toml", "fields.h5", "solution_A.h5", "solution_B.h5"],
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


def digest(path: Path) -> str | None:
    """Identity of a complete artifact: its input_hash for HDF5, a content hash otherwise; None if unusable."""
    from granconv.artifacts import file_hash, stored_hash

    if not path.is_file() or path.stat().st_size == 0:
        return None
    if path.suffix == ".h5":
        h = stored_hash(path)
        return f"h5:{h}" if h else None
    if path.suffix == ".json":
        try:
            json.loads(path.read_text())
        except (OSError, ValueError):
            return None
    return f"sha:{file_hash(path)}"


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


def code_fingerprint() -> str:
    """Size and mtime of every source file that runs a stage: edited code (committed or not)
    makes the runner hand the stage back to the stage's own up-to-date check."""
    from granconv.artifacts import config_hash

    if os.environ.get(CLI_ENV):  # another program runs the stages: its own files are the code
        files = [Path(x) for x in cli_command() if os.path.isfile(x) and not os.access(x, os.X_OK)]
    else:
        from granconv import code_version

        root = Path(__file__).resolve().parents[2]
        files = [p for pkg in ("granconv", "dem_cases", "coarse_grain", "continuum", "compare")
                 for p in sorted((root / pkg).rglob("*")) if p.suffix in (".py", ".in", ".tmpl", ".txt")
                 or p.parent.name == "templates"]
        files.append(Path(code_version()))
    sig = []
    for p in files:
        try:
            st = p.stat()
            sig.append((str(p), st.st_size, st.st_mtime_ns))
        except OSError:
            sig.append(str(p))
    return config_hash(sig)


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


def run_stage(spec: dict, *upstream: dict) -> dict:
    """Run one stage of one case (a Dask task); returns a status dict (see module doc)."""
    from granconv.artifacts import config_hash

    case, stage = spec["case"], spec["stage"]
    cdir = Path(spec["case_dir"])
    res = {"case": case, "stage": stage, "status": "", "reason": "", "seconds": 0.0,
           "host": socket.gethostname()}
    bad = [u for u in upstream if u.get("status") not in OK]
    if bad:
        u = bad[0]
        res.update(status="blocked", reason=f"needs {u['stage']} ({u['status']})")
        return res
    argv_t, inputs, outputs = STAGES[stage] if stage in STAGES else (spec["argv"], spec["inputs"], spec["outputs"])
    argv = [a.replace("{dir}", str(cdir)) for a in spec.get("argv", argv_t)]
    inputs, outputs = spec.get("inputs", inputs), spec.get("outputs", outputs)
    meta = cdir / ".sweep"
    logs = cdir / "logs"
    meta.mkdir(parents=True, exist_ok=True)
    logs.mkdir(parents=True, exist_ok=True)
    marker = f"{cdir}::{stage}"
    kill_stale(marker)

    digests = {}
    for name in inputs:
        d = digest(cdir / name)
        if d is None:
            res.update(status="failed", reason=f"input {name} missing or incomplete")
            return res
        digests[name] = d
    key = config_hash(stage, argv_t, digests, spec.get("options", {}), code_fingerprint())
    ledger = meta / f"{stage}.json"
    try:
        led = json.loads(ledger.read_text()) if ledger.is_file() else None
    except (OSError, ValueError):
        led = None
    if led and led.get("key") == key and all(digest(cdir / o) == led["outputs"].get(o) for o in outputs):
        res.update(status="up-to-date")
        return res
    before = {o: digest(cdir / o) for o in outputs}
    ledger.unlink(missing_ok=True)
    for o in outputs:  # temp files left by a killed writer (never read by anyone)
        for part in (cdir / o).parent.glob(f".{Path(o).name}.*.part"):
            part.unlink(missing_ok=True)

    missing = _missing_module(argv[0])
    if missing:
        res.update(status="unavailable",
                   reason=f"granconv: error: stage {argv[0]!r} {UNAVAILABLE_MARK} (no module {missing})")
        return res
    cmd = cli_command() + argv + list(spec.get("extra_args", []))
    if shutil.which("setpriv"):  # the stage dies with its worker instead of running on orphaned
        cmd = ["setpriv", "--pdeathsig", "KILL", "--"] + cmd
    env = dict(os.environ)
    env.update(spec.get("env", {}))
    env[MARKER_ENV] = marker
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env.setdefault(var, str(spec.get("threads", 1)))
    _write_json_atomic(meta / f"{stage}.started", {"time": time.time(), "host": res["host"], "pid": os.getpid()})
    t0 = time.time()
    log_path = logs / f"{stage}.log"
    console = logs / f".{stage}.console"  # live output; appended to the log when the stage ends
    stamp = time.strftime('%Y-%m-%d %H:%M:%S')
    with open(console, "wb") as out:
        proc = subprocess.run(cmd, cwd=cdir, env=env, stdout=out, stderr=subprocess.STDOUT,
                              stdin=subprocess.DEVNULL)
    body = console.read_bytes().decode(errors="replace")
    res["seconds"] = round(time.time() - t0, 3)
    with open(log_path, "a") as log:  # the stage may write its own log there too: append, never clobber
        log.write(f"=== granconv sweep, {stamp}, {res['host']}: $ {shlex.join(cmd)}\n{body}"
                  f"{'' if body.endswith(chr(10)) or not body else chr(10)}"
                  f"=== exit {proc.returncode} after {res['seconds']:.1f} s\n")
    console.unlink(missing_ok=True)
    (meta / f"{stage}.started").unlink(missing_ok=True)
    rc = proc.returncode
    if rc == 0:
        outs = {}
        for o in outputs:
            d = digest(cdir / o)
            if d is None:
                res.update(status="failed", reason=f"exit 0 but {o} missing or incomplete")
                return res
            outs[o] = d
        _write_json_atomic(ledger, {"key": key, "outputs": outs, "argv": argv, "seconds": res["seconds"]})
        res["status"] = "up-to-date" if outs == before else "done"  # the stage found its output current
        return res
    if rc == 2 and UNAVAILABLE_MARK in body:
        res.update(status="unavailable", reason=_reason(body))
        return res
    if rc in (2, 3):
        res.update(status="failed", reason=_reason(body))
        return res
    why = f"killed by signal {-rc}" if rc < 0 else f"exit {rc}"
    raise StageCrash(case, stage, f"{why}: {_reason(body)} (see {log_path})")
