"""LIGGGHTS binary dumps (*.bin): read with numpy (dem_cases.dumpread.read_dump_binary, and iter_dump for
the stage) equal, to the last bit, the same run's text dump written with %.17g; truncation is one line."""
import numpy as np
import pytest

from dem_cases.dumpread import read_dump, read_dump_binary
from granconv.errors import InputError
from tests.helpers.binary_dump import run_deck


@pytest.fixture(scope="module")
def dumps(tmp_path_factory):
    return run_deck(tmp_path_factory.mktemp("bin"))


def test_binary_dump_equals_the_full_precision_text_dump(dumps):
    text = read_dump(dumps / "dump.txt")
    for binary in (read_dump_binary(dumps / "dump.bin"), read_dump(dumps / "dump.bin")):
        assert binary.columns == text.columns
        assert np.array_equal(binary.steps, text.steps) and len(binary.steps) == 11
        assert np.array_equal(binary.data, text.data)
        assert np.array_equal(binary.box_lo, text.box_lo) and np.array_equal(binary.box_hi, text.box_hi)


def test_truncated_binary_dump_is_one_line_input_error(dumps, tmp_path):
    raw = (dumps / "dump.bin").read_bytes()
    (tmp_path / "t.bin").write_bytes(raw[:-100])
    with pytest.raises(InputError, match="truncated binary frame"):
        read_dump_binary(tmp_path / "t.bin")
    with pytest.raises(InputError, match="columns per atom"):
        read_dump_binary(dumps / "dump.bin", columns=("id", "x"))
