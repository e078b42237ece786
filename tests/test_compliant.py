"""Seed 002 (a)/(c) laws: flow-load compensation h(P_L), parallel force law, hybrid impedance law."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from optctl.filters import highpass_coeffs
from optctl.laws.compliant import (
    HybridImpedanceGains,
    ParallelForceGains,
    flow_load_gain,
    flow_load_gain_function,
    hybrid_impedance_law,
    load_pressure,
    parallel_force_law,
)
from optctl.models.hydraulics import load_cylinder, orifice_flows
from optctl.models.stewart import load_platform
from optctl.protocol import Status


@pytest.fixture(scope="module")
def platform():
    return load_platform()


@pytest.fixture(scope="module")
def cyl():
    return load_cylinder()


def steady_cap_flow(P_L, xv, cyl):
    """Cap flow of the plant's orifice law at steady velocity (Q2 = n1 Q1) for a load pressure."""
    n1 = cyl.A2_m2 / cyl.A1_m2

    def resid(P1):
        P2 = (P1 - P_L) / n1
        Q1, Q2 = orifice_flows(xv, P1, P2, cyl)
        return Q2 - n1 * Q1

    pr, ps = cyl.p_return_Pa, cyl.p_supply_Pa
    lo = max(pr, P_L + n1 * pr) + 1.0  # both chambers between return and supply
    hi = min(ps, P_L + n1 * ps) - 1.0
    P1 = brentq(resid, lo, hi, xtol=1e-3)
    return orifice_flows(xv, P1, (P1 - P_L) / n1, cyl)[0]


@pytest.mark.parametrize("branch", [+1, -1])
def test_h_equalises_velocity_gain_on_both_branches(cyl, branch):
    """h * (cap flow per command) is the same for every load and both directions."""
    n1 = cyl.A2_m2 / cyl.A1_m2
    ps = cyl.p_supply_Pa
    xv = 0.3 * branch
    # physically reachable load pressures at steady velocity (no cavitation) on each branch
    loads = (np.linspace(-0.1, 0.6, 8) if branch > 0 else np.linspace(-0.35, 0.6, 8)) * ps
    comp = []
    for P_L in loads:
        Q1 = steady_cap_flow(P_L, xv, cyl)
        comp.append(abs(Q1) * flow_load_gain(P_L, xv, ps, n1))
    comp = np.array(comp)
    # the uncompensated flow varies by > 25 % over these loads, the compensated one by < 4 %
    raw = np.array([abs(steady_cap_flow(P_L, xv, cyl)) for P_L in loads])
    assert np.ptp(raw) / raw.mean() > 0.25
    # residual (< 6 %): the 0.3 MPa return pressure, which Eq. (14) neglects
    assert np.ptp(comp) / comp.mean() < 0.06
    # and the two branches give the same gain at zero load (area asymmetry compensated)
    if branch == -1:
        q_ext = abs(steady_cap_flow(0.0, 0.3, cyl)) * flow_load_gain(0.0, 0.3, ps, n1)
        assert comp[np.argmin(np.abs(loads))] == pytest.approx(q_ext, rel=0.04)


def test_h_closed_form_branches(cyl):
    n1 = 0.53
    ps = 14e6
    assert flow_load_gain(0.0, 0.5, ps, n1) == pytest.approx(1.0)
    assert flow_load_gain(0.0, -0.5, ps, n1) == pytest.approx(1 / np.sqrt(n1))
    assert flow_load_gain(0.0, 0.0, ps, n1) == pytest.approx(1.0)  # sign(0) = +1
    PL = 0.4 * ps
    assert flow_load_gain(PL, 0.2, ps, n1) == pytest.approx(np.sqrt(ps / (ps - PL)))
    assert flow_load_gain(PL, -0.2, ps, n1) == pytest.approx(np.sqrt(ps / (n1 * ps + PL)))


