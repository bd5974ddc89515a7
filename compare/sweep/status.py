"""The sweep's state file (OUT/sweep_state.json, written atomically) and its summaries.

The engine rewrites the state after every finished task; `granconv sweep --status
DIR` reads it (plus the per-stage `.started` markers of running tasks) and prints
the same table the sweep prints at its end: stage counts, one line per case, and
every failure with its stage and reason.
"""
from __future__ import annotations

import json
import os
import re
import socket
import time
from pathlib import Path

from granconv.artifacts import write_json_atomic
from granconv.errors import InputError

STATE = "sweep_state.json"
SYMBOL = {"done": "ok", "up-to-date": "ok=", "failed": "FAIL", "blocked": "-", "unavailable": "n/a",
          "running": "run", "pending": "...", "": "..."}
COUNTED = ("done", "up-to-date", "failed", "blocked", "unavailable", "running", "pending")


def write_state(out: Path, state: dict) -> None:
    state["updated"] = time.time()
    write_json_atomic(out / STATE, state)


def read_state(out: str | Path) -> dict:
    out = Path(out)
    p = out / STATE
    if not out.is_dir():
        raise InputError(f"sweep directory {out}: not found")
    if not p.is_file():
        raise InputError(f"sweep directory {out}: no {STATE} (not a sweep output directory)")
    try:
        state = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{p}: unreadable sweep state ({e.__class__.__name__})") from None
    if not isinstance(state, dict) or not isinstance(state.get("cases"), dict) or "stages" not in state:
        raise InputError(f"{p}: not a sweep state file (no cases/stages)")
    check_state(p, state)
    return state


_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")  # a case or stage name: one safe path component
_TYPES = {"pid": (int,), "started": (int, float), "updated": (int, float), "state": (str,), "host": (str,),
          "sweep": (str,), "sweep_file": (str,), "out": (str,)}


def _bad(p: Path, where: str, value, allowed: str) -> InputError:
    shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
    return InputError(f"{p}: {where} = {shown} is invalid; allowed: {allowed}")


def check_state(p: Path, st: dict) -> None:
    """Every field the summary reads has its kind (a hand-edited or foreign file: one line, never a traceback)."""
    for k, kinds in _TYPES.items():
        v = st.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, kinds)):
            raise _bad(p, k, v, "an integer" if kinds == (int,) else "a number" if float in kinds else "a string")
    if isinstance(st.get("pid"), int) and st["pid"] < 0:
        raise _bad(p, "pid", st["pid"], "a process id >= 0")
    stages = st["stages"]
    if not isinstance(stages, list) or not all(isinstance(x, str) and _NAME.fullmatch(x) for x in stages):
        raise _bad(p, "stages", stages, "a list of stage names")
    for case, entry in st["cases"].items():
        if not _NAME.fullmatch(case) or ".." in case:
            raise _bad(p, "case name", case, "a case directory name (letters, digits, '_', '-', '.')")
        if not isinstance(entry, dict):
            raise _bad(p, f"cases.{case}", entry, "a table of stage → {status, reason, ...}")
        for stage, cur in entry.items():
            if not isinstance(cur, dict) or not isinstance(cur.get("status", ""), str) or \
                    not isinstance(cur.get("reason", ""), str):
                raise _bad(p, f"cases.{case}.{stage}", cur, "a table {status: string, reason: string, ...}")
    rep = st.get("report")
    if rep is not None and (not isinstance(rep, dict) or not all(isinstance(rep.get(k, ""), str)
                                                                 for k in ("status", "reason", "path"))):
        raise _bad(p, "report", rep, "a table {status, reason, path: strings}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def live_view(out: Path, state: dict) -> dict:
    """State with "running" for started tasks and the overall state checked against the sweep's pid."""
    st = json.loads(json.dumps(state))
    if st.get("state") in ("starting", "running") and st.get("host") == socket.gethostname() and not _alive(int(st.get("pid", 0))):
        st["state"] = f"interrupted (sweep process {st.get('pid')} is gone; rerun to resume)"
    running = st.get("state") == "running"
    for case, stages in st["cases"].items():
        for stage in st["stages"]:
            cur = stages.setdefault(stage, {"status": "pending"})
            if cur.get("status") in ("", "pending"):
                started = out / case / ".sweep" / f"{stage}.started"
                fresh = started.is_file() and started.stat().st_mtime >= st.get("started", 0) - 1  # not a killed run's
                cur["status"] = "running" if running and fresh else "pending"
    return st


def _dur(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def table(state: dict) -> str:
    """Human summary: header, per-stage counts, one row per case, the failures with reasons."""
    stages = list(state["stages"])
    cases = state["cases"]
    lines = []
    end = time.time() if state.get("state") in ("starting", "running") else state.get("updated", time.time())
    t = end - state.get("started", time.time())
    lines.append(f"sweep {state.get('sweep', '?')} ({state.get('sweep_file', '?')}): {state.get('state', '?')}, "
                 f"{len(cases)} cases, {_dur(max(t, 0))} elapsed")
    lines.append("  " + "stage".ljust(12) + "".join(c.rjust(12) for c in COUNTED))
    for s in stages:
        n = {c: 0 for c in COUNTED}
        for cs in cases.values():
            n[cs.get(s, {}).get("status") or "pending"] = n.get(cs.get(s, {}).get("status") or "pending", 0) + 1
        lines.append("  " + s.ljust(12) + "".join(str(n.get(c, 0)).rjust(12) for c in COUNTED))
    w = max([len(c) for c in cases] + [4])
    lines.append("  " + "case".ljust(w) + "  " + " ".join(s[:11].ljust(11) for s in stages))
    for c, cs in cases.items():
        lines.append("  " + c.ljust(w) + "  " + " ".join(
            SYMBOL.get(cs.get(s, {}).get("status", ""), "?").ljust(11) for s in stages))
    fails = [(c, s, cs[s].get("reason", "")) for c, cs in cases.items() for s in stages
             if cs.get(s, {}).get("status") == "failed"]
    rep = state.get("report")
    if rep:
        lines.append(f"  report: {rep.get('status')}{': ' + rep['reason'] if rep.get('reason') else ''}"
                     f"{' → ' + rep['path'] if rep.get('path') and rep.get('status') in ('done', 'up-to-date') else ''}")
        if rep.get("status") == "failed":
            fails.append(("(sweep)", "report", rep.get("reason", "")))
    unav = sorted({s for cs in cases.values() for s in stages if cs.get(s, {}).get("status") == "unavailable"})
    if unav:
        lines.append(f"  skipped, not available in this build: {', '.join(unav)}")
    if fails:
        lines.append(f"  {len(fails)} failure(s):")
        for c, s, r in fails:
            lines.append(f"    {c}  {s}: {r}")
    else:
        lines.append("  no failures")
    return "\n".join(lines)


def n_failed(state: dict) -> int:
    n = sum(1 for cs in state["cases"].values() for s in state["stages"] if cs.get(s, {}).get("status") == "failed")
    return n + (1 if (state.get("report") or {}).get("status") == "failed" else 0)
