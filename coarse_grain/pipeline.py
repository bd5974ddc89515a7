"""particles.h5 → fields.h5: stream frames, deposit, average per cycle / phase / drift, write.

One pass over the used frames in file order. Per frame: deposit volume, mass
flux and momentum flux (6 fields) with the exactly normalised kernel and mirror
walls; form the instantaneous kinetic stress σᵏ = k − j⊗j/ρ (and the contact
stress when /contacts exists); add to the running cycle sum and the phase-bin
sums. At the end of each cycle its mean goes into running moments (mean,
cycle-to-cycle standard error). Drift: each grain's displacement between frames
exactly one cycle apart at equal phase, /2π, deposited at the midpoint of the
two positions. Only one cycle of positions is ever held (for the drift pairs).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from granconv.case import load_case, validate
from granconv.errors import InputError
from granconv.fields import Grid, stream_function, vorticity, write_array, write_grid, write_var, xdmf_text
from granconv.stage import Inputs, Stage, Writer
from granconv.units import Units

from coarse_grain.contacts import NAMES as CONTACT_NAMES, ContactReader, contact_amounts
from coarse_grain.kernel_spec import KERNEL_STD, KERNELS, cutoff
from coarse_grain.particles import ParticleStore
from coarse_grain.schedule import make_schedule
from coarse_grain.stats import Moments

DEPOSIT = ("m", "jx", "jz", "kxx", "kxz", "kzz")
# per-frame quantities (index 0 must be rho for the ratio statistics)
Q_BASE = ("rho", "jx", "jz", "kxx", "kxz", "kzz", "sxx", "sxz", "szz", "str")
Q_CONTACT = ("cxx", "cxz", "czz", "ctr", "txx", "txz", "tzz", "ttr")  # contact, total = kinetic + contact
# per block of cycles and phase bin (bootstrap over cycles): mass, momentum and the stress (total when contacts exist)
PB_NAMES = {True: ("rho", "jx", "jz", "txx", "txz", "tzz"), False: ("rho", "jx", "jz", "sxx", "sxz", "szz")}
PB_OUT = ("rho", "jx", "jz", "sigma_xx", "sigma_xz", "sigma_zz")
PHASE_BLOCKS = 10  # at most this many blocks of consecutive cycles with their own phase means (bootstrap over cycles)
BLOCK_CYCLES = 6  # (even: a period-2 alternation cancels within a block) batch-means check of the standard errors when there are >= 4 blocks
WALL_TOL_RADII = 1.0  # a centre may sit up to one radius beyond a wall (overlap) before it is an error
FRAME_BLOCK = 16  # frames read and deposited at once (split over GRANCONV_THREADS cores)
CG_STAGE_VERSION = 1  # bump when the averaging changes the fields for the same particles and options


@dataclass(frozen=True)
class Options:
    kernel: str
    width_d: float
    nx: int
    nz: int
    phase_bins: int
    transient_cycles: int
    density_floor: float


def resolve_options(case: dict, kernel=None, width_d=None, nx=None, nz=None, phase_bins=None,
                    transient_cycles=None) -> Options:
    cg, d = case["cg"], case["derived"]
    o = Options(kernel or cg["kernel"],
                float(width_d if width_d is not None else cg["width_d"]),
                int(nx if nx is not None else d["cg_nx"]), int(nz if nz is not None else d["cg_nz"]),
                int(phase_bins if phase_bins is not None else d["cg_phase_bins"]),
                int(transient_cycles if transient_cycles is not None else case["run"]["transient_cycles"]),
                float(cg["density_floor"]))
    if o.kernel not in KERNELS:
        raise InputError(f"--kernel = {o.kernel!r} is invalid; allowed: one of {', '.join(KERNELS)}")
    if not math.isfinite(o.width_d) or o.width_d <= 0:
        raise InputError(f"--width-d = {o.width_d:g} is invalid; allowed: a width > 0 grain diameters")
    for name, v in (("--nx", o.nx), ("--nz", o.nz)):
        if not 2 <= v <= 4096:
            raise InputError(f"{name} = {v} is invalid; allowed: an integer in [2, 4096]")
    if not 1 <= o.phase_bins <= 1024:
        raise InputError(f"--phase-bins = {o.phase_bins} is invalid; allowed: an integer in [1, 1024]")
    if o.transient_cycles < 0:
        raise InputError(f"--transient-cycles = {o.transient_cycles} is invalid; allowed: an integer >= 0")
    return o


def check_geometry(store: ParticleStore, case: dict, o: Options) -> tuple[Grid, float, float]:
    """Grid over the box (paper units), the grain diameter d and the kernel width w; bad fits → InputError."""
    u = Units(case["drive"]["frequency_hz"])
    box = case["box"]
    W_case, H_case = u.length(box["width_mm"] * 1e-3), u.length(box["height_mm"] * 1e-3)
    W, H = store.width, store.height
    if abs(W - W_case) > 1e-3 * W_case or abs(H - H_case) > 1e-3 * H_case:
        raise InputError(f"particles.h5 {store.path}: box edges W = {W:.6g}, H = {H:.6g} do not fit the case box "
                         f"{W_case:.6g} x {H_case:.6g} (paper units); the grid cannot be placed on the box")
    grid = Grid(W, H, o.nx, o.nz)
    d = u.length(case["grains"]["diameter_mm"] * 1e-3)
    w = o.width_d * d
    c = cutoff(o.kernel, w)
    cmax = 0.5 * min(W, H)
    if c > cmax:
        raise InputError(f"--width-d = {o.width_d:g} is invalid: the {o.kernel} cut-off {c / d:.3g} d is larger than "
                         f"half the box ({cmax / d:.3g} d); allowed: width-d <= {o.width_d * cmax / c:.3g}")
    h = math.hypot(grid.dx, grid.dz)
    if c < h:
        raise InputError(f"--width-d = {o.width_d:g} is invalid for a {o.nx}x{o.nz} grid: the cut-off {c / d:.3g} d is "
                         f"below the cell diagonal {h / d:.3g} d; allowed: width-d >= {o.width_d * h / c:.3g} "
                         "or a finer grid")
    return grid, d, w


class _Accumulator:
    """Cycle sums, per-cycle moments and phase-bin moments of the per-frame quantities."""

    def __init__(self, nq: int, grid: Grid, n_bins: int, block: int = 0):
        shape = (nq, grid.nz, grid.nx)
        self.cycle_sum = np.zeros(shape)
        self.cycle_n = 0
        self.cycles = Moments(shape)
        self.phase = [Moments(shape) for _ in range(n_bins)]
        # batch means over blocks of `block` consecutive cycles: a check on cycle-to-cycle correlation
        self.block = block
        self.block_sum = np.zeros(shape) if block else None
        self.block_n = 0
        self.blocks = Moments(shape) if block else None

        self.pb_sum = None  # phase means per block of cycles, of the quantities `pb_sel`

    def track_phase_blocks(self, block_of_cycle: dict, n_blocks: int, sel: list[int]) -> None:
        self.block_of_cycle, self.pb_sel, self.pb_block = block_of_cycle, sel, 0
        self.pb_sum = np.zeros((n_blocks, len(self.phase), len(sel)) + self.cycle_sum.shape[1:])
        self.pb_n = np.zeros((n_blocks, len(self.phase)))

    def start_cycle(self, cycle: int) -> None:
        if self.pb_sum is not None:
            self.pb_block = self.block_of_cycle[cycle]

    def add(self, q: np.ndarray, b: int) -> None:
        self.cycle_sum += q
        self.cycle_n += 1
        self.phase[b].add(q)
        if self.pb_sum is not None:
            self.pb_sum[self.pb_block, b] += q[self.pb_sel]
            self.pb_n[self.pb_block, b] += 1

    def end_cycle(self) -> None:
        if self.cycle_n:
            mean = self.cycle_sum / self.cycle_n
            self.cycles.add(mean)
            if self.block:
                self.block_sum += mean
                self.block_n += 1
                if self.block_n == self.block:
                    self.blocks.add(self.block_sum / self.block)
                    self.block_sum[:] = 0.0
                    self.block_n = 0
        self.cycle_sum[:] = 0.0
        self.cycle_n = 0


@dataclass
class Averages:
    """What one pass over the frames produced: the writer's input."""
    acc: _Accumulator
    drift: Moments
    has_contacts: bool


