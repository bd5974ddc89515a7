"""Where model C's explicit step goes: integrate in 1/8-period chunks from the bed at rest and print
after each the steps taken, the advective (+ cooling) and diffusive rates, and ν, T at the fastest cell.

    python studies/model_c_vs_dem/probe_dt.py CASE.toml GAMMA CHUNKS NX NZ   # GAMMA: unused for a file
    python studies/model_c_vs_dem/probe_dt.py tiny 0.8 24 8 12              # the 4 × 4 test box
"""
import math, os, sys, time
import numpy as np
from granconv.case import validate, load_case
from continuum.api import build
from continuum.fv.initial import initial_state
from continuum.fv.timeloop import integrate

U5 = 9.81 / (2 * math.pi * 5.0) ** 2 * 1000
which, gamma, nchunks, nx, nz = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
if which == "tiny":
    case = validate({"name": "c_tiny", "drive": {"gamma": gamma, "frequency_hz": 5.0},
                     "box": {"width_mm": 4 * U5, "height_mm": 4 * U5, "gap_mm": 1.2},
                     "grains": {"diameter_mm": 1.0}, "fill": {"layers": 10.0},
                     "continuum": {"mean_density": 0.3, "nx": nx, "nz": nz, "cycles": 1, "average_cycles": 1}}, source="t")
else:
    case = load_case(which)
m, grid, scheme, stepper = build(case, "C", nx=nx, nz=nz)
U = initial_state(m, grid, float(case["derived"]["mean_density"]), 0.0, periodic=False)
knu = m.values["area_fraction_per_density"]; t = 0.0; nph = 8; total = 0
print(f"{which} gamma {gamma} {nx}x{nz}: load {os.getloadavg()[0]:.1f} knu {knu:.3f} sigma {m.values['diameter']:.3g}", flush=True)
c0 = time.process_time()
for k in range(nchunks):
    try:
        res = integrate(scheme, stepper, U, cycles=1 / nph, average_cycles=0, phase_bins=nph, t0=t)
    except Exception as e:
        print(f"  STOP at chunk {k}: {type(e).__name__}: {str(e)[:300]}", flush=True); break
    U, t = res.U, t + 2 * math.pi / nph
    steps = res.stats.get("steps"); total += steps
    rate, kk, ii, code = scheme.scan(U)
    r = U[0]; T = scheme.averaged(U)[4] / r  # thermal part (the elastic energy is not temperature)
    print(f"  t/2pi {t/2/math.pi:.3f} steps {steps} (total {total}, cpu {time.process_time()-c0:.1f}s) adv {rate:.3g} "
          f"diff {scheme._diff_rate:.3g} fastest cell nu {knu*r[kk,ii]:.4f} T {T[kk,ii]:.3g}  nu_max {knu*r.max():.4f} "
          f"T_min {T.min():.3g} load {os.getloadavg()[0]:.1f}", flush=True)
