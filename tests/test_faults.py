"""Closed-loop fault injection (:mod:`optctl.sim.faults`) on the 6-leg hydraulic platform.

Every case runs the seed-001 cascade (:func:`optctl.laws.cascade.build_cascade_law`:
Kalman velocity, DOB, sliding outer loop, force inner loop; gains lam = 10 /s,
phi = 0.03 m/s, ki = 300 /s from the seed-001 tuning grid, design mass = the leg's
share of the moving mass) on the mismatched ``zju6dof`` plant tracking a 50 mm, 0.5 Hz
heave (0.2 s fade-in) for 1 s, and asserts the outcome ``docs/faults.md`` states for
the fault, from physics: bounded (below a bound derived from the fault), a status raised
(by the law or the divergence guard), or a safe hold. Each case also checks the fault
took effect (a test that cannot fail proves nothing).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.laws.cascade import build_cascade_law
from optctl.protocol import Status
from optctl.sim import Fault, FaultyPlant, Plant, simulate
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant
from optctl.sim.reference import SineAxis, joint_reference, sine_pose_trajectory

DT = 0.002
T_S = 1.0
T0 = 0.4  # [s] fault onset
GAINS = {"lam_per_s": 10.0, "phi_m_s": 0.03, "ki_per_s": 300.0}


class Setup:
    def __init__(self) -> None:
        self.plant = HydraulicPlatformPlant("zju6dof", dt_s=DT, mismatch=True, mismatch_seed=0)
        d = self.plant.design
        t = np.arange(int(round(T_S / DT))) * DT
        X, Xd, Xdd = sine_pose_trajectory(d.X0, [SineAxis(axis=2, amplitude=0.050, freq_hz=0.5)], t, ramp_s=0.2)
        self.ref = joint_reference(d, X, Xd, Xdd)
        self.law = build_cascade_law(d, dob=True, velocity="kalman").compiled()
        p = self.law.default_params()
        g = dict(GAINS, m_kg=float(d.params.m_rod_kg + d.params.m_kg / d.n))
        for k, v in g.items():
            p[self.law.param_names.index(k)] = v
        self.p = p
        self.healthy = self.run([])
        c = self.plant.cylinders[0]
        # no-load speed of a leg at full opening: kq sqrt(ps - pr) / A1 [m/s]
        self.v_max = max(cy.kq for cy in self.plant.cylinders) * math.sqrt(c.p_supply_Pa - c.p_return_Pa) / c.A1_m2

    def run(self, faults):
        return simulate(FaultyPlant(self.plant, faults), self.law, self.ref, seed=0, params=self.p)

    @staticmethod
    def err(tr) -> np.ndarray:
        return tr.ref[:, :6] - tr.truth["q"]

    def ref_travel(self, t0: float, t1: float) -> float:
        """Largest distance any leg reference moves away from its value at ``t0`` before ``t1`` [m]."""
        k0, k1 = int(round(t0 / DT)), int(round(t1 / DT))
        q = self.ref[k0:k1, :6]
        return float(np.abs(q - q[0]).max())


@pytest.fixture(scope="module")
def S() -> Setup:
    return Setup()


def _window(tr, t0, t1=math.inf):
    return (tr.t_s >= t0 - 1e-9) & (tr.t_s < t1 - 1e-9)


def test_healthy_wrapper_is_the_plant_and_tracks(S):
    """No fault: the wrapper reproduces the fused compiled loop bit for bit, and the
    healthy error after the fade-in is the reference every bound below builds on."""
    direct = simulate(S.plant, S.law, S.ref, seed=0, params=S.p)
    tr = S.healthy
    assert not tr.diverged
    np.testing.assert_array_equal(tr.u, direct.u)
    np.testing.assert_array_equal(tr.truth["q"], direct.truth["q"])
    assert np.all(tr.status == Status.OK)
    e = np.abs(S.err(tr)[_window(tr, 0.3)]).max()
    assert e < 3e-3  # measured 1.8 mm


def test_sensor_dropout_100ms_stays_bounded_and_recovers(S):
    """Leg-1 length transducer drops out for 100 ms (held value). Expected: during the
    hold the error is bounded by what a frozen leg would do — the healthy error plus
    the distance the reference travels during the hold; when the samples return the
    reading jumps by what the leg moved unseen, the law re-acquires without losing the
    trajectory (error below the 50 mm motion amplitude) and is back within the healthy
    bound 0.4 s later."""
    tr = S.run([Fault("sensor_dropout", T0, T0 + 0.1, channel=0)])
    assert not tr.diverged
    hold = _window(tr, T0, T0 + 0.1)
    held = tr.y[hold, 0]
    assert np.all(held == held[0])  # the controller saw one held value
    assert np.all(tr.truth["fault_active"][hold, 0] == 1.0)
    assert np.all(tr.truth["fault_active"][~hold, 0] == 0.0)
    e = np.abs(S.err(tr)[:, 0])
    e_h = np.abs(S.err(S.healthy)[_window(tr, 0.3), 0]).max()
    assert 3 * e_h < e[hold].max() <= e_h + S.ref_travel(T0, T0 + 0.1)  # measured 1.95, bound 2.7 mm
    assert e[_window(tr, T0 + 0.1, T0 + 0.4)].max() < 0.050  # re-acquisition transient, measured 13.6 mm
    assert e[_window(tr, T0 + 0.5)].max() < 3e-3


def test_noisy_transducer_stays_bounded(S):
    """Leg-1 length noise 100x the transducer's (sigma = 1 mm) from t = 0.3 s. Expected:
    bounded — no divergence, no status raised (the noise does not drive the force
    demand into its supply limit), the trajectory is kept (error below the 50 mm
    motion amplitude). Finding (docs/faults.md): the noise is *not* attenuated; the
    true leg deviates by ~1.1 sigma RMS, above the 0.84 sigma a first-order loop
    limited by the valve bandwidth would pass (sigma sqrt(omega_v dt / 2)): the noise
    enters through the velocity estimate and the force loop. The 2 sigma ceiling below
    is empirical (measured x 1.8), a regression guard, not physics."""
    sigma = 1e-3
    tr = S.run([Fault("sensor_noise", 0.3, channel=0, magnitude=sigma, seed=3)])
    assert not tr.diverged
    m = _window(tr, 0.3)
    d_meas = (tr.y[m, 0] - tr.truth["q"][m, 0]) - (S.healthy.y[m, 0] - S.healthy.truth["q"][m, 0])
    assert 0.8 * sigma < np.std(d_meas) < 1.2 * sigma  # the fault is what it says
    assert np.all(tr.status == Status.OK)
    assert np.abs(S.err(tr)[m]).max() < 0.050
    d_q = tr.truth["q"][m, 0] - S.healthy.truth["q"][m, 0]  # what the noise did to the true leg
    assert 0.3 * sigma < np.sqrt(np.mean(d_q**2)) < 2 * sigma


def test_stuck_transducer_raises_saturation(S):
    """Leg-1 length transducer stuck at the retracted-end reading (a rail failure,
    250 mm below the true length). Expected: the law raises SATURATED within 10 ms
    (its force demand exceeds what the supply can give), its command stays finite and
    within the valve limit; the other five legs hold the platform kinematically, so
    the leg moves but the run is not lost within 0.6 s."""
    tr = S.run([Fault("sensor_stuck", T0, channel=0, magnitude=S.plant.q_min_m)])
    m = _window(tr, T0)
    st = tr.status[m]
    assert np.any(st[:5] == Status.SATURATED)
    assert np.all(np.isfinite(tr.u)) and np.abs(tr.u).max() <= 1.0
    assert np.all(tr.y[m, 0] == S.plant.q_min_m)
    assert not tr.diverged
    assert np.abs(S.err(tr)[m, 0]).max() > 10 * np.abs(S.err(S.healthy)[m, 0]).max()


def test_nan_pressure_raises_nonfinite_and_holds_safely(S):
    """Leg-1 cap-side pressure reads NaN for 100 ms (broken wire). Expected: the law
    raises E_NONFINITE on exactly those samples and keeps a finite command within the
    valve limit (safe hold: the law does not run on the bad sample); during the hold
    the error grows at most as the reference moves away from held legs; afterwards the
    law re-acquires (status >= 0, error below the 50 mm motion amplitude) and is back
    within the healthy bound 0.4 s later."""
    tr = S.run([Fault("sensor_nan", T0, T0 + 0.1, channel=6)])
    assert not tr.diverged
    w = _window(tr, T0, T0 + 0.1)
    assert np.all(tr.status[w] == Status.E_NONFINITE)
    assert np.all(tr.status[~w] >= 0)
    assert np.all(np.isfinite(tr.u)) and np.abs(tr.u).max() <= 1.0
    e = np.abs(S.err(tr))
    e_h = np.abs(S.err(S.healthy)[_window(tr, 0.3)]).max()
    assert e[w].max() <= e_h + S.ref_travel(T0, T0 + 0.1)  # measured 2.0 mm, bound 4.0 mm
    assert e[_window(tr, T0 + 0.1, T0 + 0.4)].max() < 0.050  # re-acquisition, measured 14.4 mm
    assert e[_window(tr, T0 + 0.5)].max() < 3e-3


def test_valve_stuck_at_20_percent_is_bounded_by_its_flow(S):
    """Leg-1 spool seizes at +20 % opening for 200 ms. Expected: the leg extends beyond
    its reference (positive opening extends) but no further than the stuck opening's
    flow and the oil's compressibility allow: |e| <= healthy + reference travel +
    0.2 kq sqrt(ps) / A1 (T + 2 zeta / omega_v) (flow until the freed spool recloses)
    + V1 ps / (beta A1) (volume released if chamber 1 decompresses fully); it recovers
    once the spool frees."""
    T = 0.2
    tr = S.run([Fault("valve_stuck", T0, T0 + T, channel=0, magnitude=0.2)])
    assert not tr.diverged
    w = _window(tr, T0 + 0.004, T0 + T)
    assert np.allclose(tr.truth["xv"][w, 0], 0.2)  # the spool stays where it seized
    e = S.err(tr)[:, 0]
    e_h = np.abs(S.err(S.healthy)[_window(tr, 0.3), 0]).max()
    win = _window(tr, T0, T0 + T + 0.1)
    assert e[win].min() < -10 * e_h  # leg longer than its reference: extended
    c = S.plant.cylinders[0]
    kq = max(cy.kq for cy in S.plant.cylinders)
    flow = 0.2 * kq * math.sqrt(c.p_supply_Pa) / c.A1_m2 * (T + 2 * c.zeta_v / c.omega_v_rad_s)
    V1 = c.V10_m3 + c.A1_m2 * c.stroke_m
    compress = V1 * c.p_supply_Pa / (min(cy.beta_e_Pa for cy in S.plant.cylinders) * c.A1_m2)
    assert np.abs(e[win]).max() <= e_h + S.ref_travel(T0, T0 + T) + flow + compress  # 29.6 <= 41 mm
    # recovering: the last 50 ms within 5 mm (measured 4.0 mm at t = 0.9 s, still closing)
    assert np.abs(S.err(tr)[_window(tr, T_S - 0.05)]).max() < 5e-3


def test_supply_loss_to_half_stays_bounded(S):
    """Supply pressure drops to 50 % at t = 0.4 s (permanent). Expected: the reference
    stays feasible (force capacity A1 ps/2 = 22 kN >> 3 kN load, speed capacity
    v_max / sqrt(2) = 0.44 m/s > 0.23 m/s reference), so the loop stays bounded below the
    50 mm motion amplitude; no chamber exceeds the reduced supply once the transient
    has passed; tracking degrades (the law's force loop assumes the design pressure)."""
    tr = S.run([Fault("supply_loss", T0, magnitude=0.5)])
    assert not tr.diverged
    ps = S.plant.cylinders[0].p_supply_Pa
    m = _window(tr, T0 + 0.1)
    assert max(tr.truth["P1"][m].max(), tr.truth["P2"][m].max()) <= 0.5 * ps * 1.02
    assert S.healthy.truth["P1"][m].max() > 0.5 * ps * 0.95  # the healthy run needs the full supply
    e = np.abs(S.err(tr)[_window(tr, T0)]).max()
    assert 3e-3 < e < 0.050  # measured 24.7 mm


def test_leg_losing_force_is_stopped_by_the_guard(S):
    """Leg 1 loses its force at t = 0.2 s (chambers cross-connected, C = 1e-9 m^3/(s Pa),
    the seed-002b failure). A 6-leg platform has no redundant leg: the pose cannot be
    held. Expected: the law raises SATURATED before the end, and the divergence guard
    stops the run naming leg 1 at an end stop after the onset."""
    tr = S.run([Fault("leg_bypass", 0.2, channel=0, magnitude=1e-9)])
    assert tr.diverged and "leg 1 hit its" in tr.message
    t_div = float(tr.message.split("t = ")[1].split(" s")[0])
    # the leg cannot cross half its stroke faster than its no-load speed
    assert t_div >= 0.2 + (S.plant.q_max_m - S.plant.q_min_m) / 2 / S.v_max - 0.3
    assert np.any(tr.status[_window(tr, 0.2)] == Status.SATURATED)
    assert np.all(np.isfinite(tr.u))


def test_fault_schedule_is_validated():
    with pytest.raises(ConfigError, match="unknown"):
        Fault("sensor_melt", 0.1)
    with pytest.raises(ConfigError, match="end_s"):
        Fault("sensor_dropout", 0.5, 0.4)
    with pytest.raises(ConfigError, match="no magnitude"):
        Fault("sensor_dropout", 0.1, 0.2, magnitude=1.0)
    with pytest.raises(ConfigError, match=r"\[-1, 1\]"):
        Fault("valve_stuck", 0.1, magnitude=1.5)
    with pytest.raises(ConfigError, match=r"\(0, 1\]"):
        Fault("supply_loss", 0.1, magnitude=0.0)
    with pytest.raises(ConfigError, match="finite"):
        Fault("sensor_stuck", 0.1, magnitude=math.nan)


class _Integrator(Plant):
    """A one-state plant without plant-fault inputs: x+ = x + dt u, y = x."""

    dt_s, nu, nw, ny = 0.01, 1, 1, 1

    def initial_state(self, rng):
        return np.zeros(1)

    def initial_sensor_state(self, x0):
        return np.zeros(0)

    def advance(self, x, u, w):
        return x + self.dt_s * np.asarray(u)

    def measure(self, x, s, rng):
        return x.copy(), s

    def truth(self, x):
        return {"x": x.copy()}


def test_plant_faults_need_plant_fault_inputs(S):
    with pytest.raises(ConfigError, match="out of range"):
        FaultyPlant(S.plant, [Fault("valve_stuck", 0.1, channel=6, magnitude=0.1)])
    with pytest.raises(ConfigError, match="out of range"):
        FaultyPlant(S.plant, [Fault("sensor_nan", 0.1, channel=S.plant.ny)])
    with pytest.raises(ConfigError, match="sensor faults only"):
        FaultyPlant(_Integrator(), [Fault("supply_loss", 0.1, magnitude=0.5)])


def test_sensor_faults_on_any_plant():
    """Sensor faults need nothing from the plant: dropout holds, stuck reads its value."""
    fp = FaultyPlant(_Integrator(), [Fault("sensor_dropout", 0.05, 0.1), Fault("sensor_stuck", 0.2, 0.3, magnitude=-1.0)])
    rng = np.random.default_rng(0)
    x = fp.initial_state(rng)
    s = fp.initial_sensor_state(x)
    ys = []
    for _ in range(40):
        y, s = fp.measure(x, s, rng)
        ys.append(float(y[0]))
        x = fp.advance(x, np.ones(1), np.zeros(1))
    ys = np.array(ys)
    np.testing.assert_allclose(ys[:5], 0.01 * np.arange(5))
    assert np.all(ys[5:10] == ys[4])  # held
    np.testing.assert_allclose(ys[10:20], 0.01 * np.arange(10, 20))  # recovered
    assert np.all(ys[20:30] == -1.0) and ys[30] == pytest.approx(0.30)
    assert fp.time_of(x) == pytest.approx(0.40)
