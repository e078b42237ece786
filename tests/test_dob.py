"""Nonlinear disturbance observer (seed 001, eqs. 18-25): convergence rate and guards."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.estimators.dob import build_dob_law, dob_gains
from optctl.protocol import Status

DT = 0.002  # [s] 500 Hz, as the paper
KO = 60.0  # [1/s] paper gain
M = 25.0  # [kg] design mass


def _run_mass(law, Fd, Fp_of_t, substeps, n_steps, v0=0.0):
    """Mass m x'' = Fp - Fd integrated exactly per substep; Fp sampled at each substep."""
    h = DT / substeps
    v = v0
    x = law.initial_state(np.array([v, Fd + 500.0]))  # wrong initial estimate: e_d(0) = -500 N
    errs = []
    for k in range(n_steps):
        t = k * DT
        Fp_k = Fp_of_t(t)
        u, x, info = law.step(x, np.array([v, Fp_k]), np.zeros(0))
        assert info.status == Status.OK
        errs.append(Fd - u[0])
        for j in range(substeps):
            acc = (Fp_of_t(t + j * h) - Fd) / M
            v += acc * h
    return np.array(errs)


def test_error_is_sampled_exponential_for_held_force():
    """Force held over each period (ZOH): e_{k+1} = exp(-ko T) e_k exactly."""
    law = build_dob_law(1, DT, ko=KO, m_kg=M)
    rng = np.random.default_rng(1)
    F_seq = 1200.0 + 300.0 * rng.standard_normal(200)
    errs = _run_mass(law, 1250.0, lambda t: F_seq[min(int(round(t / DT)), 199)], 1, 200)
    a, _ = dob_gains(KO, M, DT)
    assert errs[0] == pytest.approx(-500.0)
    np.testing.assert_allclose(errs, -500.0 * a ** np.arange(200), rtol=1e-9, atol=1e-9)


def test_decay_rate_is_ko_for_continuous_force():
    """Smoothly varying Fp (motion of the mass), constant Fd: fitted rate = ko within 5 %."""
    law = build_dob_law(1, DT, ko=KO, m_kg=M)
    Fd = 1250.0
    errs = _run_mass(law, Fd, lambda t: Fd + 300.0 * np.sin(2 * np.pi * 1.0 * t), 20, 60, v0=0.1)
    t = np.arange(60) * DT
    rate = -np.polyfit(t[:30], np.log(np.abs(errs[:30])), 1)[0]
    assert rate == pytest.approx(KO, rel=0.05)
    # and the error is not simply zero: it started at 500 N
    assert abs(errs[0]) == pytest.approx(500.0)


def test_nonfinite_input_holds_state_and_flags():
    law = build_dob_law(2, DT, ko=KO, m_kg=M)
    x = np.array([100.0, 200.0])
    u, xn, info = law.step(x, np.array([0.0, np.nan, 10.0, 20.0]), np.zeros(0))
    assert info.status == Status.E_NONFINITE
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(xn))
    np.testing.assert_array_equal(xn, x)
    u, xn, info = law.step(x, np.array([0.0, 0.0, np.inf, 20.0]), np.zeros(0))
    assert info.status == Status.E_NONFINITE and np.all(np.isfinite(u))


def test_matched_gain_tends_to_paper_gain():
    """c_d = -m (1 - e^{-ko T}) / T -> c = -ko m as T -> 0 (eq. 25)."""
    for T, tol in ((1e-3, 0.04), (1e-5, 4e-4)):
        _, c_d = dob_gains(KO, M, T)
        assert c_d == pytest.approx(-KO * M, rel=tol)