def test_h_clamped_near_and_beyond_supply_never_nan():
    ps, n1, delta = 14e6, 0.53, 0.1
    PL = np.array([0.89, 0.9, 0.95, 1.0, 1.2, 5.0, 1e3]) * ps
    for u in (0.3, -0.3):
        sg = 1 if u > 0 else -1
        h = flow_load_gain(sg * PL, np.full(PL.shape, u), ps, n1, delta)
        assert np.all(np.isfinite(h))
        assert np.all(h <= 1 / np.sqrt(delta) + 1e-12)
    h = flow_load_gain(PL, np.full(PL.shape, 0.3), ps, n1, delta)
    assert h[0] == pytest.approx(np.sqrt(1 / 0.11))  # just below the clamp: exact formula
    assert np.allclose(h[1:], 1 / np.sqrt(delta))  # at/above 0.9 ps: clamped
    # casadi version: same values, finite derivative everywhere, FD-checked
    f = flow_load_gain_function(3)
    PLs = np.array([0.2 * ps, 0.95 * ps, -0.7 * ps])
    us = np.array([0.1, 0.1, -0.1])
    assert np.allclose(np.array(f(PLs, us, ps, n1, delta)).ravel(), flow_load_gain(PLs, us, ps, n1, delta))
    PLsym = ca.SX.sym("PL", 3)
    J = ca.Function("J", [PLsym], [ca.jacobian(flow_load_gain(PLsym, us, ps, n1, delta), PLsym)])
    Jn = np.array(J(PLs))
    eps = 1e2
    fd = (flow_load_gain(PLs + eps, us, ps, n1, delta) - flow_load_gain(PLs - eps, us, ps, n1, delta)) / (2 * eps)
    assert np.allclose(np.diag(Jn), fd, rtol=1e-5, atol=1e-14)
    assert np.all(np.isfinite(Jn))


def _y_rig(platform, X, f=None, l7=0.25, f7=0.0):
    y = np.zeros(26)
    y[0:6] = platform.lengths(X)
    y[6:12] = 1000.0 if f is None else f
    y[12], y[13] = l7, f7
    y[14:20], y[20:26] = 5e6, 5e6
    return y


def test_parallel_law_compliance_and_position_only(platform):
    g = ParallelForceGains(k_l_per_m=40.0, k_f_per_N=1e-4)
    law = parallel_force_law(platform, 0.001, g)
    X = platform.X0.copy()
    y0 = _y_rig(platform, X)
    x = law.initial_state(y0)
    assert np.allclose(x[2:8], 1000.0)  # load cells tared
    r = np.concatenate([X, np.zeros(6), [0.25]])
    u, _, info = law.step(x, y0, r)
    assert np.allclose(u, 0.0) and info.status == Status.OK
    # a leg force increase of 500 N on leg 1 is balanced by the leg yielding (shorter than
    # desired) by dl = (kf/kl) df = 1.25 mm
    Xb = X.copy()
    y = _y_rig(platform, Xb, f=np.array([1500.0, 1000, 1000, 1000, 1000, 1000]))
    r2 = r.copy()
    dl = 500.0 * 1e-4 / 40.0
    Xd = platform.fk(y[0:6] + np.array([dl, 0, 0, 0, 0, 0]), X)[0]
    r2[0:6] = Xd
    u, _, _ = law.step(x, y, r2)
    assert abs(u[0]) < 1e-6 and np.max(np.abs(u[:6])) < 1e-6
    # pure position control ignores the force entirely
    u_po, _, _ = law.step(x, y, r, np.concatenate([np.full(6, 40.0), np.zeros(6), g.vector()[12:]]))
    assert np.allclose(u_po[:6], 0.0)


def test_seventh_actuator_highpass_force_feedback(platform):
    g = ParallelForceGains(kP7_per_m=40.0, kI7_per_m_s=0.0, k_fp_per_N=1e-4, Tp_s=0.05)
    dt = 0.001
    law = parallel_force_law(platform, dt, g)
    y = _y_rig(platform, platform.X0, f7=200.0)
    x = law.initial_state(y)
    r = np.concatenate([platform.X0, np.zeros(6), [0.25]])
    u, x, _ = law.step(x, y, r)
    assert u[6] == pytest.approx(0.0, abs=1e-12)  # starts in steady state (tare)
    # a 1 kN force step: initial kick -k_fp * b0 * 1000, then decays as exp(-t/Tp)
    y[13] = 1200.0
    c = highpass_coeffs(0.05, dt)
    us = []
    for _ in range(300):
        u, x, _ = law.step(x, y, r)
        us.append(u[6])
    assert us[0] == pytest.approx(-1e-4 * c.b0 * 1000.0, rel=1e-9)
    k50 = 49  # t = 0.05 s = Tp
    assert us[k50] / us[0] == pytest.approx(np.exp(-1.0), rel=0.03)
    assert abs(us[-1]) < 0.01 * abs(us[0])