def _frame_quantities(f: np.ndarray, contact: np.ndarray | None) -> np.ndarray:
    """Per-frame [ρ, j, k, σᵏ, tr σᵏ (, σᶜ, tr σᶜ)] from the deposited (6, nz, nx) fields."""
    rho, jx, jz, kxx, kxz, kzz = f
    safe = np.where(rho > 0, rho, 1.0)
    sxx = np.where(rho > 0, kxx - jx * jx / safe, 0.0)
    sxz = np.where(rho > 0, kxz - jx * jz / safe, 0.0)
    szz = np.where(rho > 0, kzz - jz * jz / safe, 0.0)
    parts = [rho, jx, jz, kxx, kxz, kzz, sxx, sxz, szz, sxx + szz]
    if contact is not None:
        cxx, cxz, czz = contact
        parts += [cxx, cxz, czz, cxx + czz, sxx + cxx, sxz + cxz, szz + czz, sxx + szz + cxx + czz]
    return np.stack(parts)


def _clip_to_box(store: ParticleStore, k: int, pos: np.ndarray) -> np.ndarray:
    tol = WALL_TOL_RADII * store.radius
    x, z = pos[:, 0], pos[:, 2]
    bad = (x < -tol) | (x > store.width + tol) | (z < -tol) | (z > store.height + tol)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"particles.h5 {store.path}: frame {k}, grain row {i} at (x, z) = ({x[i]:.4g}, {z[i]:.4g}) "
                         f"is outside the box [0, {store.width:.4g}] x [0, {store.height:.4g}] by more than a radius; "
                         "the grid does not fit the particles")
    return np.clip(x, 0.0, store.width), np.clip(z, 0.0, store.height)


