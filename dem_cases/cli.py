"""`granconv dem CASE.toml --out CASE_DIR`: one case → a LIGGGHTS vibrated bed → CASE_DIR/particles.h5.

Arguments only; the stage is `dem_cases.stage.DemStage` (Python: `dem_cases.run_dem`).
"""
from __future__ import annotations

import os

from granconv.progress import add_flag as add_progress_flag


def add_arguments(p) -> None:
    from granconv.schema import flag

    p.add_argument("case", help="case file (TOML)")
    p.add_argument("--out", required=True, help="case directory (gets case.toml, dem/, particles.h5)")
    p.add_argument("--np", type=flag("--np", int, 1, 256), default=1, help="MPI ranks for LIGGGHTS (mpirun -np N); default 1")
    p.add_argument("--keep-dumps", action="store_true", help="keep the LIGGGHTS text dumps after ingest")
    p.add_argument("--force", action="store_true", help="rerun even if particles.h5 is up to date")
    p.add_argument("--walls", choices=("primitive", "mesh"), default=None,
                   help="box frame: primitive planes (default; fast) or the lab frame's six meshes (then the box "
                        "and lab runs of a case settle to the same packing); the lab frame always uses meshes")
    add_progress_flag(p)
    p.add_argument("--author", help="author recorded in particles.h5 (/h5md/author/name); default "
                                    "$GRANCONV_AUTHOR, else the login name")


def stage_from_args(args):
    from dem_cases.stage import DemStage

    return DemStage(args.case, args.out, np=args.np, keep_dumps=args.keep_dumps, walls=args.walls)


def main(args) -> int:
    if args.author:  # read by the H5MD writer (dem_cases.ingest.h5md_author); not part of the input hash
        os.environ["GRANCONV_AUTHOR"] = args.author
    stage_from_args(args).run(force=args.force, progress=False if args.no_progress else None)
    return 0
