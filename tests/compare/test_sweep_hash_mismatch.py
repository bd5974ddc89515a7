"""An output that carries another input hash than the worker declared is a failure; the reason says
when the cause is code that changed under the running sweep (the worker hashes with the code it
imported at start, the stage runs the code on disk)."""
from pathlib import Path
from types import SimpleNamespace

from compare.sweep.tasks import _hash_mismatch


def _query(fresh):
    def foreign():
        if isinstance(fresh, Exception):
            raise fresh
        return fresh
    return SimpleNamespace(outputs=[Path("fields.h5")], _foreign_hash=foreign)


def test_code_changed_under_the_sweep_is_named():
    msg = _hash_mismatch(_query("b" * 64), "b" * 64, "a" * 64)
    assert "not made from the inputs the stage declared" in msg and "bbbbbbbbbbbb" in msg and "aaaaaaaaaaaa" in msg
    assert "the code on disk changed after this sweep's workers started" in msg


def test_other_mismatches_are_not_blamed_on_the_code():
    for fresh in ("a" * 64, "c" * 64, None, OSError("no cli")):
        msg = _hash_mismatch(_query(fresh), "b" * 64, "a" * 64)
        assert "not made from the inputs the stage declared" in msg
        assert "code on disk changed" not in msg
