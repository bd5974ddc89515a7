"""Run LIGGGHTS on a generated deck, watch its log, and explain every way it can fail.

The child runs with unbuffered output (`stdbuf -o0 -e0`, also under `mpirun`) so an ERROR
line is never lost, and with PR_SET_PDEATHSIG so a killed wrapper never leaves an orphan
LIGGGHTS writing into the run directory. The log is tailed while it runs: thermo rows give
the progress bar over vibration cycles, the grain count (lost or missing grains), the
kinetic energy (blow-up) and the step's fraction of the Rayleigh time that
`fix check/timestep/gran` reports.
"""
from __future__ import annotations

import ctypes
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from granconv.errors import InputError, SolverBlowUp

from dem_cases.params import RunPlan

INSTALL_HINT = "install it with `sudo apt-get install liggghts` (Debian/Ubuntu package; or run `make setup`)"


class LiggghtsError(SolverBlowUp):
    """LIGGGHTS stopped with an ERROR, lost grains or blew up (exit status 3)."""


def find_liggghts() -> str:
    exe = os.environ.get("GRANCONV_LIGGGHTS") or shutil.which("liggghts")
    if not exe or not (Path(exe).is_file() and os.access(exe, os.X_OK)):
        raise InputError(f"LIGGGHTS executable not found (liggghts on PATH); {INSTALL_HINT}")
    return exe


# Open MPI on one host, reachable from nowhere else (docs/reliability.md, "Loopback"): ranks talk
# through shared memory (btl self,vader: no TCP listener); whatever bootstrap TCP remains is told to
# use the loopback interface only. A singleton (np = 1) starts no orted at all (isolated).
MPI_LOOPBACK = {"OMPI_MCA_btl": "self,vader", "OMPI_MCA_btl_tcp_if_include": "lo",
                "OMPI_MCA_oob_tcp_if_include": "lo", "PMIX_MCA_ptl_base_if_include": "lo"}
MPI_SINGLETON = {"OMPI_MCA_ess_singleton_isolated": "1"}


def mpi_env(np_: int) -> dict:
    """The environment of a LIGGGHTS run: Open MPI kept on loopback (and no orted for one rank)."""
    return {**os.environ, **MPI_LOOPBACK, **(MPI_SINGLETON if np_ <= 1 else {})}


NO_NAMESPACE_WARNING = ("granconv dem: warning: {why}: mpirun's bootstrap listener will listen on all network "
                        "interfaces while LIGGGHTS runs; to avoid it run with --np 1 (no listener at all), or as root "
                        "or with unprivileged user namespaces allowed (sysctl kernel.unprivileged_userns_clone=1)")
_warned_no_namespace = False


def _private_network() -> list[str]:
    """A command prefix running mpirun in its own network namespace with only loopback up, where
    Open MPI's bootstrap listeners (which bind every address of the host) are unreachable from outside;
    [] when this host cannot make one (warned once per process: one line naming how to avoid it)."""
    unshare, ip = shutil.which("unshare"), shutil.which("ip")
    if not unshare or not ip:
        return _no_namespace(f"no private network namespace ({'unshare' if not unshare else 'ip'} not found)")
    flags = ["--net"] if os.geteuid() == 0 else ["--net", "--map-root-user"]
    probe = subprocess.run([unshare, *flags, ip, "link", "set", "lo", "up"], capture_output=True)
    if probe.returncode:
        return _no_namespace(f"no private network namespace (`unshare {' '.join(flags)}` refused)")
    return [unshare, *flags, "sh", "-c", f'{ip} link set lo up && exec "$@"', "sh"]


def _no_namespace(why: str) -> list[str]:
    global _warned_no_namespace
    if not _warned_no_namespace:
        _warned_no_namespace = True
        print(NO_NAMESPACE_WARNING.format(why=why), file=sys.stderr, flush=True)
    return []


def command(exe: str, deck: str, log: str, np_: int) -> list[str]:
    base = [exe, "-in", deck, "-log", log, "-echo", "log", "-nocite"]
    if shutil.which("stdbuf"):
        base = ["stdbuf", "-o0", "-e0", *base]
    if np_ <= 1:
        return base
    mpirun = shutil.which("mpirun")
    if not mpirun:
        raise InputError("--np > 1 needs mpirun; install it with `sudo apt-get install openmpi-bin`")
    extra = ["--allow-run-as-root"] if os.geteuid() == 0 else []
    return [*_private_network(), mpirun, *extra, "--oversubscribe", "-np", str(np_), *base]


def _die_with_parent():
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass
    os.setsid()


@dataclass
class RunStats:
    wall_s: float = 0.0
    rayleigh_fraction: float | None = None
    hertz_fraction: float | None = None
    atoms_after_insertion: int | None = None
    max_ke_per_mass: float = 0.0
    warnings: list[str] = field(default_factory=list)
    loop_times: list[float] = field(default_factory=list)


_THERMO = re.compile(r"^\s*(\d+)\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$")


