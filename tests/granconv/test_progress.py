"""Progress: a bar only on a terminal, plain lines in a log, one flag name (--no-progress, alias --quiet)."""
import argparse
import io

import pytest

from granconv.progress import PlainProgress, add_flag, progress_bar

from tests.helpers.cli import EXAMPLES, run_cli


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_log_gets_plain_periodic_lines_not_carriage_returns():
    log = io.StringIO()
    bar = progress_bar(total=10, desc="cg frames", unit="frame", file=log, leave=False)
    assert isinstance(bar, PlainProgress)
    bar.every_s = 0.0  # every update is due
    for _ in range(10):
        bar.update(1)
    bar.set_postfix(cfl=0.4)
    bar.n = 10  # as the DEM runner sets it
    bar.refresh()
    bar.close()
    text = log.getvalue()
    assert "\r" not in text and "cg frames: 10/10 frame (100 %)" in text and "cfl=0.4" in text


def test_an_early_stop_adds_no_line():
    log = io.StringIO()
    bar = progress_bar(total=64, desc="cg frames", unit="frame", file=log)
    bar.update(2)
    bar.close()  # bad input at frame 2: the stage's one error line stays the only line
    assert log.getvalue() == ""


def test_a_short_complete_run_adds_no_line():
    log = io.StringIO()
    bar = progress_bar(total=4, desc="cg frames", unit="frame", file=log)
    bar.update(4)
    bar.close()  # a check of the result may still fail: its error line stays the only line
    assert log.getvalue() == ""


def test_bar_on_a_terminal_and_nothing_when_off():
    from tqdm import tqdm

    tty = _Tty()
    bar = progress_bar(total=3, desc="x", file=tty)
    assert isinstance(bar, tqdm)
    bar.close()
    off = io.StringIO()
    bar = progress_bar(total=3, desc="x", enabled=False, file=off)
    bar.every_s = 0.0
    bar.update(3)
    bar.close()
    assert off.getvalue() == ""


def test_one_flag_name_with_the_old_alias():
    p = argparse.ArgumentParser()
    add_flag(p)
    assert p.parse_args(["--no-progress"]).no_progress and p.parse_args(["--quiet"]).no_progress
    assert not p.parse_args([]).no_progress


@pytest.mark.parametrize("stage", ["dem", "cg", "solve"])
def test_every_stage_has_the_flag(stage):
    p = run_cli(stage, "--help")
    assert p.returncode == 0 and "--no-progress, --quiet" in p.stdout


def test_solve_into_a_log_writes_no_bar(tmp_path):
    p = run_cli("solve", "A", EXAMPLES / "paper_reference.toml", "--out", tmp_path, "--nx", "24", "--nz", "24",
                "--cycles", "1")
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr and "\x1b[" not in p.stderr
