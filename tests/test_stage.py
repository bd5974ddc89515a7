"""The stage lifecycle (granconv.stage): skip, set-aside, atomicity on exception and kill, provenance."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from granconv.artifacts import PROVENANCE_KEYS, atomic_h5, config_hash, read_record
from granconv.case import case_config, load_case
from granconv.stage import Inputs, Stage

from tests.conftest import EXAMPLES, ROOT


class Toy(Stage):
    """Reads an upstream HDF5 artifact, writes toy.h5 (record), toy.json and toy.txt."""

    name = "toy"
    version = 3

    def __init__(self, upstream: Path, out: Path, *, scale=1.0, text="same", fail=None, pause=0.0):
        super().__init__(log=lambda m: None)
        self.upstream, self.out, self.scale, self.text, self.fail, self.pause = upstream, out, scale, text, fail, pause
        self.computed = 0

    def outputs(self):
        return [self.out / "toy.h5", self.out / "toy.json", self.out / "toy.txt"]

    def declare(self):
        return Inputs(case=load_case(EXAMPLES / "default.toml"), upstream={"particles": self.upstream},
                      settings={"scale": self.scale, "text": self.text})

    def _compute(self):
        self.computed += 1
        if self.fail == "compute":
            raise RuntimeError("compute failed")
        return np.arange(1000.0) * self.scale

    def _write(self, values, out):
        out.text(self.outputs()[2], self.text)
        out.json(self.outputs()[1], {"sum": float(values.sum())})
        with out.h5(self.outputs()[0], attrs={"extra": 1}) as f:
            for i in range(4):
                f.create_dataset(f"part{i}", data=values)
                f.flush()
                time.sleep(self.pause)
                if self.fail == "write" and i == 1:
                    raise RuntimeError("write failed")


@pytest.fixture
def upstream(tmp_path):
    p = tmp_path / "up" / "particles.h5"
    with atomic_h5(p, input_hash="1" * 64, case=case_config(load_case(EXAMPLES / "default.toml")), stage="dem") as f:
        f["x"] = [1.0]
    return p


def snapshot(d: Path) -> dict:
    """The visible files (temporaries are dot-files that nothing reads)."""
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file() and not p.name.startswith(".")}


def test_up_to_date_output_is_skipped_and_hash_is_known_without_running(tmp_path, upstream):
    out = tmp_path / "out"
    first = Toy(upstream, out).run()
    assert not first.skipped and first.result is not None
    st = Toy(upstream, out)
    assert st.input_hash() == read_record(out / "toy.h5")["input_hash"] == first.input_hash
    assert st.computed == 0  # asking the hash ran nothing
    again = st.run()
    assert again.skipped and st.computed == 0
    assert Toy(upstream, out).run(force=True).skipped is False
    (out / "toy.txt").unlink()  # a declared output missing: not up to date
    assert Toy(upstream, out).run().skipped is False


def test_other_inputs_set_aside_only_once_the_new_result_is_good(tmp_path, upstream):
    out = tmp_path / "out"
    old = Toy(upstream, out).run().input_hash
    before = snapshot(out)
    for fail in ("compute", "write"):
        with pytest.raises(RuntimeError, match=f"{fail} failed"):
            Toy(upstream, out, scale=2.0, fail=fail).run()
        assert snapshot(out) == before, "a failed run leaves the old outputs exactly as they were"
        assert not list(out.glob(".*.part")), "and no temporary files"
    new = Toy(upstream, out, scale=2.0).run()
    assert new.input_hash != old
    aside = sorted(p.name for p in out.glob("*.superseded-*"))
    # toy.txt is byte-identical to its replacement: replaced in place, not set aside
    assert aside == [f"toy.superseded-{old[:8]}.h5", f"toy.superseded-{old[:8]}.json"]
    assert (out / aside[0]).read_bytes() == before["toy.h5"]
    Toy(upstream, out, scale=3.0, text="other").run()
    assert (out / f"toy.superseded-{new.input_hash[:8]}.txt").read_text() == "same"


def test_changed_upstream_changes_the_hash(tmp_path, upstream):
    h1 = Toy(upstream, tmp_path).input_hash()
    with h5py.File(upstream, "r+") as f:
        f.attrs["input_hash"] = "2" * 64
    assert Toy(upstream, tmp_path).input_hash() != h1
    upstream.unlink()
    from granconv.errors import InputError
    with pytest.raises(InputError, match="particles"):
        Toy(upstream, tmp_path).input_hash()


def test_provenance_record_is_the_same_in_hdf5_and_json(tmp_path, upstream):
    out = tmp_path / "out"
    run = Toy(upstream, out, scale=1.5).run()
    h5rec, jsrec = read_record(out / "toy.h5"), read_record(out / "toy.json")
    assert h5rec == jsrec and set(h5rec) == set(PROVENANCE_KEYS)
    case = case_config(load_case(EXAMPLES / "default.toml"))
    assert h5rec["stage"] == "toy" and h5rec["stage_version"] == "3" and h5rec["input_hash"] == run.input_hash
    assert json.loads(h5rec["case_json"]) == json.loads(json.dumps(case)) and h5rec["case_hash"] == config_hash(case)
    assert json.loads(h5rec["upstream_json"]) == {"particles": "1" * 64}
    assert json.loads(h5rec["settings_json"]) == {"scale": 1.5, "text": "same"}
    assert h5rec["code_version"].startswith("0.")
    with h5py.File(out / "toy.h5") as f:
        assert f.attrs["extra"] == 1
    assert json.loads((out / "toy.json").read_text())["sum"] == pytest.approx(1.5 * 999 * 500)
    assert oct((out / "toy.h5").stat().st_mode & 0o777) != oct(0o600), "outputs get the normal file mode"


KILLED = """
import sys
sys.path.insert(0, {root!r})
from pathlib import Path
from tests.test_stage import Toy
Toy(Path({up!r}), Path({out!r}), scale=float(sys.argv[1]), pause=float(sys.argv[2])).run()
"""


def test_a_killed_run_leaves_no_partial_output_and_the_rerun_completes(tmp_path, upstream):
    out = tmp_path / "out"
    script = tmp_path / "killed.py"
    script.write_text(KILLED.format(root=str(ROOT), up=str(upstream), out=str(out)))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, str(script), "1", "0"], check=True, env=env)
    before = snapshot(out)
    proc = subprocess.Popen([sys.executable, str(script), "2", "0.5"], env=env)
    deadline = time.time() + 60
    while not list(out.glob(".toy.h5.*.part")) and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.6)  # inside the write, between datasets
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert list(out.glob(".toy.h5.*.part")), "the kill landed mid-write"
    assert snapshot(out) == before, "the visible outputs are the old, complete ones"
    subprocess.run([sys.executable, str(script), "2", "0"], check=True, env=env)
    assert not list(out.glob(".*.part")), "the rerun removed the killed writer's temporaries"
    with h5py.File(out / "toy.h5") as f:
        assert f["part3"][10] == 20.0
    assert read_record(out / "toy.h5")["input_hash"] == Toy(upstream, out, scale=2.0).input_hash()


@pytest.mark.skipif(not __import__("shutil").which("liggghts"), reason="LIGGGHTS not installed (make setup)")
def test_a_dem_case_runs_from_python_without_the_cli(tmp_path):
    from dem_cases import DemStage, run_dem
    from tests.test_dem import tiny_case

    case = tiny_case(tmp_path, cycles=2)
    messages = []
    path = run_dem(case, tmp_path / "run", progress=False, log=messages.append)
    assert path == tmp_path / "run" / "particles.h5"
    rec = read_record(path)
    assert rec["stage"] == "dem" and rec["input_hash"] == DemStage(case, tmp_path / "run").input_hash()
    with h5py.File(path) as f:
        assert f["particles/all/position/value"].shape[1] == 200
    assert (tmp_path / "run" / "case.toml").read_text() == case.read_text()
    assert run_dem(load_case(case), tmp_path / "run", log=messages.append) == path  # a case dict, same case
    assert "up to date" in messages[-1]
