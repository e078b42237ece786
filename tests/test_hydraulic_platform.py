"""The compiled 6-DOF hydraulic platform plant: equilibrium, step size, sensors, guard."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.protocol import Controller, StepInfo
from optctl.sim import simulate
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant


@pytest.fixture(scope="module")
def plant():
    return HydraulicPlatformPlant(mismatch=False, noise=False)


def test_rest_equilibrium(plant):
    x = plant.initial_state(np.random.default_rng(0))
    x1 = x
    for _ in range(50):
        x1 = plant.advance(x1, np.zeros(6), np.zeros(6))
    tr = plant.truth(x1)
    # only leakage moves it: < 0.2 mm in 0.1 s with the valves centred
    assert np.max(np.abs(tr["X"] - plant.design.X0)) < 2e-4
    assert np.allclose(tr["Fleg"], plant.true_platform.static_leg_forces(plant.design.X0), rtol=0.05)


def test_positive_command_extends_legs(plant):
    x = plant.initial_state(np.random.default_rng(0))
    q0 = plant.truth(x)["q"]
    for _ in range(25):
        x = plant.advance(x, np.full(6, 0.2), np.zeros(6))
    tr = plant.truth(x)
    assert np.all(tr["q"] > q0 + 1e-3) and tr["X"][2] > plant.design.X0[2]


def test_plant_rate_converged():
    """5 kHz RK4 agrees with a 20 kHz reference over an aggressive valve sequence."""
    a = HydraulicPlatformPlant(mismatch=False, noise=False, plant_rate_hz=5000.0)
    b = HydraulicPlatformPlant(mismatch=False, noise=False, plant_rate_hz=20000.0)
    rng = np.random.default_rng(1)
    xa = a.initial_state(rng)
    xb = xa.copy()
    for k in range(300):
        u = 0.6 * np.sin(2 * np.pi * 3.0 * k * 0.002 + np.arange(6))
        xa = a.advance(xa, u, np.zeros(6))
        xb = b.advance(xb, u, np.zeros(6))
    ta, tb = a.truth(xa), b.truth(xb)
    assert np.max(np.abs(ta["q"] - tb["q"])) < 1e-6  # [m]
    assert np.max(np.abs(ta["P1"] - tb["P1"])) < 2e3  # [Pa], vs ~10 MPa swings


def test_sensors_noise_quantisation_and_filter():
    # the ideal sensor chain (the imperfections' offsets and scale errors are tested apart)
    p = HydraulicPlatformPlant(mismatch=False, noise=True, load_cells=True, imperfections=False)
    rng = np.random.default_rng(2)
    x = p.initial_state(rng)
    s = p.initial_sensor_state(x)
    ys = []
    for _ in range(400):
        y, s = p.measure(x, s, rng)
        ys.append(y)
    ys = np.array(ys)
    assert ys.shape[1] == 24
    true_q = p.truth(x)["q"]
    # filtered noise: unbiased, std below the raw sensor std, but not zero
    err = ys[100:, :6] - true_q
    assert abs(err.mean()) < 2e-6
    assert 0 < err.std() < p.design.params.sensors["q_noise_m"]


def test_mismatch_is_recorded_and_seeded():
    a = HydraulicPlatformPlant(mismatch=True, mismatch_seed=3, compiled=False)
    b = HydraulicPlatformPlant(mismatch=True, mismatch_seed=3, compiled=False)
    c = HydraulicPlatformPlant(mismatch=True, mismatch_seed=4, compiled=False)
    assert a.mismatch_report == b.mismatch_report
    assert a.mismatch_report["kq_rel"] != c.mismatch_report["kq_rel"]
    assert a.true_platform.params.m_kg > a.design.params.m_kg  # heavier payload than the file


class _Push(Controller):
    """Full valve opening: drives the legs into their end stops."""

    name, dt_s, nx, ny, nr, nu, np_ = "push", 0.002, 1, 18, 1, 6, 0

    def initial_state(self, y0=None):
        return np.zeros(1)

    def default_params(self):
        return np.zeros(0)

    def step(self, state, y, ref, params=None):
        return np.ones(6), state, StepInfo(0)


def test_divergence_guard_names_time_and_quantity(plant):
    tr = simulate(plant, _Push(), np.zeros((2000, 1)), seed=0)
    assert tr.diverged
    assert "extended end stop" in tr.message and "t = " in tr.message
    assert tr.n < 2000


def test_given_null_bias_replaces_only_the_drawn_one():
    """``u_bias=``: the valves' null biases are the given ones in the constant and the
    parametric form alike; every other mismatch draw is the default plant's."""
    ub = np.linspace(-0.01, 0.01, 6)
    ref = HydraulicPlatformPlant(mismatch=True, mismatch_seed=3, compiled=False, imperfections=False)
    const = HydraulicPlatformPlant(mismatch=True, mismatch_seed=3, compiled=False, imperfections=False, u_bias=ub)
    par = HydraulicPlatformPlant(mismatch=True, mismatch_seed=3, compiled=False, imperfections=False, u_bias=ub,
                                 parametric=True)
    assert np.array_equal(const.u_bias, ub) and const.mismatch_report["u_bias"] == ub.tolist()
    assert const.mismatch_report["kq_rel"] == ref.mismatch_report["kq_rel"]
    assert not np.allclose(ref.u_bias, ub)
    x0 = ref.initial_state(np.random.default_rng(0))
    xs = {}
    for name, p in (("ref", ref), ("const", const), ("par", par)):
        x = x0.copy()
        for _ in range(100):
            x = p.advance(x, np.zeros(6), np.zeros(6))
        xs[name] = p.truth(x)["xv"]
    np.testing.assert_allclose(xs["const"], ub, rtol=1e-3, atol=1e-7)  # each spool settles on its bias
    np.testing.assert_allclose(xs["par"], xs["const"], rtol=1e-9, atol=1e-12)
    assert np.abs(xs["ref"] - ub).max() > 1e-3
    with pytest.raises(ValueError, match="u_bias"):
        HydraulicPlatformPlant(mismatch=True, compiled=False, u_bias=[0.0] * 5)
