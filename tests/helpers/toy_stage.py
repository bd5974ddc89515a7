"""A toy stage for the lifecycle tests: one upstream artifact, three outputs, slow writes on request."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from granconv.artifacts import atomic_h5
from granconv.case import case_config, load_case
from granconv.stage import Inputs, Stage

from tests.helpers.cli import EXAMPLES


class Toy(Stage):
    """Reads an upstream HDF5 artifact, writes toy.h5 (record), toy.json and toy.txt."""

    name = "toy"
    version = 3

    def __init__(self, upstream: Path, out: Path, *, scale=1.0, text="same", fail=None, pause=0.0, log=None):
        super().__init__(log=log or (lambda m: None))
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


def dem_artifact(path: Path) -> Path:
    """A tiny particles.h5 as the dem stage would record it (the toy stage's upstream)."""
    with atomic_h5(path, input_hash="1" * 64, case=case_config(load_case(EXAMPLES / "default.toml")), stage="dem") as f:
        f["x"] = [1.0]
    return path
