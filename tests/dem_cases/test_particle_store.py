"""The particle store's frame datasets: written without a compression filter (measured faster to
read, tests/coarse_grain/bench_cg.py) and still opened by MDAnalysis' H5MD reader and by ParticleStore's layout."""
import h5py
import numpy as np

from granconv.units import Units

from dem_cases.ingest import FRAME_COMPRESSION, _write_layout


def _store(path, F=4, N=5):
    arr = {"step": np.arange(F) * 10, "time": np.arange(F) * 0.5, "phase": np.zeros(F), "cycle": np.arange(F),
           "plate_z": np.zeros(F), "box_edges": np.array([3.0, 0.5, 4.0])}
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 1, (F, N, 3))
    with h5py.File(path, "w") as f:
        pos_ds, vel_ds = _write_layout(f, arr, N, "test", Units(25.0))
        for k in range(F):
            pos_ds[k] = pos[k]
            vel_ds[k] = -pos[k]
        f["particles/all"].create_dataset("id", data=np.arange(N))
        f["particles/all"].create_dataset("radius", data=np.full(N, 0.1))
    return pos


def test_frame_datasets_have_the_measured_filter_and_open_in_mdanalysis(tmp_path):
    import MDAnalysis as mda

    pos = _store(tmp_path / "p.h5")
    with h5py.File(tmp_path / "p.h5") as f:
        for name in ("position", "velocity"):
            ds = f[f"particles/all/{name}/value"]
            assert ds.compression == FRAME_COMPRESSION.get("compression")
            assert ds.chunks == (1, pos.shape[1], 3)
    u = mda.Universe.empty(pos.shape[1], trajectory=False)
    u.load_new(str(tmp_path / "p.h5"), format="H5MD", convert_units=False)
    assert len(u.trajectory) == len(pos)
    for k, ts in enumerate(u.trajectory):
        assert np.array_equal(ts.positions, pos[k].astype(np.float32))
        assert np.array_equal(ts.velocities, (-pos[k]).astype(np.float32))
