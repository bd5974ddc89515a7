"""LIGGGHTS binary dumps (*.bin): read with numpy (dem_cases.dumpread.read_dump_binary, and iter_dump for
the stage) equal, to the last bit, the same run's text dump written with %.17g; truncation is one line."""
import shutil
import subprocess

import numpy as np
import pytest

from dem_cases.dumpread import read_dump, read_dump_binary
from granconv.errors import InputError

needs_liggghts = pytest.mark.skipif(shutil.which("liggghts") is None, reason="liggghts not installed")

DECK = """atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
region reg block 0 0.02 0 0.02 0 0.02 units box
create_box 1 reg
neighbor 0.001 bin
neigh_modify delay 0
fix m1 all property/global youngsModulus peratomtype 5e6
fix m2 all property/global poissonsRatio peratomtype 0.45
fix m3 all property/global coefficientRestitution peratomtypepair 1 0.9
fix m4 all property/global coefficientFriction peratomtypepair 1 0.3
pair_style gran model hertz tangential history
pair_coeff * *
timestep 1e-5
lattice sc 0.0041
region ins block 0.002 0.018 0.002 0.018 0.003 0.018 units box
create_atoms 1 region ins
set group all diameter 0.002 density 2500
velocity all set 0.01 0.0 0.02 units box
fix integr all nve/sphere
fix grav all gravity 9.81 vector 0 0 -1
fix wz all wall/gran model hertz tangential history primitive type 1 zplane 0.0
dump d1 all custom 20 dump.txt id type x y z vx vy vz radius
dump_modify d1 sort id format "%d %d %.17g %.17g %.17g %.17g %.17g %.17g %.17g"
dump d2 all custom 20 dump.bin id type x y z vx vy vz radius
dump_modify d2 sort id
run 200
"""


@pytest.fixture(scope="module")
def dumps(tmp_path_factory):
    d = tmp_path_factory.mktemp("bin")
    (d / "in.test").write_text(DECK)
    subprocess.run(["liggghts", "-in", "in.test", "-log", "log.txt", "-echo", "none", "-nocite"], cwd=d,
                   check=True, capture_output=True, timeout=300)
    return d


@needs_liggghts
def test_binary_dump_equals_the_full_precision_text_dump(dumps):
    text = read_dump(dumps / "dump.txt")
    for binary in (read_dump_binary(dumps / "dump.bin"), read_dump(dumps / "dump.bin")):
        assert binary.columns == text.columns
        assert np.array_equal(binary.steps, text.steps) and len(binary.steps) == 11
        assert np.array_equal(binary.data, text.data)
        assert np.array_equal(binary.box_lo, text.box_lo) and np.array_equal(binary.box_hi, text.box_hi)


@needs_liggghts
def test_truncated_binary_dump_is_one_line_input_error(dumps, tmp_path):
    raw = (dumps / "dump.bin").read_bytes()
    (tmp_path / "t.bin").write_bytes(raw[:-100])
    with pytest.raises(InputError, match="truncated binary frame"):
        read_dump_binary(tmp_path / "t.bin")
    with pytest.raises(InputError, match="columns per atom"):
        read_dump_binary(dumps / "dump.bin", columns=("id", "x"))
