"""The sweep engine: prepare the case directories, build the Dask task graph, follow it.

Every case is a chain of `compare.sweep.tasks.run_stage` tasks (dem → cg →
fit A, fit B; solve A, solve B, stability A; → compare), submitted to a Dask
cluster with their data dependencies, `retries` for crashes and resources
{"MPI": ranks} for DEM. Dask schedules; this module only prepares, submits,
records each finished task in the state file and draws the progress. The sweep
ends with `granconv report` over the cases that completed.

Cluster: a LocalCluster (processes, one thread each, scheduler on 127.0.0.1) by
default, an existing scheduler by address, or SLURM through dask-jobqueue.
"""
from __future__ import annotations

import errno
import fcntl
import importlib.util
import os
import re
import shutil
import signal
import socket
import sys
import time
from pathlib import Path

from dask.base import tokenize

from granconv.artifacts import atomic_path, file_hash, remove_stale_temporaries, set_aside
from granconv.case import case_config
from granconv.case_toml import case_toml
from granconv.errors import InputError

from compare.sweep.file import SEED_STAGE, Sweep
from compare.sweep.status import STATE, n_failed, table, write_state
from compare.sweep.tasks import (DEPENDS, OK, STAGES, SWEEP_DIR_ENV, SWEEP_RUN_ENV, StageCrash, kill_leftovers,
                                 run_stage)

DUMP_BYTES_PER_GRAIN_FRAME = 120   # `dump custom` text line: id type x y z vx vy vz radius
H5_BYTES_PER_GRAIN_FRAME = 56      # particles.h5: position + velocity float64, id
# the long chain first: DEM → CG → fits feed compare; the solves and stability stand alone
PRIORITY = {"dem": 50, "cg": 40, "seeds": 35, "fit": 30, "solve": 20, "stability": 15, "compare": 10}
SLURM_MISSING = "--scheduler slurm needs dask-jobqueue: pip install 'granconv[slurm]'"
ADDRESS_RE = re.compile(r"(tcp|tls|ucx|inproc)://[A-Za-z0-9_.\-\[\]:]+|[A-Za-z0-9_.\-]+:\d+")  # .fullmatch


def _io_error(out: Path, e: OSError) -> InputError:
    if e.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        return InputError(f"sweep output {out}: {e.strerror.lower()} (disk full or over quota); nothing was run")
    return InputError(f"sweep output {out}: cannot write ({e.strerror})")


def check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _io_error(out, e) from None
    if not os.access(out, os.W_OK):
        raise InputError(f"--out {out}: not writable")