class CoarseGrainStage(Stage):
    """particles.h5 → fields.h5 (+ .xdmf); options default to the case recorded in particles.h5."""

    name = "cg"
    version = CG_STAGE_VERSION

    def __init__(self, particles, out, *, kernel=None, width_d=None, nx=None, nz=None, phase_bins=None,
                 transient_cycles=None, log=None, case=None, radius_mm=None, frequency_hz=None):
        super().__init__(log=log)
        self.particles, self.out = Path(particles), Path(out)
        # for H5MD files of other writers: the case (path or dict), a radius, the drive frequency
        self.reader = {k: v for k, v in (("case", case), ("radius_mm", radius_mm), ("frequency_hz", frequency_hz))
                       if v is not None}
        self.requested = dict(kernel=kernel, width_d=width_d, nx=nx, nz=nz, phase_bins=phase_bins,
                              transient_cycles=transient_cycles)

    def outputs(self) -> list[Path]:
        return [self.out, self.out.with_suffix(".xdmf")]

    def declare(self) -> Inputs:
        rd = dict(self.reader)
        if "case" in rd and not isinstance(rd["case"], dict):
            rd["case"] = load_case(rd["case"])
        self.store = store = self.hold(ParticleStore(self.particles, **rd))
        self.case = validate(store.case_config, source=str(self.particles))
        self.options = resolve_options(self.case, **self.requested)
        self.grid, self.diameter, self.width = check_geometry(store, self.case, self.options)
        self.schedule = make_schedule(store.cycle, store.phase, store.time, self.options.transient_cycles,
                                      self.options.phase_bins)
        settings = {"options": asdict(self.options)}
        if self.reader:  # only for files of other writers: granconv's own keep their hashes
            settings["reader"] = {k: v for k, v in self.reader.items() if k != "case"}
        return Inputs(case=self.case, upstream={"particles": self.particles}, settings=settings)

    def _compute(self) -> Averages:
        store = self.store
        contacts = (ContactReader(store.f, store.n_frames, store.ids_static(), store.path)
                    if store.has_contacts else None)
        bar = self.progress_bar(total=int(self.schedule.frames.size), desc="cg frames", unit="frame")
        try:
            avg = _stream(store, self.grid, self.options, self.width, self.schedule, contacts, bar)
        finally:
            bar.close()
        rho_max = float(np.nanmax(avg.acc.cycles.mean()[0]))
        if not rho_max <= 1.0:
            raise InputError(f"particles.h5 {store.path}: coarse-grained solid fraction reaches {rho_max:.3g}; "
                             "allowed: ≤ 1 (positions, radii and box in inconsistent units?)")
        return avg

    def _write(self, avg: Averages, out: Writer) -> None:
        with out.h5(self.out, attrs=self.field_attrs(avg)) as f:
            write_fields(f, self.grid, self.options, self.schedule, avg)
            out.text(self.out.with_suffix(".xdmf"), xdmf_text(f, self.out.name))

    def field_attrs(self, avg: Averages) -> dict:
        """Root attributes of fields.h5 beside the provenance: kernel, averaging, what was used."""
        o, w, sched, store = self.options, self.width, self.schedule, self.store
        return {
            "kernel": o.kernel, "width_d": o.width_d, "width": w, "cutoff": cutoff(o.kernel, w),
            "kernel_std": KERNEL_STD[o.kernel] * w, "grain_diameter": self.diameter,
            "kernel_normalisation": "discrete: each particle's weights sum to 1/dA on the grid",
            "wall_treatment": "mirror images (ghost cells folded back; normal momentum and xz flux odd)",
            "density_floor": o.density_floor, "transient_cycles": o.transient_cycles, "phase_bins": o.phase_bins,
            "n_cycles_used": int(avg.acc.cycles.n), "cycles_used_first": int(sched.cycles[0]),
            "cycles_used_last": int(sched.cycles[-1]), "n_frames_used": int(sched.frames.size),
            "frames_used_first": int(sched.frames[0]), "frames_used_last": int(sched.frames[-1]),
            "frames_per_cycle": sched.frames_per_cycle,
            "cycles_skipped_incomplete": np.array(sched.skipped_incomplete, dtype=np.int64),
            "T_g_degrees_of_freedom": 2, "T_g_definition": "tr(sigma_kin)/(2 rho), in-plane components x and z",
            "upstream_particles_input_hash": store.input_hash or "", "particles_file": str(store.path),
            "n_grains": store.n, "slab_gap": store.gap,
            "stderr": "standard error from cycle-to-cycle scatter of per-cycle means (cycles assumed independent)",
            "contact_stress": "yes" if avg.has_contacts else "no (/contacts not in particles.h5)",
            **Units(self.case["drive"]["frequency_hz"]).attrs(),
        }

    def _conclude(self, avg: Averages) -> None:
        self.log(f"fields in {self.out} (+ {self.out.with_suffix('.xdmf').name})")


