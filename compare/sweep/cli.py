"""`granconv sweep SWEEP.toml --out DIR` runs a batch of cases on Dask; `--status DIR` summarises one.

The sweep file is read and every expanded case validated before anything is
written or started (bad input: one line, exit 2). Exit status 0 when every stage
that exists in this build succeeded (stages not available yet are reported as
skipped), 1 when any case failed (see the table), 130 when interrupted.
"""
from __future__ import annotations

from pathlib import Path

from granconv.errors import InputError
from granconv.schema import flag


def add_arguments(p):
    p.add_argument("sweep", nargs="?", help="sweep file (TOML): a base case plus axes; see docs/sweeps.md")
    p.add_argument("--out", help="sweep output directory (one sub-directory per case)")
    p.add_argument("--scheduler", default="local",
                   help="'local' (LocalCluster on 127.0.0.1, default), 'slurm' (dask-jobqueue), "
                        "or the address of a running scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--tls-ca-file", metavar="PEM", help="tls:// scheduler: the CA that signed the scheduler's certificate")
    p.add_argument("--tls-cert", metavar="PEM", help="tls:// scheduler: this client's certificate")
    p.add_argument("--tls-key", metavar="PEM", help="tls:// scheduler: this client's private key")
    p.add_argument("--insecure-scheduler", action="store_true",
                   help="accept a non-loopback tcp:// scheduler (plain TCP: unencrypted, unauthenticated)")
    p.add_argument("--workers", type=flag("--workers", int, 1, 4096), default=None,
                   help="local: worker processes (default: cores / engine.dem_ranks); slurm: jobs")
    p.add_argument("--keep-dumps", action="store_true", help="keep the raw LIGGGHTS dumps after ingest")
    p.add_argument("--status", metavar="DIR", help="summarise the sweep in DIR (running or finished) and exit")
    p.add_argument("--dry-run", action="store_true", help="validate and list the expanded cases, run nothing")


def run(args) -> int:
    if args.status:
        from compare.sweep.status import live_view, read_state, table

        out = Path(args.status)
        print(table(live_view(out, read_state(out))))
        return 0
    if not args.sweep:
        raise InputError("sweep: give a sweep file (granconv sweep SWEEP.toml --out DIR) or --status DIR")
    if args.workers is not None and not 1 <= args.workers <= 4096:
        raise InputError(f"--workers {args.workers} is invalid; allowed: an integer in [1, 4096]")
    from compare.sweep.file import load_sweep

    tls = {"ca_file": args.tls_ca_file, "cert": args.tls_cert, "key": args.tls_key}
    sweep = load_sweep(args.sweep)
    if args.dry_run:
        for sc in sweep.cases:
            varied = ", ".join(f"{k}={v}" for k, v in sc.varied.items())
            print(f"{sc.name}  {varied}  grains {sc.case['derived']['n_grains']}")
        print(f"{len(sweep.cases)} cases, stages: {', '.join(sweep.task_stages())}")
        return 0
    if not args.out:
        raise InputError("sweep: --out DIR is required")
    from compare.sweep.engine import run_sweep

    return run_sweep(sweep, Path(args.out), scheduler=args.scheduler, workers=args.workers,
                     keep_dumps=args.keep_dumps, tls=tls, insecure=args.insecure_scheduler)