def lock_out_dir(out: Path):
    """Hold OUT/.sweep.lock for the sweep's lifetime: two sweeps never share a directory."""
    try:
        fd = os.open(out / ".sweep.lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise _io_error(out, e) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise InputError(f"sweep directory {out}: another sweep is running in it (lock {out / '.sweep.lock'})") from None
    return fd


def _write_text(path: Path, text: str) -> None:
    """Write the sweep's own file atomically (the sweep holds OUT's lock: a temporary of a killed
    earlier sweep beside it is stale and goes)."""
    remove_stale_temporaries(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _write_case(p: Path, text: str) -> None:
    """Write a case.toml unless it already says exactly this (a different old one is set aside)."""
    remove_stale_temporaries(p)
    if p.is_file():
        if p.read_text() == text:
            return
        set_aside(p)
    _write_text(p, text)


def _set_aside_other_sweep(out: Path, src: str) -> None:
    """OUT/sweep.toml := this sweep's file; another sweep's file and its state file are set aside
    (tagged with the old file's hash), never replaced, so its record stays readable."""
    old = out / "sweep.toml"
    remove_stale_temporaries(old)
    if old.is_file() and old.read_text() == src:
        return
    if old.exists():
        tag = file_hash(old) if old.is_file() else None
        for p in (old, out / STATE):
            if p.exists():
                set_aside(p, old_hash=tag)
    elif (out / STATE).exists():  # a state file without its sweep file: not this sweep's either
        set_aside(out / STATE)
    _write_text(old, src)


def prepare(sweep: Sweep, out: Path) -> list[Path]:
    """Write OUT/sweep.toml and CASE_DIR/case.toml for every case (atomic; a different old file is set aside)."""
    dirs = []
    try:
        _set_aside_other_sweep(out, sweep.path.read_text())
        for sc in sweep.cases:
            cdir = out / sc.name
            cdir.mkdir(exist_ok=True)
            _write_case(cdir / "case.toml", case_toml(case_config(sc.case)))
            for k in sweep.seeds if len(sweep.seeds) >= 2 else ():
                (cdir / f"seed_{k}").mkdir(exist_ok=True)
                cfg = case_config(sc.case)
                _write_case(cdir / f"seed_{k}" / "case.toml", case_toml({**cfg, "run": {**cfg["run"], "seed": k}}))
            dirs.append(cdir)
    except OSError as e:
        raise _io_error(out, e) from None
    return dirs


def _free_bytes(path: Path) -> int:
    p = path
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


def estimate_dem_bytes(sweep: Sweep, out: Path, keep_dumps: bool, workers: int) -> int:
    """Disk the DEM stage still needs: particles.h5 of every case to run, plus the raw dumps
    (all of them with --keep-dumps, else those of `workers` cases at a time)."""
    if "dem" not in sweep.stages:
        return 0
    h5, dumps = 0, []
    runs = [f"seed_{k}/particles.h5" for k in sweep.seeds] if len(sweep.seeds) >= 2 else ["particles.h5"]
    for sc in sweep.cases:
        for run in runs:
            if (out / sc.name / run).is_file():
                continue
            frames = sc.case["run"]["cycles"] * sc.case["run"]["phases_per_cycle"]
            n = sc.case["derived"]["n_grains"]
            h5 += n * frames * H5_BYTES_PER_GRAIN_FRAME
            dumps.append(n * frames * DUMP_BYTES_PER_GRAIN_FRAME)
    dumps.sort(reverse=True)
    return h5 + (sum(dumps) if keep_dumps else sum(dumps[:max(1, workers)]))


def _silence_dask() -> None:
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
    os.environ.setdefault("DASK_DISTRIBUTED__ADMIN__LOG_LENGTH", "0")
    import logging
    import warnings

    warnings.filterwarnings("ignore", module=r"distributed(\..*)?")
    for name in ("distributed", "distributed.nanny", "distributed.worker", "distributed.scheduler",
                 "tornado", "asyncio", "bokeh"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def open_client(scheduler: str, workers: int | None, sweep: Sweep, out: Path, security=None):
    """(client, cluster or None, description); every failure to get a cluster is an InputError."""
    _silence_dask()
    import logging

    import dask
    from dask.distributed import Client, LocalCluster

    # stages run for minutes, not the default half second: without this hint the scheduler keeps
    # a dependent on its (busy) upstream's worker instead of handing it to an idle one
    dask.config.set({"distributed.scheduler.unknown-task-duration": "5 minutes",
                     "distributed.scheduler.default-task-durations":
                         {f"sweep_{s}": "5 minutes" for s in (*DEPENDS, "seeds")}})

    ranks = sweep.dem_ranks
    if scheduler == "local":
        n = workers or max(1, (os.cpu_count() or 1) // ranks)
        try:  # the dashboard needs bokeh; the scheduler's HTTP server runs either way, on a free loopback port
            import bokeh  # noqa: F401
            dash = True
        except ImportError:
            dash = False
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", resources={"MPI": ranks}, silence_logs=logging.CRITICAL,
                               local_directory=str(out / ".dask-scratch"))
        client = Client(cluster)
        link = f", dashboard {cluster.dashboard_link}" if dash else ""
        return client, cluster, f"LocalCluster on 127.0.0.1: {n} workers x 1 thread, MPI={ranks} each{link}"
    if scheduler == "slurm":
        try:
            from dask_jobqueue import SLURMCluster
        except ImportError:
            raise InputError(SLURM_MISSING) from None
        kw = {k: v for k, v in sweep.slurm.items() if k != "jobs"}
        kw.setdefault("cores", ranks)
        kw.setdefault("processes", 1)
        kw.setdefault("memory", "4GB")
        kw["worker_extra_args"] = [*kw.get("worker_extra_args", []), "--resources", f"MPI={ranks}"]
        if security is not None:  # checked by scheduler_security: TLS, or plain TCP opted in
            kw.update(security=security, protocol="tls://")
        try:
            cluster = SLURMCluster(**kw)
        except (TypeError, ValueError, OSError) as e:
            raise InputError(f"--scheduler slurm: cannot configure SLURMCluster ({e})") from None
        jobs = workers or int(sweep.slurm.get("jobs", 1))
        cluster.scale(jobs=jobs)
        return Client(cluster), cluster, f"SLURMCluster: {jobs} jobs, MPI={ranks} per worker"
    timeout = dask.config.get("distributed.comm.timeouts.connect", "10s")
    try:
        client = Client(scheduler, timeout=timeout, security=security)
    except (OSError, TimeoutError) as e:
        raise InputError(f"--scheduler {scheduler}: cannot connect ({e.__class__.__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else 'no answer'})") from None
    except (MemoryError, ValueError, TypeError, KeyError) as e:  # something answered, not in dask's protocol
        raise InputError(f"--scheduler {scheduler}: not a Dask scheduler (its answer is not the dask protocol: "
                         f"{e.__class__.__name__}); allowed: the address of a running dask scheduler") from None
    info = client.scheduler_info().get("workers", {})
    if "dem" in sweep.stages and not any(w.get("resources", {}).get("MPI", 0) >= ranks for w in info.values()):
        client.close()
        raise InputError(f"--scheduler {scheduler}: no worker offers resource MPI>={ranks} "
                         f"(start workers with `dask worker {scheduler} --resources MPI={ranks}`)")
    return client, None, f"scheduler {scheduler}: {len(info)} workers"


def _address_host(scheduler: str) -> tuple[str, str]:
    """(scheme, host) of a scheduler address: tcp://10.0.0.5:8786 → ("tcp", "10.0.0.5"); host:port is tcp."""
    scheme, _, rest = scheduler.rpartition("://")
    host = rest.rsplit(":", 1)[0] if rest.count(":") == 1 or rest.startswith("[") else rest
    return scheme or "tcp", host.strip("[]")


def is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def scheduler_security(scheduler: str, tls: dict | None = None, insecure: bool = False):
    """The dask Security for a scheduler address, or None for plain TCP on loopback (or opted in).

    A non-loopback address — and `slurm`, whose scheduler listens for the compute nodes — must use
    TLS with CA, certificate and key files (dask's TLS: encrypted and mutually authenticated), or
    plain TCP only with `insecure` (warned). Checked before anything is written.
    """
    if scheduler == "local":
        return None
    if scheduler != "slurm" and not ADDRESS_RE.fullmatch(scheduler):
        raise InputError(f"--scheduler {scheduler!r} is invalid; allowed: local, slurm or a scheduler address tcp://HOST:PORT")
    if scheduler == "slurm" and importlib.util.find_spec("dask_jobqueue") is None:
        raise InputError(SLURM_MISSING)
    # SLURM: dask-jobqueue's scheduler listens on this host's network interface for the compute nodes
    scheme, host = ("tls" if any((tls or {}).values()) else "tcp", "this host") if scheduler == "slurm" \
        else _address_host(scheduler)
    tls = {k: v for k, v in (tls or {}).items() if v}
    if scheme == "tls":
        return _tls_security(scheduler, tls)
    if scheme == "inproc" or is_loopback(host):
        return None
    if not insecure and scheduler == "slurm":
        raise InputError("--scheduler slurm: the scheduler listens on this host's network interface for the compute "
                         "nodes and plain tcp:// is neither encrypted nor authenticated; allowed: --tls-ca-file, "
                         "--tls-cert, --tls-key (scheduler, workers and client), or --insecure-scheduler to accept plain TCP")
    if not insecure:
        raise InputError(f"--scheduler {scheduler}: {host} is not a loopback address and {scheme}:// is neither "
                         "encrypted nor authenticated; allowed: tls://HOST:PORT with --tls-ca-file, --tls-cert, "
                         "--tls-key, or --insecure-scheduler to accept plain TCP")
    print(f"granconv sweep: warning: --insecure-scheduler: tasks and results go to {scheduler} over plain "
          f"{scheme}:// (unencrypted, unauthenticated)", file=sys.stderr, flush=True)
    return None


def _tls_security(scheduler: str, tls: dict):
    """dask's Security from the three files (all given and present): encrypted, mutually authenticated.
    For slurm the same certificate serves the scheduler and the workers it starts."""
    missing = [f"--tls-{k.replace('_', '-')}" for k in ("ca_file", "cert", "key") if k not in tls]
    if missing:
        raise InputError(f"--scheduler {scheduler}: TLS needs {', '.join(missing)} (the CA, this client's "
                         "certificate and its key); allowed: all three given, or a loopback tcp:// address")
    for k, v in tls.items():
        if not Path(v).is_file():
            raise InputError(f"--tls-{k.replace('_', '-')} {v}: file not found")
    from distributed.security import Security

    both = {"tls_scheduler_cert": tls["cert"], "tls_scheduler_key": tls["key"], "tls_worker_cert": tls["cert"],
            "tls_worker_key": tls["key"]} if scheduler == "slurm" else {}
    return Security(tls_ca_file=tls["ca_file"], tls_client_cert=tls["cert"], tls_client_key=tls["key"],
                    require_encryption=True, **both)


class Progress:
    """tqdm bars per stage on a terminal; one line per finished task otherwise."""

    def __init__(self, stages, n_cases, total):
        self.tty = sys.stderr.isatty()
        self.total, self.count = total, 0
        self.bars = {}
        if self.tty:
            from tqdm import tqdm

            cols = shutil.get_terminal_size((100, 24)).columns or 100
            for i, s in enumerate(stages):
                self.bars[s] = tqdm(total=n_cases, desc=s.ljust(11), position=i, file=sys.stderr,
                                    leave=True, ncols=min(max(cols, 60), 140), unit="case")

    def update(self, r: dict):
        self.count += 1
        if self.tty and r["stage"] in self.bars:
            b = self.bars[r["stage"]]
            b.set_postfix_str(f"{r['case']} {r['status']}", refresh=False)
            b.update(1)
        else:
            extra = f": {r['reason']}" if r.get("reason") else ""
            print(f"[{self.count}/{self.total}] {r['case']} {r['stage']}: {r['status']}"
                  f" ({r.get('seconds', 0):.1f} s){extra}", file=sys.stderr, flush=True)

    def close(self):
        for b in self.bars.values():
            b.close()


def base_stage(stage: str) -> str:
    """dem_seed2 → dem, cg_seed2 → cg; any other stage is its own base."""
    m = SEED_STAGE.fullmatch(stage)
    return m.group(1) if m else stage


def stage_depends(sweep: Sweep, stage: str) -> tuple:
    """Upstream stages of `stage` in this sweep: a solve waits for its model's fit unless solve_at = "case";
    with seeds, cg_seedK waits for dem_seedK, `seeds` for every cg_seedK, and what read fields.h5 for `seeds`."""
    m = SEED_STAGE.fullmatch(stage)
    if m:
        return (f"dem_seed{m.group(2)}",) if m.group(1) == "cg" else ()
    if stage == "seeds":
        return tuple(f"cg_seed{k}" for k in sweep.seeds)
    if stage.startswith("solve_") and sweep.solve_at == "case":
        return ()
    deps = DEPENDS[stage]
    return tuple("seeds" if d == "cg" else d for d in deps) if len(sweep.seeds) >= 2 else deps


def _seed_argv(stage: str, seeds: tuple) -> dict:
    """argv, inputs and outputs of dem_seedK, cg_seedK (in CASE_DIR/seed_K/) and of `seeds`."""
    if stage == "seeds":
        ins = [f"seed_{k}/fields.h5" for k in seeds]
        return {"argv": ["seeds", *ins, "--case", "case.toml", "--out", "fields.h5"],
                "inputs": ins + ["case.toml"], "outputs": ["fields.h5"]}
    base, k = SEED_STAGE.fullmatch(stage).groups()
    d = f"seed_{k}"
    if base == "dem":
        return {"argv": ["dem", f"{d}/case.toml", "--out", f"{{dir}}/{d}"], "inputs": [f"{d}/case.toml"],
                "outputs": [f"{d}/particles.h5"]}
    return {"argv": ["cg", f"{d}/particles.h5", "--out", f"{d}/fields.h5"], "inputs": [f"{d}/particles.h5"],
            "outputs": [f"{d}/fields.h5"]}


def _solve_at_fit(sweep: Sweep, stage: str) -> list[str]:
    """Extra solve arguments: the fitted parameters (when the sweep fits this model) on the grid they need."""
    fit = "fit_" + stage.removeprefix("solve_")
    if sweep.solve_at == "case":
        return []
    return (["--fit", f"{fit}.json"] if fit in sweep.stages else []) + ["--grid", "auto"]


def _stage_spec(sweep: Sweep, cdir: Path, name: str, task: str, keep_dumps: bool) -> dict:
    spec = {"case": name, "stage": task, "case_dir": str(cdir), "options": {}}
    if task == "seeds" or SEED_STAGE.fullmatch(task):
        spec.update(_seed_argv(task, sweep.seeds))
    stage = base_stage(task)
    if stage == "dem":
        extra = []
        if sweep.dem_ranks > 1:
            extra += ["--np", str(sweep.dem_ranks)]
        if keep_dumps:
            extra += ["--keep-dumps"]
        spec["extra_args"] = extra
        spec["options"] = {"np": sweep.dem_ranks}
        spec["threads"] = 1
    if stage.startswith("solve_") and _solve_at_fit(sweep, stage):
        spec["extra_args"] = _solve_at_fit(sweep, stage)
        spec["options"] = {"solve_at": spec["extra_args"]}
        if "--fit" in spec["extra_args"]:
            spec["inputs"] = STAGES[stage][1] + [spec["extra_args"][1]]
    if sweep.options.get(stage):
        spec["extra_args"] = spec.get("extra_args", []) + sweep.options[stage]
        spec["options"] = {**spec["options"], "args": sweep.options[stage]}
    if stage == "compare":  # the solutions and fits it reads: those the sweep makes
        solves = [f"solution_{s.split('_', 1)[1]}.h5" for s in sweep.stages if s.startswith("solve_")]
        spec["inputs"] = (STAGES["compare"][1] + solves
                          + [f"{s}.json" for s in sweep.stages if s.startswith("fit_")])
    return spec


def _classify_error(fut, case: str, stage: str) -> dict:
    exc = fut.exception()
    if isinstance(exc, StageCrash):
        if exc.case == case and exc.stage == stage:
            return {"status": "failed", "reason": exc.msg, "crash": True}
        return {"status": "blocked", "reason": f"needs {exc.stage} (failed)"}
    return {"status": "failed", "reason": f"{exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
            "crash": True}


def run_sweep(sweep: Sweep, out: Path, scheduler: str = "local", workers: int | None = None,
              keep_dumps: bool = False, tls: dict | None = None, insecure: bool = False) -> int:
    security = scheduler_security(scheduler, tls, insecure)
    out = out.resolve()
    if scheduler == "local" and "dem" in sweep.stages and not os.environ.get("GRANCONV_SWEEP_CLI"):
        todo = [sc.name for sc in sweep.cases if not (out / sc.name / "particles.h5").is_file()]
        exe = os.environ.get("GRANCONV_LIGGGHTS") or shutil.which("liggghts")
        if todo and not (exe and os.access(exe, os.X_OK)):
            raise InputError(f"LIGGGHTS executable not found (liggghts on PATH), needed by the dem stage of "
                             f"{len(todo)} case(s); install it (make setup) or leave \"dem\" out of stages")
    check_out_dir(out)
    lock = lock_out_dir(out)
    try:
        # we hold OUT's lock: any process still working for exactly OUT is a killed run's
        run_id = f"{os.getpid()}-{time.time_ns()}"
        kill_leftovers({SWEEP_DIR_ENV: str(out)}, {SWEEP_RUN_ENV: run_id},
                       log=lambda m: print(f"granconv sweep: {m}", file=sys.stderr))
        dirs = prepare(sweep, out)
        need = estimate_dem_bytes(sweep, out, keep_dumps, workers or (os.cpu_count() or 1))
        free = _free_bytes(out)
        if need > free:
            print(f"granconv sweep: warning: the DEM runs need about {need / 1e9:.2f} GB "
                  f"({'with' if keep_dumps else 'without'} raw dumps kept) but {out} has {free / 1e9:.2f} GB free",
                  file=sys.stderr)
        return _run(sweep, out, dirs, scheduler, workers, keep_dumps, need, security, run_id)
    finally:
        os.close(lock)


def _run(sweep, out, dirs, scheduler, workers, keep_dumps, need, security=None, run_id="") -> int:
    state = {"sweep": sweep.name, "sweep_file": str(sweep.path), "out": str(out), "pid": os.getpid(),
             "host": socket.gethostname(), "started": time.time(), "state": "starting",
             "stages": list(sweep.task_stages()), "estimated_dem_bytes": need,
             "cases": {sc.name: {s: {"status": "pending"} for s in sweep.task_stages()} for sc in sweep.cases},
             "varied": {sc.name: sc.varied for sc in sweep.cases}}
    try:
        write_state(out, state)
    except OSError as e:
        raise _io_error(out, e) from None
    try:
        client, cluster, desc = open_client(scheduler, workers, sweep, out, security)
    except InputError as e:
        state["state"] = f"not started: {e}"
        write_state(out, state)
        raise

    def on_term(signum, frame):
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGTERM, on_term)
    futs, meta = {}, {}
    try:
        print(f"granconv sweep {sweep.name}: {len(sweep.cases)} cases x {len(sweep.task_stages())} stages on {desc}; "
              f"output {out}", file=sys.stderr, flush=True)
        state["state"] = "running"
        state["engine"] = desc
        write_state(out, state)
        for sc, cdir in zip(sweep.cases, dirs):
            cf = {}
            for stage in sweep.task_stages():
                deps = [cf[d] for d in stage_depends(sweep, stage) if d in cf]
                spec = _stage_spec(sweep, cdir, sc.name, stage, keep_dumps)
                spec["env"] = {SWEEP_DIR_ENV: str(out), SWEEP_RUN_ENV: run_id}
                res = {"MPI": sweep.dem_ranks} if base_stage(stage) == "dem" else None
                f = client.submit(run_stage, spec, *deps, key=f"sweep_{stage}-{tokenize(sc.name, run_id)}",
                                  resources=res, retries=sweep.retries, pure=False,
                                  priority=PRIORITY.get(stage.split("_")[0], 0))
                cf[stage] = f
                futs[f.key] = f
                meta[f.key] = (sc.name, stage, [cf[d].key for d in stage_depends(sweep, stage) if d in cf])
        _follow(client, futs, meta, state, out, sweep)
        _report(client, sweep, out, state, {SWEEP_DIR_ENV: str(out), SWEEP_RUN_ENV: run_id})
        state["state"] = "finished"
        write_state(out, state)
    except KeyboardInterrupt:
        state["state"] = "interrupted"
        write_state(out, state)
        print("granconv sweep: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
        try:
            client.close()
            if cluster is not None:
                cluster.close()
        except Exception:  # noqa: BLE001 — shutting down; the state is already written
            pass
    print(table(state))
    rep = state.get("report") or {}
    if rep.get("status") in OK:
        print(f"report: {rep['path']}")
    return 1 if n_failed(state) else 0


def _follow(client, futs, meta, state, out, sweep) -> None:
    from dask.distributed import as_completed

    prog = Progress(sweep.task_stages(), len(sweep.cases), len(futs))
    try:
        for fut in as_completed(list(futs.values())):
            case, stage, _ = meta[fut.key]
            if fut.status == "finished":
                r = fut.result()
            else:
                r = {"case": case, "stage": stage, **_classify_error(fut, case, stage)}
            state["cases"][case][stage] = {k: r.get(k) for k in ("status", "reason", "seconds", "host") if k in r}
            write_state(out, state)
            prog.update({"seconds": 0, **r})
    finally:
        prog.close()
    # a task erred because its upstream crashed is "blocked", not a failure of its own
    for key, (case, stage, deps) in meta.items():
        cur = state["cases"][case][stage]
        if cur["status"] == "failed" and any(state["cases"][case][meta[d][1]]["status"] not in OK for d in deps):
            up = next(meta[d][1] for d in deps if state["cases"][case][meta[d][1]]["status"] not in OK)
            state["cases"][case][stage] = {"status": "blocked", "reason": f"needs {up} (failed)"}
    write_state(out, state)


def _report(client, sweep, out, state, env=None) -> None:
    if not sweep.report:
        return
    if "compare" not in sweep.stages:
        state["report"] = {"status": "skipped", "reason": "the report needs the compare stage, not in this sweep"}
        return
    complete = [c for c, cs in state["cases"].items() if all(cs[s]["status"] in OK for s in sweep.task_stages())]
    if not complete:
        state["report"] = {"status": "skipped", "reason": "no case completed all its stages"}
        return
    inputs = [f"{c}/compare.json" for c in complete]
    spec = {"case": "(sweep)", "stage": "report", "case_dir": str(out),
            "argv": ["report", *[str(out / c) for c in complete], "--out", str(out / "report"),
                     *sweep.options.get("report", [])],
            "inputs": inputs, "outputs": ["report/report.json", "report/index.html"], "options": {},
            "env": dict(env or {})}
    f = client.submit(run_stage, spec, key=f"report-{os.getpid()}-{time.time()}", pure=False,
                      retries=sweep.retries)
    try:
        r = f.result()
    except StageCrash as e:
        r = {"status": "failed", "reason": e.msg}
    except Exception as e:  # noqa: BLE001 — a lost worker etc.: recorded, not raised
        r = {"status": "failed", "reason": f"{e.__class__.__name__}: {e}"}
    state["report"] = {"status": r["status"], "reason": r.get("reason", ""), "path": str(out / "report" / "index.html")}