def run_cg(particles: str | Path, out: str | Path, *, kernel=None, width_d=None, nx=None, nz=None,
           phase_bins=None, transient_cycles=None, force=False, progress=None, log=None) -> Path:
    """Coarse-grain a particles.h5 into fields.h5 (+ .xdmf). Returns the output path."""
    stage = CoarseGrainStage(particles, out, kernel=kernel, width_d=width_d, nx=nx, nz=nz, phase_bins=phase_bins,
                             transient_cycles=transient_cycles, log=log)
    return stage.run(force=force, progress=progress).outputs[0]


def _deposited_frames(store, dep, vol, frames):
    """Read a block of frames and deposit their six fields at once (`Depositor.deposit_frames`: the
    frames split over GRANCONV_THREADS cores). Yields (frame, its (6, nz, nx) fields) in file order."""
    frs = [store.frame(k) for k in frames]
    xz = [_clip_to_box(store, k, fr.pos) for k, fr in zip(frames, frs)]
    amounts = np.empty((len(frs), store.n, len(DEPOSIT)))
    for a, fr in zip(amounts, frs):
        vx, vz = fr.vel[:, 0], fr.vel[:, 2]
        a[:, 0], a[:, 1], a[:, 2] = vol, vol * vx, vol * vz
        a[:, 3], a[:, 4], a[:, 5] = vol * vx * vx, vol * vx * vz, vol * vz * vz
    fields = dep.deposit_frames(np.stack([x for x, _ in xz]), np.stack([z for _, z in xz]), amounts)
    return zip(frs, fields)


