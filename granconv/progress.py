"""Progress for every stage: a tqdm bar on a terminal, plain periodic lines in a log, nothing when off.

A bar's carriage returns make a redirected log unreadable, so without a TTY the same calls
(`update`, `set_postfix`, `close`) print one plain line every `PLAIN_EVERY_S` seconds and one
at the end. The command-line flag that turns it off is `--no-progress` in every stage that shows progress (dem, cg, solve, fit)
(`--quiet` is kept as its alias).
"""
from __future__ import annotations

import sys
import time

PLAIN_EVERY_S = 30.0
FLAG_HELP = "no progress output (bars on a terminal, a line every 30 s in a log); alias --quiet"


def add_flag(parser) -> None:
    """The one progress flag of every stage's command line: --no-progress (alias --quiet)."""
    parser.add_argument("--no-progress", "--quiet", dest="no_progress", action="store_true", help=FLAG_HELP)


def progress_bar(total=None, desc: str = "", unit: str = "it", enabled: bool | None = None, file=None, **kw):
    """tqdm on a TTY, `PlainProgress` lines otherwise; nothing when `enabled` is False.

    enabled=None: shown (as a bar or lines, by the TTY test); True the same; False: off."""
    file = file if file is not None else sys.stderr
    if enabled is False:
        return PlainProgress(total, desc, unit, file, silent=True)
    isatty = getattr(file, "isatty", None)
    if isatty is not None and isatty():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, file=file, **kw)
    return PlainProgress(total, desc, unit, file)


class PlainProgress:
    """The part of tqdm's interface the stages use, as plain lines (or silent)."""

    def __init__(self, total, desc: str, unit: str, file, silent: bool = False, every_s: float = PLAIN_EVERY_S):
        self.total, self.desc, self.unit, self.file, self.silent = total, desc, unit, file, silent
        self.n, self.postfix, self.every_s = 0, "", every_s
        self.t0 = self.last = time.monotonic()
        self.closed, self.lines = False, 0

    def update(self, n=1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self.last >= self.every_s:
            self.last = now
            self._line()

    def set_postfix(self, ordered_dict=None, refresh=True, **kw) -> None:
        items = dict(ordered_dict or {}, **kw)
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, s="", refresh=True) -> None:
        self.postfix = str(s)

    def set_description(self, desc=None, refresh=True) -> None:
        self.desc = desc or ""

    def refresh(self) -> None:
        """After `n` was set directly (as tqdm allows): a line when one is due."""
        self.update(0)

    def write(self, s, file=None, end="\n") -> None:
        if not self.silent:
            print(s, file=file or self.file, end=end, flush=True)

    def close(self) -> None:
        """A last line when lines were already due or the work took longer than one interval; a short
        stage that stops on bad input (early, or after its last frame: a check of the result) keeps
        its one error line."""
        if not self.closed:
            self.closed = True
            if self.n and (self.lines or time.monotonic() - self.t0 >= self.every_s):
                self._line()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _line(self) -> None:
        if self.silent:
            return
        self.lines += 1
        of = f"/{self.total}" if self.total else ""
        pct = f" ({100.0 * self.n / self.total:.0f} %)" if self.total else ""
        extra = f", {self.postfix}" if self.postfix else ""
        print(f"{self.desc}: {self.n}{of} {self.unit}{pct}, {time.monotonic() - self.t0:.0f} s{extra}",
              file=self.file, flush=True)