def test_seventh_actuator_integral_antiwindup(platform):
    g = ParallelForceGains(kP7_per_m=40.0, kI7_per_m_s=100.0)
    law = parallel_force_law(platform, 0.001, g)
    y = _y_rig(platform, platform.X0)
    x = law.initial_state(y)
    r = np.concatenate([platform.X0, np.zeros(6), [0.30]])  # 50 mm error -> saturated
    for _ in range(100):
        u, x, info = law.step(x, y, r)
    assert u[6] == pytest.approx(1.0) and info.status == Status.SATURATED
    assert x[0] == pytest.approx(0.0)  # frozen while saturated
    r[12] = 0.2505  # small error: integrates
    u, x, info = law.step(x, y, r)
    assert x[0] == pytest.approx(0.001 * 0.0005)


def _y_dock(platform, X, P1=6e6, P2=5e6, F=None, eq=None):
    y = np.zeros(30)
    y[0:6] = platform.lengths(X)
    y[6:12], y[12:18] = P1, P2
    y[18:24] = 0.0 if F is None else F
    y[24:30] = 0.0 if eq is None else eq
    return y


def test_hybrid_multirate_outer_loop_every_fifth_step(platform):
    g = HybridImpedanceGains(kI_per_m_s=0.0)
    law = hybrid_impedance_law(platform, 0.002, 0.01, g, X_start=platform.X0)
    y = _y_dock(platform, platform.X0, eq=np.array([0, 0.01, 0, 0, 0, 0]))  # target 10 mm in +y
    x = law.initial_state(y)
    r = np.zeros(18)
    r[12:18] = 1.0
    qd_hist, upd = [], []
    for _ in range(15):
        u, x, info = law.step(x, y, r)
        qd_hist.append(x[1:7].copy())
        upd.append(info.diag[-1])
    assert upd == [1, 0, 0, 0, 0] * 3
    qd = np.array(qd_hist)
    # y command moves by Ts k_PI e = 0.01 * 6 * 0.01 m at each outer update, held in between
    assert qd[0, 1] - platform.X0[1] == pytest.approx(0.01 * 6.0 * 0.01)
    assert np.allclose(qd[0:5, 1], qd[0, 1]) and qd[5, 1] == pytest.approx(2 * qd[0, 1])
    # the legs are driven toward the new pose: command has the sign of IK(qd) - l
    e_l = platform.lengths(qd[-1]) - y[0:6]
    assert np.all(np.sign(u[np.abs(e_l) > 1e-6]) == np.sign(e_l[np.abs(e_l) > 1e-6]))


def test_hybrid_force_selection_and_pressure_feedback(platform):
    g = HybridImpedanceGains(k_FP_m_per_N=(0, 1e-5, 1e-5, 0, 0, 0), k_FI_m_per_Ns=0.0, kI_per_m_s=0.0,
                             k_fp_per_Pa=1e-7, use_h=0.0)
    law = hybrid_impedance_law(platform, 0.002, 0.01, g, X_start=platform.X0)
    F = np.array([300.0, 200.0, 0.0, 0, 0, 0])  # EE pushes the target in +x and +y
    y = _y_dock(platform, platform.X0, F=F)
    x = law.initial_state(y)
    r = np.zeros(18)
    u, x, info = law.step(x, y, r)
    # S = diag(0,1,1,0,0,0): x force ignored, y force makes the EE yield by k_FP F
    assert x[1] == pytest.approx(platform.X0[0])
    assert x[2] - platform.X0[1] == pytest.approx(-1e-5 * 200.0)
    # pressure feedback: the high-pass starts at zero and reacts to a P_L step
    law0 = hybrid_impedance_law(platform, 0.002, 0.01, g, X_start=platform.X0)
    y = _y_dock(platform, platform.X0)
    x = law0.initial_state(y)
    u, x, info = law0.step(x, y, r)
    assert np.allclose(info.diag[6:12], 0.0, atol=1e-9)
    y2 = _y_dock(platform, platform.X0, P1=7e6)
    u, x, info = law0.step(x, y2, r)
    c = highpass_coeffs(g.Tp, 0.002)
    assert info.diag[6] == pytest.approx(1e-7 * c.b0 * 1e6, rel=1e-9)
    assert np.all(u < 0)  # rising cap pressure (load pushing the legs in): the legs yield