class _Drift:
    """Lagrangian drift: grains' displacement over one cycle at equal phase, deposited at the midpoint."""

    def __init__(self, store, sched, grid, dep, vol):
        self.store, self.dep, self.vol = store, dep, vol
        self.starts = {a: b for a, b in sched.pairs}
        self.ends = {b: a for a, b in sched.pairs}
        self.pairs_per_cycle: dict[int, int] = {}
        for a, _ in sched.pairs:
            c = int(store.cycle[a])
            self.pairs_per_cycle[c] = self.pairs_per_cycle.get(c, 0) + 1
        self.cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.open: dict[int, list] = {}
        self.moments = Moments((3, grid.nz, grid.nx))

    def frame(self, k: int, fr) -> None:
        store = self.store
        if k in self.starts:
            self.cache[k] = (fr.pos[:, [0, 2]].copy(), fr.ids.copy())
        if k not in self.ends:
            return
        a = self.ends[k]
        p0, id0 = self.cache.pop(a)
        p1 = fr.pos[:, [0, 2]]
        if not np.array_equal(id0, fr.ids):  # reorder the end frame onto the start frame's ids
            order = np.argsort(fr.ids)
            p1 = p1[order][np.searchsorted(fr.ids[order], id0)]
        disp = (p1 - p0) / (2 * np.pi)
        mid = 0.5 * (p0 + p1)
        mx = np.clip(mid[:, 0], 0.0, store.width)
        mz = np.clip(mid[:, 1], 0.0, store.height)
        vol = self.vol
        g = self.dep.deposit(mx, mz, np.stack([vol, vol * disp[:, 0], vol * disp[:, 1]], axis=1))
        c0 = int(store.cycle[a])
        slot = self.open.setdefault(c0, [np.zeros_like(g), 0])
        slot[0] += g
        slot[1] += 1
        if slot[1] == self.pairs_per_cycle[c0]:
            self.moments.add(slot[0] / slot[1])
            del self.open[c0]


