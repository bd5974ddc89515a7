"""The install-time warm-up's split over processes (compiling is left to `make setup`)."""
from granconv import warmup


def test_the_split_runs_every_group_once():
    parts = [g for part in warmup.SPLIT for g in part]
    assert sorted(parts) == sorted(warmup.GROUPS) and len(warmup.SPLIT) == 2


def test_bad_jobs_is_one_line_and_exit_2(capsys):
    for argv in (["--jobs", "3"], ["--jobs", "x"], ["--fast"]):
        assert warmup.main(argv) == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and "allowed: --jobs 1 or --jobs 2" in err[0], err