def test_hybrid_flow_load_compensation_applied(platform):
    g = HybridImpedanceGains(kI_per_m_s=0.0, k_fp_per_Pa=0.0)
    law = hybrid_impedance_law(platform, 0.002, 0.01, g, X_start=platform.X0)
    X = platform.X0 + np.array([0, 0, 0.003, 0, 0, 0])  # platform 3 mm high: legs retract
    cyl = platform.cylinder
    n1 = cyl.A2_m2 / cyl.A1_m2
    y = _y_dock(platform, X, P1=8e6, P2=4e6)
    x = law.initial_state(y)
    u, x, info = law.step(x, y, np.r_[np.zeros(12), np.ones(6)])
    PL = load_pressure(8e6, 4e6, n1)
    h = flow_load_gain(PL, -1.0, cyl.p_supply_Pa, n1)
    assert np.allclose(info.diag[12:18], h)
    e_l = platform.lengths(platform.X0) - y[0:6]
    assert np.allclose(u, np.clip(h * 60.0 * e_l, -1, 1))


def test_nonfinite_measurement_gives_error_status_and_safe_hold(platform):
    law = hybrid_impedance_law(platform, 0.002, 0.01, X_start=platform.X0)
    y = _y_dock(platform, platform.X0)
    x = law.initial_state(y)
    y[7] = np.nan
    u, xn, info = law.step(x, y, np.zeros(18))
    assert info.status == Status.E_NONFINITE and np.all(u == 0) and np.array_equal(xn, x)
    law_a = parallel_force_law(platform, 0.001)
    ya = _y_rig(platform, platform.X0)
    xa = law_a.initial_state(ya)
    ya[13] = np.inf
    u, _, info = law_a.step(xa, ya, np.concatenate([platform.X0, np.zeros(7)]))
    assert info.status == Status.E_NONFINITE and np.all(u == 0)


def test_bad_rates_and_gains_raise(platform):
    from optctl.exceptions import ConfigError

    with pytest.raises(ConfigError, match="multiple"):
        hybrid_impedance_law(platform, 0.002, 0.009)
    with pytest.raises(ConfigError, match="selection"):
        HybridImpedanceGains(S=(0, 0.5, 1, 0, 0, 0))
    with pytest.raises(ConfigError, match="Tp_s"):
        ParallelForceGains(Tp_s=0.0)


def test_compiled_laws_match_casadi(platform):
    """The same casadi.Function, generated to C: identical steps (what SIL and embedded users run)."""
    rng = np.random.default_rng(7)
    law = hybrid_impedance_law(platform, 0.002, 0.01, X_start=platform.X0)
    fast = law.compiled()
    y = _y_dock(platform, platform.X0 + np.array([0, 0.002, 0.001, 0, 0, 0]),
                F=np.array([0, 40.0, -30.0, 0, 0, 0]), eq=np.array([0.1, 0.004, -0.003, 0, 0, 0]))
    xa = law.initial_state(y)
    xb = xa.copy()
    r = np.r_[np.zeros(12), np.ones(6)]
    for _ in range(12):
        yk = y + rng.normal(scale=1e-6, size=y.size)
        ua, xa, ia = law.step(xa, yk, r)
        ub, xb, ib = fast.step(xb, yk, r)
        assert np.allclose(ua, ub, atol=1e-12) and np.allclose(xa, xb, atol=1e-9) and ia.status == ib.status
    pa = parallel_force_law(platform, 0.002)
    pb = pa.compiled()
    ya = _y_rig(platform, platform.X0, f7=50.0)
    x1 = pa.initial_state(ya)
    u1, _, _ = pa.step(x1, ya + 1e-4, np.concatenate([platform.X0, np.zeros(6), [0.26]]))
    u2, _, _ = pb.step(x1, ya + 1e-4, np.concatenate([platform.X0, np.zeros(6), [0.26]]))
    assert np.allclose(u1, u2, atol=1e-12)
