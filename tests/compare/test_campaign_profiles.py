"""The experiments' measures of the convection on synthetic fields with known answers."""
import math

import numpy as np

from granconv.fields import Grid

from compare.campaign.profiles import centre_decay, wall_layer


class _Fields:
    def __init__(self, grid, **cm):
        self.grid, self.cm = grid, cm

    def get(self, group, name):
        return self.cm[name]

    def has(self, group, name):
        return name in self.cm


def test_wall_layer_is_where_the_downflow_turns_up():
    g = Grid(40.0, 20.0, 80, 20)
    X, Z = np.meshgrid(g.x, g.z)
    jz = -np.cos(2 * np.pi * X / g.width) * np.sin(np.pi * Z / g.height)   # down at both walls, up in the middle
    r = wall_layer(_Fields(g, jz=jz), bed_height=g.height)
    assert r["wall_layers_found"] == 2 and math.isclose(r["wall_layer"], g.width / 4, rel_tol=1e-3)
    r = wall_layer(_Fields(g, jz=-jz), bed_height=g.height)                # up at the walls: no downflow layer
    assert r["wall_layer"] is None and r["wall_layers_found"] == 0


def test_centre_decay_recovers_an_exponential_depth_profile_with_its_error():
    g = Grid(30.0, 30.0, 30, 60)
    X, Z = np.meshgrid(g.x, g.z)
    bed, lam = 25.0, 6.0
    rng = np.random.default_rng(1)
    rho = np.where(Z <= bed, 0.6, 0.0)
    vz = 0.02 * np.exp(-(bed - Z) / lam)
    err = np.full(rho.shape, 2e-4)
    jz = rho * vz + err * rng.standard_normal(rho.shape)
    r = centre_decay(_Fields(g, rho=rho, jz=jz, jz_stderr=err), bed_height=bed, floor=0.05)
    assert abs(r["centre_decay"] - lam) < 3 * r["centre_decay_err"] and r["centre_decay_err"] < 0.1 * lam
    flat = centre_decay(_Fields(g, rho=rho, jz=rho * 0.02 + 0 * jz, jz_stderr=err), bed_height=bed, floor=0.05)
    assert flat["centre_decay"] is None