def _stream(store, grid, o, w, sched, contacts, bar) -> Averages:
    from coarse_grain.kernels import Depositor  # numba: imported only when there is work to do

    dep = Depositor(grid, o.kernel, w, DEPOSIT)
    cdep = Depositor(grid, o.kernel, w, CONTACT_NAMES, threads=1) if contacts else None
    vol = store.volumes / store.gap
    nq = len(Q_BASE) + (len(Q_CONTACT) if contacts else 0)
    n_cyc = len(sched.cycles)
    acc = _Accumulator(nq, grid, o.phase_bins, block=BLOCK_CYCLES if n_cyc >= 4 * BLOCK_CYCLES else 0)
    names = Q_BASE + (Q_CONTACT if contacts else ())
    per_block = -(-n_cyc // min(PHASE_BLOCKS, n_cyc))
    acc.track_phase_blocks({int(c): i // per_block for i, c in enumerate(sched.cycles)}, PHASE_BLOCKS,  # fixed memory
                           [names.index(n) for n in PB_NAMES[bool(contacts)]])
    drift = _Drift(store, sched, grid, Depositor(grid, o.kernel, w, ("m", "jx", "jz"), threads=1), vol)
    current = None
    bins = dict(zip(sched.frames.tolist(), sched.phase_bin.tolist()))
    frames = [int(k) for k in sched.frames]
    for b0 in range(0, len(frames), FRAME_BLOCK):
        for fr, fields in _deposited_frames(store, dep, vol, frames[b0:b0 + FRAME_BLOCK]):
            k = fr.index
            bar.update(1)
            if fr.cycle != current:
                if current is not None:
                    acc.end_cycle()
                current = fr.cycle
                acc.start_cycle(int(current))
            cfield = None
            if contacts:
                ci, cf, cb = contacts.frame(k)
                cx, cz, camt = contact_amounts(fr.pos, ci, cf, cb, store.gap)
                cfield = cdep.deposit(np.clip(cx, 0.0, store.width), np.clip(cz, 0.0, store.height), camt)
            acc.add(_frame_quantities(fields, cfield), bins[k])
            drift.frame(k, fr)
    acc.end_cycle()
    return Averages(acc, drift.moments, contacts is not None)


STRESS_UNITS = "solid fraction * (g/omega)^2 (stress / material density)"


def write_fields(f, grid: Grid, o: Options, sched, avg: Averages) -> None:
    """The shared field layout (granconv.fields) of one pass's averages into the open fields.h5."""
    qi = {n: i for i, n in enumerate(Q_BASE + (Q_CONTACT if avg.has_contacts else ()))}
    write_grid(f, grid)
    vx, vz = _write_cycle_mean(f, grid, qi, o.density_floor, avg)
    _write_stderr_check(f, qi, o.density_floor, avg.acc)
    _write_phase(f, qi, o, avg)
    if avg.drift.n >= 1:
        _write_drift(f, grid, o.density_floor, sched, avg.drift, vx, vz)
    f.attrs["n_drift_pairs"] = len(sched.pairs)


def _write_cycle_mean(f, grid: Grid, qi: dict, floor: float, avg: Averages):
    """Cycle means with their standard errors; returns the mean velocity (vx, vz)."""
    mom = avg.acc.cycles
    mean, se = mom.mean(), mom.stderr()
    for n in ("rho", "jx", "jz"):
        write_var(f, "cycle_mean", n, mean[qi[n]], stderr=se[qi[n]])
    vx, vx_se = mom.ratio(qi["jx"], floor)
    vz, vz_se = mom.ratio(qi["jz"], floor)
    write_var(f, "cycle_mean", "vx", vx, stderr=vx_se)
    write_var(f, "cycle_mean", "vz", vz, stderr=vz_se)
    T, T_se = mom.ratio(qi["str"], floor, 0.5)
    write_var(f, "cycle_mean", "T_g", T, stderr=T_se)
    write_var(f, "cycle_mean", "p_kin", 0.5 * mean[qi["str"]], stderr=0.5 * se[qi["str"]])
    for comp in ("xx", "xz", "zz"):
        write_var(f, "cycle_mean", f"sigma_kin_{comp}", mean[qi["s" + comp]], stderr=se[qi["s" + comp]],
                  attrs={"units": STRESS_UNITS, "long_name": f"kinetic stress {comp}, k - j j / rho per frame"})
        write_var(f, "cycle_mean", f"momentum_flux_{comp}", mean[qi["k" + comp]], stderr=se[qi["k" + comp]],
                  attrs={"units": STRESS_UNITS, "long_name": f"momentum flux sum V v v phi / gap, {comp}"})
        if avg.has_contacts:
            write_var(f, "cycle_mean", f"sigma_c_{comp}", mean[qi["c" + comp]], stderr=se[qi["c" + comp]],
                      attrs={"units": STRESS_UNITS, "long_name": f"contact stress {comp} (compression positive)"})
    if avg.has_contacts:
        write_var(f, "cycle_mean", "p_c", 0.5 * mean[qi["ctr"]], stderr=0.5 * se[qi["ctr"]],
                  attrs={"units": STRESS_UNITS})
        _write_total_stress(f, "cycle_mean", qi, mean, se)
    psi, div = stream_function(mean[qi["jx"]], mean[qi["jz"]], grid)
    write_var(f, "cycle_mean", "psi", psi)
    write_var(f, "cycle_mean", "vorticity", vorticity(vx, vz, grid))
    f["cycle_mean"].attrs["psi_relative_divergence"] = div
    f.attrs["psi_relative_divergence"] = div
    f["cycle_mean"].attrs["averaging"] = "mean over whole cycles; v, T_g are ratios of means (mass weighted)"
    return vx, vz


def _write_stderr_check(f, qi: dict, floor: float, acc: _Accumulator) -> None:
    """Ratio of batch-means (blocks of BLOCK_CYCLES cycles) to per-cycle standard errors: ≈ 1 when
    cycles are independent, > 1 when they are correlated (then the *_stderr are too small)."""
    if acc.blocks is None or acc.blocks.n < 4:
        return
    mom = acc.cycles
    ok = mom.mean()[qi["rho"]] >= floor
    for name, fi in (("rho", "rho"), ("vz", "jz"), ("vx", "jx")):
        if name == "rho":
            b, c = acc.blocks.stderr()[qi["rho"]], mom.stderr()[qi["rho"]]
        else:
            b, c = acc.blocks.ratio(qi[fi], floor)[1], mom.ratio(qi[fi], floor)[1]
        good = ok & np.isfinite(b) & np.isfinite(c) & (c > 0)
        ratio = float(np.median(b[good] / c[good])) if np.any(good) else float("nan")
        f["cycle_mean"].attrs[f"stderr_block_ratio_{name}"] = ratio
        f.attrs[f"stderr_block_ratio_{name}"] = ratio
    f.attrs["stderr_block_cycles"] = BLOCK_CYCLES


def _write_phase(f, qi: dict, o: Options, avg: Averages) -> None:
    """Phase-bin means with standard errors (one frame per bin per cycle)."""
    floor = o.density_floor
    phases = 2 * np.pi * np.arange(o.phase_bins) / o.phase_bins
    pm = [avg.acc.phase[b] for b in range(o.phase_bins)]
    pmean = np.stack([m.mean() for m in pm])
    pse = np.stack([m.stderr() for m in pm])
    for i, n in enumerate(("rho", "jx", "jz")):
        write_var(f, "phase", n, pmean[:, qi[n]], stderr=pse[:, qi[n]], phase=phases if i == 0 else None)
    for name, fi, sc in (("vx", "jx", 1.0), ("vz", "jz", 1.0), ("T_g", "str", 0.5)):
        r = [m.ratio(qi[fi], floor, sc) for m in pm]
        write_var(f, "phase", name, np.stack([a for a, _ in r]), stderr=np.stack([b for _, b in r]))
    write_var(f, "phase", "p_kin", 0.5 * pmean[:, qi["str"]], stderr=0.5 * pse[:, qi["str"]])
    if avg.has_contacts:
        write_var(f, "phase", "p_c", 0.5 * pmean[:, qi["ctr"]], stderr=0.5 * pse[:, qi["ctr"]],
                  attrs={"units": STRESS_UNITS})
        _write_total_stress(f, "phase", qi, pmean, pse, axis=1)
    _write_phase_blocks(f, avg.acc, avg.has_contacts, STRESS_UNITS)
    write_array(f, "phase", "count", np.array([m.n for m in pm], float), ("phase",))
    f["phase"].attrs["averaging"] = "bin k centred on 2 pi k / N; one frame per bin per cycle"


def _write_drift(f, grid: Grid, floor: float, sched, drift: Moments, vx, vz) -> None:
    """The stroboscopic drift and how far it is from the Eulerian mean velocity."""
    dm, dse = drift.mean(), drift.stderr()
    for i, n in enumerate(("rho", "jx", "jz")):
        write_var(f, "drift", n, dm[i], stderr=dse[i])
    dvx, dvx_se = drift.ratio(1, floor)
    dvz, dvz_se = drift.ratio(2, floor)
    write_var(f, "drift", "vx", dvx, stderr=dvx_se)
    write_var(f, "drift", "vz", dvz, stderr=dvz_se)
    dpsi, ddiv = stream_function(dm[1], dm[2], grid)
    write_var(f, "drift", "psi", dpsi)
    g = f["drift"]
    g.attrs["psi_relative_divergence"] = ddiv
    g.attrs["definition"] = ("displacement of each grain between frames one cycle apart at equal phase, "
                             "divided by 2 pi, kernel-averaged (mass weighted) at the midpoint of the two positions")
    g.attrs["n_pairs"] = len(sched.pairs)
    g.attrs["n_cycles"] = int(drift.n)
    g.attrs["max_pair_time_error"] = sched.max_pair_time_error
    both = np.isfinite(dvx) & np.isfinite(vx) & np.isfinite(dvz) & np.isfinite(vz)
    if np.any(both):
        diff = np.hypot(dvx - vx, dvz - vz)[both]
        ref = np.hypot(vx, vz)[both]
        g.attrs["rms_drift_minus_eulerian"] = float(np.sqrt(np.mean(diff**2)))
        g.attrs["rms_eulerian"] = float(np.sqrt(np.mean(ref**2)))


def _write_phase_blocks(f, acc, has_contacts, units) -> None:
    """/phase_blocks: phase means of each block of consecutive cycles (the bootstrap over cycles resamples blocks)."""
    used = acc.pb_n.sum(axis=1) > 0
    n = acc.pb_n[used]
    if not np.all(n > 0):
        return  # a block lacks a phase bin: uneven sampling, no block means
    blocks = np.flatnonzero(used)
    shape = (len(blocks),) + acc.pb_sum.shape[1:2] + acc.pb_sum.shape[3:]
    phases = {"phase": f["phase/phase"][()]}
    for k, name in enumerate(PB_OUT):
        d = np.empty(shape, np.float32)
        for i, blk in enumerate(blocks):  # one block at a time: no float64 copy of all blocks
            d[i] = acc.pb_sum[blk, :, k] / acc.pb_n[blk][:, None, None]
        write_array(f, "phase_blocks", name, d, ("block", "phase", "z", "x"), coords=phases,
                    attrs={"units": units} if name.startswith("sigma") else None,
                    encoding={"chunksizes": (1,) + shape[1:], "shuffle": True})
    write_array(f, "phase_blocks", "cycles_per_block", n[:, 0], ("block",))
    g = f["phase_blocks"]
    g.attrs["stress"] = ("total: kinetic + contact" if has_contacts else
                         "kinetic only (no /contacts in particles.h5)")
    g.attrs["layout"] = "(block, phase bin, nz, nx): means over the block's cycles, float32; blocks of consecutive cycles"


def _write_total_stress(f, group, qi, mean, se, axis=0):
    """Total stress σ = σᵏ + σᶜ (sigma_xx/xz/zz, compression positive) and total pressure p = tr σ / 2."""
    take = (lambda a, n: a[qi[n]]) if axis == 0 else (lambda a, n: a[:, qi[n]])
    for comp in ("xx", "xz", "zz"):
        write_var(f, group, f"sigma_{comp}", take(mean, "t" + comp), stderr=take(se, "t" + comp),
                  attrs={"units": STRESS_UNITS,
                         "long_name": f"total stress {comp} = kinetic + contact (compression positive)"})
    write_var(f, group, "p", 0.5 * take(mean, "ttr"), stderr=0.5 * take(se, "ttr"),
              attrs={"units": STRESS_UNITS, "long_name": "total pressure tr(sigma)/2 = p_kin + p_c (in-plane)"})
