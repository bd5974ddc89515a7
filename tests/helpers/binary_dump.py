"""A tiny LIGGGHTS run that writes the same dump as text (%.17g) and as binary (*.bin)."""
import subprocess
from pathlib import Path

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


def run_deck(directory: Path, deck: str = DECK) -> Path:
    """Run LIGGGHTS on `deck` in `directory` (dump.txt, dump.bin appear there)."""
    (directory / "in.test").write_text(deck)
    subprocess.run(["liggghts", "-in", "in.test", "-log", "log.txt", "-echo", "none", "-nocite"], cwd=directory,
                   check=True, capture_output=True, timeout=600)
    return directory