class LogWatcher:
    """Incrementally parse the LIGGGHTS log: thermo rows, stage markers, errors, warnings."""

    def __init__(self, path: Path, p: RunPlan, total_mass: float):
        self.path, self.p, self.mass = path, p, total_mass
        self.pos = 0
        self.buf = ""
        self.stats = RunStats()
        self.vibrating = False
        self.last_step = 0
        self.errors: list[str] = []
        self.tail: list[str] = []
        # blow-up limit on the rms speed: 10× the larger of the plate speed and the free-fall speed
        g = 9.81
        self.v_limit = 10 * max(p.amplitude * p.omega, math.sqrt(2 * g * p.height))

    def poll(self) -> None:
        try:
            with open(self.path, "r", errors="replace") as f:
                f.seek(self.pos)
                chunk = f.read()
                self.pos = f.tell()
        except FileNotFoundError:
            return
        self.buf += chunk
        *lines, self.buf = self.buf.split("\n")
        for ln in lines:
            self._line(ln)

    def _line(self, ln: str) -> None:
        self.tail = (self.tail + [ln])[-30:]
        if ln.startswith("ERROR") or "ERROR:" in ln:
            self.errors.append(ln.strip())
        elif ln.startswith("WARNING"):
            if len(self.stats.warnings) < 50:
                self.stats.warnings.append(ln.strip())
        elif ln.startswith("GRANCONV_STAGE vibrate"):
            self.vibrating = True
            self.stats.atoms_after_insertion = int(ln.split()[-1])
            if self.stats.atoms_after_insertion != self.p.n_grains:
                raise InputError(
                    f"fill: only {self.stats.atoms_after_insertion} of {self.p.n_grains} grains could be inserted "
                    f"below the lid; allowed: fewer grains (fill.n_grains/fill.layers) or a taller box.height_mm")
        elif ln.startswith("Loop time of"):
            try:
                self.stats.loop_times.append(float(ln.split()[3]))
            except (IndexError, ValueError):
                pass
        else:
            m = _THERMO.match(ln)
            if m:
                self._thermo(m)

    def _thermo(self, m) -> None:
        step, atoms = int(m.group(1)), int(m.group(2))
        ke, erot = float(m.group(3)), float(m.group(4))
        fr, fh = float(m.group(5)), float(m.group(6))
        self.last_step = step
        t = step * self.p.dt
        if not (math.isfinite(ke) and math.isfinite(erot)):
            raise LiggghtsError(f"energy blow-up: kinetic energy is {ke} at step {step} (t = {t:.4g} s); "
                                f"the time step ({self.p.timestep_fraction:.3g} of the Rayleigh time) is too large")
        if self.vibrating and atoms != self.p.n_grains:
            raise LiggghtsError(f"lost particles: {self.p.n_grains - atoms} grains left the box by step {step} "
                                f"(t = {t:.4g} s); reduce run.timestep_fraction")
        if atoms > 0:
            kpm = 2 * ke / self.mass * self.p.n_grains / atoms
            self.stats.max_ke_per_mass = max(self.stats.max_ke_per_mass, kpm)
            if math.sqrt(kpm) > self.v_limit:
                raise LiggghtsError(
                    f"energy blow-up: rms grain speed {math.sqrt(kpm):.3g} m/s > limit {self.v_limit:.3g} m/s at step "
                    f"{step} (t = {t:.4g} s); reduce run.timestep_fraction ({self.p.timestep_fraction:.3g} now)")
        if fr > 0:
            self.stats.rayleigh_fraction = fr
            self.stats.hertz_fraction = max(self.stats.hertz_fraction or 0.0, fh)

    def cycles_done(self) -> float:
        if not self.vibrating:
            return 0.0
        return max(0.0, (self.last_step - self.p.pre_steps) / self.p.steps_per_cycle)


def run_liggghts(dem_dir: Path, deck_name: str, log_name: str, screen_name: str, p: RunPlan,
                 total_mass: float, np_: int = 1, bar=None) -> RunStats:
    """Run the deck in `dem_dir`; raise InputError/LiggghtsError with the relevant log lines on failure.

    `bar` (a tqdm bar over vibration cycles, or None) follows the cycles done.
    """
    exe = find_liggghts()
    cmd = command(exe, deck_name, log_name, np_)
    log = dem_dir / log_name
    log.unlink(missing_ok=True)
    watch = LogWatcher(log, p, total_mass)
    t0 = time.time()
    with open(dem_dir / screen_name, "w") as screen:
        proc = subprocess.Popen(cmd, cwd=dem_dir, stdout=screen, stderr=subprocess.STDOUT, env=mpi_env(np_),
                                stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        try:
            while True:
                rc = proc.poll()
                watch.poll()
                if watch.errors:
                    break
                if bar is not None:
                    bar.n = min(p.cycles, watch.cycles_done())
                    bar.refresh()
                if rc is not None:
                    break
                time.sleep(0.25)
        except BaseException:
            _kill(proc)
            raise
        if proc.poll() is None:
            time.sleep(1.0)
            _kill(proc)
    watch.poll()
    watch.stats.wall_s = time.time() - t0
    screen_lines = (dem_dir / screen_name).read_text(errors="replace").splitlines()
    errs = watch.errors + [ln.strip() for ln in screen_lines if "ERROR" in ln and ln.strip() not in watch.errors]
    if errs:
        lost = [e for e in errs if "Lost atoms" in e]
        if lost:
            raise LiggghtsError(f"lost particles: {lost[0]} (near step {watch.last_step}); grains left the box, "
                                f"reduce run.timestep_fraction ({p.timestep_fraction:.3g} now)")
        raise LiggghtsError(f"LIGGGHTS stopped near step {watch.last_step}: {errs[0]} (details: {log}, "
                            f"{dem_dir / screen_name})")
    if proc.returncode != 0:
        raise LiggghtsError(f"LIGGGHTS exited with status {proc.returncode} near step {watch.last_step} "
                            f"(details: {log}, {dem_dir / screen_name})")
    if not any(ln.startswith("GRANCONV_STAGE done") for ln in watch.tail + screen_lines[-20:]):
        raise LiggghtsError(f"LIGGGHTS ended before the vibration finished (step {watch.last_step}); see {log}")
    return watch.stats


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=5)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
