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
import pytest

from granconv.artifacts import PROVENANCE_KEYS, config_hash, read_record
from granconv.case import case_config, load_case

from tests.helpers.cli import EXAMPLES, ROOT, run_cli
from tests.helpers.toy_stage import Toy, dem_artifact


@pytest.fixture
def upstream(tmp_path):
    return dem_artifact(tmp_path / "up" / "particles.h5")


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
    logged = []
    assert Toy(upstream, out, log=logged.append).run(force=True).skipped is False
    assert any("was made from the same inputs (a forced re-run); kept as toy.superseded-" in m for m in logged), logged
    assert not any("other inputs" in m for m in logged), logged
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
    h2 = Toy(upstream, tmp_path).input_hash()
    assert h2 != h1
    with h5py.File(upstream, "r+") as f:  # a plain file (no record) counts by its content
        del f.attrs["input_hash"]
    h3 = Toy(upstream, tmp_path).input_hash()
    assert h3 not in (h1, h2) and h3 == Toy(upstream, tmp_path).input_hash()
    upstream.unlink()
    from granconv.errors import InputError
    with pytest.raises(InputError, match="particles .*not found"):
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
from tests.helpers.toy_stage import Toy, dem_artifact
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


def test_cli_input_hash_runs_nothing_and_matches_the_written_record(tmp_path):
    case = tmp_path / "c.toml"
    case.write_text("name = 'h'\n[box]\nwidth_mm = 4.0\nheight_mm = 4.0\ngap_mm = 1.2\n[grains]\ndiameter_mm = 1.0\n"
                    "[fill]\nn_grains = 10\n[drive]\ngamma = 1.2\nfrequency_hz = 5\n"
                    "[continuum]\nnx = 8\nnz = 8\ncycles = 1\naverage_cycles = 1\n")
    asked = run_cli("solve", "A", case, "--out", tmp_path / "run", "--input-hash")
    assert asked.returncode == 0, asked.stderr
    assert not (tmp_path / "run").exists(), "asking the hash writes nothing"
    run = run_cli("solve", "A", case, "--out", tmp_path / "run", "--quiet")
    assert run.returncode == 0, run.stderr
    assert read_record(tmp_path / "run" / "solution_A.h5")["input_hash"] == asked.stdout.split()[-1]
    other = run_cli("solve", "A", case, "--out", tmp_path / "run", "--cycles", "2", "--input-hash")
    assert other.stdout.split()[-1] != asked.stdout.split()[-1]
