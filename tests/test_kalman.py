"""Kalman velocity estimator (filterpy and CasADi) vs the seeds' differentiation + LPF."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.estimators.differentiator import build_differentiator_law
from optctl.estimators.kalman import (
    KalmanVelocityEstimator,
    build_kalman_law,
    measurement_variance,
    steady_state_gain,
)
from optctl.protocol import Status, StepInfo

DT = 0.002  # [s]
SIGMA = 1e-5  # [m] sensor noise
QUANT = 5e-6  # [m] quantisation step


def _signal(n_steps: int, seed: int = 3):
    t = np.arange(n_steps) * DT
    q = 1.2 + 0.05 * np.sin(2 * np.pi * 0.5 * t) + 0.01 * np.sin(2 * np.pi * 2.0 * t + 0.3)
    v = 0.05 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t) + 0.01 * 4 * np.pi * np.cos(
        2 * np.pi * 2.0 * t + 0.3
    )
    rng = np.random.default_rng(seed)
    z = QUANT * np.round((q + SIGMA * rng.standard_normal(n_steps)) / QUANT)
    return t, q, v, z


def _velocity(law, z, params=None, v_slot=1):
    x = law.initial_state(z[:1])
    out = np.empty(len(z))
    for k, zk in enumerate(z):
        u, x, info = law.step(x, np.array([zk]), np.zeros(0), params)
        out[k] = u[v_slot]
    return out


def test_casadi_filter_equals_filterpy():
    _, _, _, z = _signal(400)
    R = measurement_variance(SIGMA, QUANT)
    fp = KalmanVelocityEstimator(1, DT, q_jerk=50.0, R_m2=R)
    cs = build_kalman_law(1, DT, q_jerk=50.0, R_m2=R)
    x1, x2 = fp.initial_state(z[:1]), cs.initial_state(z[:1])
    for zk in z:
        u1, x1, _ = fp.step(x1, np.array([zk]), np.zeros(0))
        u2, x2, _ = cs.step(x2, np.array([zk]), np.zeros(0))
        np.testing.assert_allclose(u2, u1, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x2, x1, rtol=1e-8, atol=1e-14)


def test_time_varying_gain_converges_to_dare_gain():
    R = measurement_variance(SIGMA, QUANT)
    law = build_kalman_law(1, DT, q_jerk=50.0, R_m2=R)
    x = law.initial_state(np.array([1.0]))
    for _ in range(3000):
        _, x, _ = law.step(x, np.array([1.0]), np.zeros(0))
    P = x[3:].reshape(3, 3, order="F")
    # posterior P -> prior = F P F' + Q, K = Pp H' / (H Pp H' + R)
    from optctl.estimators.kalman import const_accel_model

    F, Q = const_accel_model(DT, 50.0)
    Pp = F @ P @ F.T + Q
    K = Pp[:, 0] / (Pp[0, 0] + R)
    np.testing.assert_allclose(K, steady_state_gain(DT, 50.0, R), rtol=1e-6)


def test_kalman_beats_best_tuned_diff_lpf_on_rms_velocity():
    """Both tuned by grid search on the same noisy, quantised signal (seed 3)."""
    t, q, v, z = _signal(2500)
    skip = 250  # 0.5 s transient
    R = measurement_variance(SIGMA, QUANT)
    kf = build_kalman_law(1, DT, q_jerk=1.0, R_m2=R)
    dl = build_differentiator_law(1, DT)
    rms = lambda e: float(np.sqrt(np.mean(e[skip:] ** 2)))  # noqa: E731
    kf_rms = {qj: rms(_velocity(kf, z, np.array([qj, R])) - v) for qj in (1e-1, 1e0, 1e1, 1e2, 1e3)}
    dl_rms = {wc: rms(_velocity(dl, z, np.array([wc, 50.0])) - v) for wc in (20.0, 40.0, 80.0, 160.0, 320.0, 640.0, 1280.0)}
    best_kf, best_dl = min(kf_rms.values()), min(dl_rms.values())
    v_rms = rms(v)
    # both estimators are usable: error a few % of the velocity RMS
    assert best_dl < 0.1 * v_rms
    assert best_kf < 0.1 * v_rms
    # the model-based filter is better than the best first-order LPF
    assert best_kf < 0.9 * best_dl, (kf_rms, dl_rms)
    print("rms velocity error [m/s]: kalman", kf_rms, "diff+lpf", dl_rms)
    # the optimum is interior in both grids (the comparison is not an artefact of the grid)
    assert min(kf_rms, key=kf_rms.get) not in (1e-1, 1e3)
    assert min(dl_rms, key=dl_rms.get) not in (20.0, 1280.0)


def test_nonfinite_measurement_predicts_only():
    R = measurement_variance(SIGMA, QUANT)
    claw = build_kalman_law(2, DT, R_m2=R)
    # CasadiLaw.step applies the generated C's bad-input policy (input checked before
    # the graph runs: state and last command held, E_NONFINITE); the graph's own
    # predict-only branch is what the raw function (and the numpy class) computes
    x = claw.initial_state(np.array([1.0, 1.0]))
    x[1] = 0.1
    _, xn, info = claw.step(x, np.array([np.nan, 1.0]), np.zeros(0))
    assert info.status == Status.E_NONFINITE and np.array_equal(xn, x)

    class _Graph:  # the law's function called directly
        initial_state = claw.initial_state

        @staticmethod
        def step(x, y, r):
            u, xn, st, dg = (np.asarray(a, float).reshape(-1) for a in claw.function(x, y, r, claw.default_params()))
            return u, xn, StepInfo(int(st[0]), dg)

    for law in (_Graph, KalmanVelocityEstimator(2, DT, R_m2=R)):
        x = law.initial_state(np.array([1.0, 1.0]))
        x[1] = 0.1  # leg 0 moving at 0.1 m/s
        u, xn, info = law.step(x, np.array([np.nan, 1.0]), np.zeros(0))
        assert info.status == Status.HELD
        assert np.all(np.isfinite(u)) and np.all(np.isfinite(xn))
        assert u[0] == pytest.approx(1.0 + 0.1 * DT)
