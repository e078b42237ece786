"""HPM-2AR shaking table (seed 002 b): 8 legs, rank-6 Jacobian, plant imperfections."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.models.stewart import load_platform
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant, MismatchSpec

WORKSPACE = np.array([0.28, 0.28, 0.18, 0.10, 0.10, 0.10])  # [m, rad] paper: +-0.28 m, +-0.18 m


@pytest.fixture(scope="module")
def table():
    return load_platform("shaking_table")


def test_eight_legs_symmetric_cylinders(table):
    assert table.n == 8
    c = table.cylinder
    assert c.symmetric and c.A1_m2 == c.A2_m2 == pytest.approx(0.0013)
    assert c.p_supply_Pa == pytest.approx(28e6)
    assert np.allclose(table.lengths(table.X0), 1.2)


def test_jacobian_rank_six_over_workspace(table):
    rng = np.random.default_rng(0)
    # translation corners of the paper's workspace, rotations within +-0.05 rad
    box = WORKSPACE * np.array([1, 1, 1, 0.5, 0.5, 0.5])
    corners = [table.X0 + box * (2 * np.array(s) - 1) for s in np.ndindex(*(2,) * 6)]
    samples = corners + [table.X0 + rng.uniform(-1, 1, 6) * box for _ in range(500)]
    worst = min(np.linalg.svd(table.jacobian_num(X), compute_uv=False)[5] for X in samples)
    assert worst > 0.3  # well away from singular everywhere in the box
    lo, hi = table.params.q_min_m, table.params.q_min_m + table.params.stroke_m
    for X in samples:
        q = table.lengths(X)
        assert np.all((q > lo) & (q < hi))


def test_accelerometer_output_matches_twist_derivative():
    # one 0.2 ms RK4 step per sample, so a finite difference of the twist is accurate
    plant = HydraulicPlatformPlant("shaking_table", dt_s=2e-4, plant_rate_hz=5000.0, mismatch=False,
                                   noise=False, accelerometers=True)
    x = plant.initial_state(np.random.default_rng(0))
    u = np.array([0.3, -0.2, 0.1, 0.0, 0.2, -0.1, 0.15, 0.05])
    for _ in range(200):
        x = plant.advance(x, u, np.zeros(6))
    t0 = plant.truth(x)
    x1 = plant.advance(x, u, np.zeros(6))
    t1 = plant.truth(x1)
    acc_fd = (t1["twist"] - t0["twist"]) / plant.dt_s
    acc_mid = 0.5 * (t0["acc"] + t1["acc"])
    assert np.allclose(acc_mid, acc_fd, atol=0.01 * np.abs(acc_fd).max() + 1e-3)
    assert plant.ny == 3 * 8 + 6


def test_imperfections_are_switchable():
    spec = MismatchSpec(null_bias_sd=0.01)
    p = HydraulicPlatformPlant("shaking_table", mismatch=spec, mismatch_seed=2, joint_error_m=0.002,
                               compiled=False)
    assert np.any(np.abs(p.u_bias) > 0)
    da = p.true_platform.params.a - p.design.params.a
    assert 0.0005 < np.std(da) < 0.005  # mm-level geometric model error
    clean = HydraulicPlatformPlant("shaking_table", mismatch=False, compiled=False)
    assert np.all(clean.u_bias == 0)
    assert np.array_equal(clean.true_platform.params.a, clean.design.params.a)
