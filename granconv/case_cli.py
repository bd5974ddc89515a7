"""`granconv case CASE.toml`: validate a case and print what follows from it (geometry mapping, units)."""
from __future__ import annotations

import json

from granconv.case import case_config, load_case
from granconv.artifacts import config_hash


def add_arguments(p):
    p.add_argument("case", help="case file (TOML)")
    p.add_argument("--json", action="store_true", help="print the full validated case as JSON")


def run(args) -> int:
    case = load_case(args.case)
    if args.json:
        print(json.dumps(case, indent=2, sort_keys=True))
        return 0
    d = case["derived"]
    print(f"case {case['name']}  hash {config_hash(case_config(case))[:12]}")
    print(f"  grains {d['n_grains']}, settled bed {d['bed_height_mm']:.1f} mm, "
          f"bed aspect ratio (height/width) {d['aspect_ratio_bed']:.3f}")
    print(f"  paper units: length {d['unit_length_m'] * 1e3:.4g} mm, time {d['unit_time_s'] * 1e3:.4g} ms, "
          f"velocity {d['unit_velocity_m_per_s'] * 1e3:.4g} mm/s")
    print(f"  continuum box {d['continuum_width']:.4g} x {d['continuum_height']:.4g} "
          f"(height = {case['continuum']['height']}), mean solid fraction {d['mean_density']:.4g}")
    return 0
