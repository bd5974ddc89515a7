"""Nothing listens beyond loopback (issue 14, security): a DEM run's LIGGGHTS and Open MPI, and the
sweep's LocalCluster, checked with `ss -ltnp` while they run. docs/reliability.md, "Loopback"."""
from __future__ import annotations

import ipaddress
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers.cli import ROOT

needs_ss = pytest.mark.skipif(shutil.which("ss") is None, reason="ss (iproute2) not installed")

CASE = """name = "net"
drive = {gamma = 3.0, frequency_hz = 25.0}
box = {width_mm = 20.0, height_mm = 30.0, gap_mm = 1.2}
fill = {layers = 6}
run = {settle_time_s = 0.02, cycles = 3, transient_cycles = 1, phases_per_cycle = 8, seed = 1}
"""
LINE = re.compile(r"^LISTEN\s+\d+\s+\d+\s+(\S+):(\d+|\*)\s.*?users:\((.*)\)\s*$")


def listeners() -> list[tuple[str, int, str]]:
    """(local address, pid, process name) of every TCP listener of this host's network namespace."""
    out = subprocess.run(["ss", "-Hltnp"], capture_output=True, text=True).stdout
    rows = []
    for ln in out.splitlines():
        m = LINE.match(("LISTEN " + ln) if not ln.startswith("LISTEN") else ln)
        if m:
            for name, pid in re.findall(r'\("([^"]+)",pid=(\d+)', m.group(3)):
                rows.append((m.group(1).strip("[]"), int(pid), name))
    return rows


def descendants(pid: int) -> set[int]:
    """pid and every process below it."""
    kids, todo = {pid}, [pid]
    while todo:
        p = todo.pop()
        try:
            found = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            continue
        for c in map(int, found):
            if c not in kids:
                kids.add(c)
                todo.append(c)
    return kids


def command_name(pid: int) -> str:
    """A process's name from /proc, or "" if it ended between being listed and being read."""
    try:
        return Path(f"/proc/{pid}/comm").read_text(errors="replace")
    except OSError:
        return ""


def not_loopback(rows, pids) -> list:
    bad = []
    for addr, pid, name in rows:
        if pid in pids:
            try:
                ok = ipaddress.ip_address(addr).is_loopback
            except ValueError:   # '*' or '0.0.0.0'-like wildcards
                ok = False
            if not ok:
                bad.append((name, pid, addr))
    return bad


@needs_ss
@pytest.mark.skipif(shutil.which("liggghts") is None, reason="LIGGGHTS not installed")
@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_dem_listens_on_loopback_only(tmp_path, np_):
    if np_ > 1 and not shutil.which("mpirun"):
        pytest.skip("mpirun not installed")
    case = tmp_path / "net.toml"
    case.write_text(CASE)
    proc = subprocess.Popen([sys.executable, "-m", "granconv.cli", "dem", str(case), "--out", str(tmp_path / "o"),
                             "--quiet", "--np", str(np_)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)
    seen, bad = set(), []
    try:
        while proc.poll() is None:
            tree = descendants(proc.pid)
            seen |= {n for n in tree if "liggghts" in command_name(n)}
            bad += not_loopback(listeners(), tree)
            time.sleep(0.5)
    finally:
        if proc.poll() is None:
            proc.kill()
        err = proc.communicate()[1]
    assert proc.returncode == 0, err
    assert seen, "no LIGGGHTS process was seen while the run lasted"
    assert not bad, f"listening beyond loopback: {sorted(set(bad))}"


@needs_ss
def test_local_cluster_listens_on_loopback_only(tmp_path):
    from compare.sweep.engine import open_client
    from compare.sweep.file import load_sweep

    (tmp_path / "net.toml").write_text(CASE)
    (tmp_path / "s.toml").write_text('base = "net.toml"\nstages = ["solve_A"]\n')
    client, cluster, _ = open_client("local", 1, load_sweep(tmp_path / "s.toml"), tmp_path)
    try:
        client.submit(sum, [1, 2]).result()
        rows = listeners()
        bad = not_loopback(rows, descendants(os.getpid()))
        assert any(pid in descendants(os.getpid()) for _, pid, _ in rows), "the cluster listens nowhere?"
        assert not bad, f"listening beyond loopback: {bad}"
    finally:
        client.close()
        cluster.close()


def _fake_bin(d: Path, unshare_rc: int) -> Path:
    """unshare (exiting unshare_rc: 1 = the host refuses a network namespace), ip and mpirun stand-ins."""
    d.mkdir()
    for name, rc in (("unshare", unshare_rc), ("ip", 0), ("mpirun", 0)):
        (d / name).write_text(f"#!/bin/sh\nexit {rc}\n")
        (d / name).chmod(0o755)
    return d


@pytest.mark.parametrize("missing", ["refused", "no unshare"])
def test_several_ranks_without_namespace_warn_once(tmp_path, monkeypatch, capsys, missing):
    """No private network namespace (simulated: unshare refuses, or is absent): mpirun runs unwrapped
    and one warning line, once per process however many segments start, names how to avoid it."""
    from dem_cases import runner

    fake = _fake_bin(tmp_path / "bin", unshare_rc=1)
    monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")
    if missing == "no unshare":
        which = shutil.which
        monkeypatch.setattr(shutil, "which", lambda n, *a, **k: None if n == "unshare" else which(n, *a, **k))
    monkeypatch.setattr(runner, "_warned_no_namespace", False)
    cmds = [runner.command("liggghts", "in.deck", "log.x", 2) for _ in range(3)]
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert "all network interfaces" in err[0] and "--np 1" in err[0], err[0]
    assert ("refused" if missing == "refused" else "unshare not found") in err[0], err[0]
    assert all(c[0] == str(fake / "mpirun") for c in cmds), cmds[0]
    assert runner.command("liggghts", "in.deck", "log.x", 1)[0] != str(fake / "mpirun")  # one rank: no mpirun
    assert not capsys.readouterr().err


def test_several_ranks_with_namespace_do_not_warn(tmp_path, monkeypatch, capsys):
    from dem_cases import runner

    fake = _fake_bin(tmp_path / "bin", unshare_rc=0)
    monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setattr(runner, "_warned_no_namespace", False)
    cmd = runner.command("liggghts", "in.deck", "log.x", 2)
    assert cmd[0] == str(fake / "unshare") and str(fake / "mpirun") in cmd
    assert not capsys.readouterr().err


def test_command_name_of_an_ended_process_is_empty():
    """The DEM probe polls /proc while processes come and go; one that ended reads as "", not an error."""
    done = subprocess.Popen(["true"])
    done.wait()
    assert command_name(done.pid) == ""
    assert command_name(os.getpid()).strip() != ""
