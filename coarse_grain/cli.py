"""`granconv cg PARTICLES.h5 --out FIELDS.h5 [options]`: coarse-grain a DEM run.

Defaults come from the case recorded in particles.h5 (its [cg] section; the grid
defaults to the continuum grid over the DEM box so comparisons need no
interpolation).
"""
from __future__ import annotations

import argparse

from granconv.progress import add_flag as add_progress_flag

from coarse_grain.kernel_spec import KERNELS


def add_arguments(p: argparse.ArgumentParser) -> None:
    from granconv.case import SCHEMA
    from granconv.schema import flag

    cg = SCHEMA["cg"]
    p.add_argument("particles", help="H5MD particles.h5 written by `granconv dem`, or any H5MD trajectory "
                                     "(with --case)")
    p.add_argument("--out", required=True, help="output fields.h5 (an .xdmf sidecar is written beside it)")
    p.add_argument("--kernel", choices=KERNELS, default=None, help="coarse-graining kernel (default: case cg.kernel)")
    p.add_argument("--width-d", type=flag("--width-d", like=cg["width_d"]), default=None,
                   help="kernel width w in mean grain diameters (default: case cg.width_d); "
                        "Lucy cut-off 2w, Gaussian standard deviation w cut at 3w")
    p.add_argument("--nx", type=flag("--nx", like=cg["nx"]), default=None, help="grid cells across (default: case cg.nx or continuum.nx)")
    p.add_argument("--nz", type=flag("--nz", like=cg["nz"]), default=None, help="grid cells up (default: case cg.nz or continuum.nz)")
    p.add_argument("--phase-bins", type=flag("--phase-bins", like=cg["phase_bins"]), default=None, help="phase bins (default: case cg.phase_bins)")
    p.add_argument("--transient-cycles", type=flag("--transient-cycles", like=SCHEMA["run"]["transient_cycles"]), default=None,
                   help="cycles skipped at the start (default: case run.transient_cycles)")
    p.add_argument("--case", default=None, help="case file (TOML) for an H5MD file that records none (box, drive, "
                                                "grains; another writer's trajectory)")
    p.add_argument("--radius-mm", type=flag("--radius-mm", like=SCHEMA["grains"]["diameter_mm"]), default=None, help="grain radius (mm) when the file has no radius")
    p.add_argument("--frequency", type=flag("--frequency", like=SCHEMA["drive"]["frequency_hz"]), default=None, metavar="HZ",
                   help="drive frequency for phase and cycle from the time when the file has no "
                        "observables/phase, cycle (default: the case's)")
    p.add_argument("--force", action="store_true", help="recompute even if the output is up to date")
    add_progress_flag(p)


def stage_from_args(args):
    from coarse_grain.pipeline import CoarseGrainStage

    return CoarseGrainStage(args.particles, args.out, kernel=args.kernel, width_d=args.width_d, nx=args.nx,
                            nz=args.nz, phase_bins=args.phase_bins, transient_cycles=args.transient_cycles,
                            case=args.case, radius_mm=args.radius_mm, frequency_hz=args.frequency)


def main(args) -> int:
    stage_from_args(args).run(force=args.force, progress=False if args.no_progress else None)
    return 0
