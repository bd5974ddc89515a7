"""`make bench`: fit accuracy against cost, equation-based vs forward, side by side in one run."""
import json

import pytest

from compare.fit.twin import main


@pytest.mark.bench
def test_fit_accuracy_vs_cost(tmp_path):
    assert main(["--quick", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "bench" / "fit_quick.json").read_text())
    assert (tmp_path / "figures" / "compare_fit_accuracy_cost_quick.png").stat().st_size > 10_000
    for model in ("A", "B"):
        runs = [r for r in res["runs"] if r["model"] == model]
        eq = next(r for r in runs if r["method"] == "equation")
        fw = next(r for r in runs if r["method"] == "forward" and r["grid"] == res["n_ref"])
        e_eq, e_fw = max(eq["rel_err"].values()), max(fw["rel_err"].values())
        print(f"\nmodel {model}: equation {eq['cpu_s']:.3g} s CPU, max rel error {e_eq:.2g} | "
              f"forward {fw['cpu_s']:.3g} s CPU ({fw['cpu_s'] / max(eq['cpu_s'], 1e-9):.0f}x), "
              f"max rel error {e_fw:.2g}")
        assert e_fw < 0.01 and e_fw <= e_eq
        co = next(r for r in runs if r["method"] == "constitutive")
        e_co = max(co["rel_err"].values())
        print(f"model {model}: constitutive {co['cpu_s']:.3g} s CPU, max rel error {e_co:.2g}")
        assert e_co < 0.01  # the twin's stress obeys the model's law; tau from its momentum balance
