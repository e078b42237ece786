"""Seed 000 synchronous law: T matrix, coupled error and its derivatives, closed loop."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from optctl.exceptions import ConfigError
from optctl.laws import synchronous as sy

N_LEG = 6


def _qd(t):
    """A smooth, distinct desired motion of each leg [m] and its derivatives."""
    i = np.arange(N_LEG)
    w = 1.0 + 0.37 * i
    ph = 0.6 * i
    A = 0.05 + 0.01 * i
    q = 1.78 + A * np.sin(w * t + ph)
    qd = A * w * np.cos(w * t + ph)
    qdd = -A * w**2 * np.sin(w * t + ph)
    return q, qd, qdd


def _e(t):
    i = np.arange(N_LEG)
    e = 0.004 * np.cos(2.1 * t + 0.9 * i) + 0.001 * i
    ed = -0.004 * 2.1 * np.sin(2.1 * t + 0.9 * i)
    edd = -0.004 * 2.1**2 * np.cos(2.1 * t + 0.9 * i)
    return e, ed, edd


def test_T_structure_and_null_space():
    qd, _, _ = _qd(0.3)
    T, _, _ = sy.sync_matrices(qd, np.zeros(6), np.zeros(6))
    a = 1.0 / qd
    for i in range(N_LEG):
        assert T[i, i] == pytest.approx(2 * a[i])
        assert T[i, (i + 1) % 6] == pytest.approx(-a[(i + 1) % 6])
        assert T[i, (i - 1) % 6] == pytest.approx(-a[(i - 1) % 6])
        assert np.count_nonzero(T[i]) == 3
    # eps = 0 exactly when q_i / q_id is the same for every leg (the synchronisation goal)
    q_sync = 1.013 * qd
    assert np.allclose(T @ (q_sync - qd), 0.0, atol=1e-14)
    # ... and nonzero when a single leg lags
    e = np.zeros(6)
    e[2] = 1e-3
    eps = T @ e
    assert np.count_nonzero(np.abs(eps) > 1e-9) == 3
    # first-order expansion of the neighbour ratio differences (paper Eqs. 21-23)
    q = qd + e
    r = q / qd
    exact = (r - np.roll(r, -1)) + (r - np.roll(r, 1))
    assert np.allclose(eps, exact, atol=1e-15)
    with pytest.raises(ConfigError):
        sy.cyclic_laplacian(2)


def test_T_derivatives_against_finite_differences():
    t0, h = 0.41, 1e-5
    _, Td, Tdd = sy.sync_matrices(*_qd(t0))
    Tp = sy.sync_matrices(*_qd(t0 + h))[0]
    Tm = sy.sync_matrices(*_qd(t0 - h))[0]
    T0 = sy.sync_matrices(*_qd(t0))[0]
    assert np.allclose((Tp - Tm) / (2 * h), Td, atol=1e-8)
    assert np.allclose((Tp - 2 * T0 + Tm) / h**2, Tdd, atol=2e-4)
    # symbolic and numeric paths agree
    f = sy.coupled_error_function()
    e, ed, _ = _e(t0)
    z = np.linspace(-0.01, 0.02, 6)
    out = f(e, ed, z, *_qd(t0), 0.2, 0.5)
    ref = sy.coupled_error(e, ed, z, *_qd(t0), 0.2, 0.5)
    for k, v in zip(["eps", "E", "E_dot", "N", "s"], out):
        assert np.allclose(np.asarray(v).ravel(), ref[k], atol=1e-14)


def test_coupled_error_derivatives_against_finite_differences():
    beta, lam = 0.2, 0.5

    def zdot(t, z):
        T = sy.sync_matrices(*_qd(t))[0]
        return T @ _e(t)[0]

    ts = np.array([1.2 - 2e-4, 1.2 - 1e-4, 1.2, 1.2 + 1e-4, 1.2 + 2e-4])
    sol = solve_ivp(zdot, (0.0, ts[-1]), np.zeros(6), t_eval=ts, rtol=1e-12, atol=1e-14, method="DOP853")
    outs = []
    for k, t in enumerate(ts):
        e, ed, _ = _e(t)
        outs.append(sy.coupled_error(e, ed, sol.y[:, k], *_qd(t), beta, lam))
    h = 1e-4
    E = np.array([o["E"] for o in outs])
    Ed = np.array([o["E_dot"] for o in outs])
    fd_E = (E[3] - E[1]) / (2 * h)
    assert np.allclose(fd_E, Ed[2], rtol=1e-6, atol=1e-10)
    fd_Ed = (Ed[3] - Ed[1]) / (2 * h)
    e_dd = _e(ts[2])[2]
    assert np.allclose(fd_Ed, e_dd + beta * outs[2]["N"], rtol=1e-5, atol=1e-9)
    # the coupled error really couples: beta T^T z is not negligible here
    assert np.max(np.abs(E[2] - _e(ts[2])[0])) > 1e-4
    # s = dE/dt + Lam E
    assert np.allclose(outs[2]["s"], Ed[2] + lam * E[2])


# -- closed loop with an ideal force source ------------------------------------------

_AMP = np.array([0.03, -0.02, 0.04, 0.03, 0.025, 0.02])  # [m, m, m, rad, rad, rad]
_W = np.array([1.3, 1.7, 0.9, 2.1, 1.1, 1.5])  # [rad/s]
_PH = np.array([0.0, 0.7, 1.4, 2.1, 2.8, 3.5])  # [rad]


def _Xref(t, X0):
    X = X0 + _AMP * np.sin(_W * t + _PH)
    Xd = _AMP * _W * np.cos(_W * t + _PH)
    Xdd = -_AMP * _W**2 * np.sin(_W * t + _PH)
    return X, Xd, Xdd


@pytest.fixture(scope="module")
def rodless():
    """Platform without the lumped rods: the legs' piston mass is modelled per leg instead."""
    from optctl.models.stewart import load_platform

    return load_platform("zju6dof", body__m_rod_kg=0.0)


def _ideal_force_step(platform, m_p, fip, dt):
    """RK4 step of platform + per-leg piston masses driven exactly by the law's F_d.

    Legs: m_p q'' = F - f - m_p g n_z (f = force on the platform); platform:
    M X'' + C X' + G = J^T f. With q'' = J X'' + J' X' this gives
    (M + m_p J^T J) X'' = J^T (F - m_p J' X' - m_p g n_z) - C X' - G.
    """
    import casadi as ca

    law = sy.outer_force_function(platform, m_p, fip=fip, fk_iters=3)
    jdx = sy._jdot_xdot_function(platform)
    x = ca.SX.sym("x", 18)  # X, X', z
    r0, rm, r1 = ca.SX.sym("r0", 18), ca.SX.sym("rm", 18), ca.SX.sym("r1", 18)  # ref at t, t+dt/2, t+dt
    k = ca.SX.sym("k", 4)
    d = ca.SX.sym("d", 6)  # constant leg force disturbance [N] (unknown to the law)
    g = platform.params.g_m_s2

    def f(xx, r):
        X, V, z = xx[0:6], xx[6:12], xx[12:18]
        J = platform.jacobian(X)[0]
        q = platform.ik(X)
        qv = J @ V
        o = law(q, qv, z, r[0:6], r[6:12], r[12:18], k)
        F = o[0] + d
        M, C, G = platform.dynamics(X, V)
        nz = platform.legs(X)[1][2, :].T
        A = M + m_p * J.T @ J
        Xdd = ca.solve(A, J.T @ (F - m_p * jdx(X, V) - m_p * g * nz) - C - G)
        return ca.vertcat(V, Xdd, o[4])

    k1 = f(x, r0)
    k2 = f(x + dt / 2 * k1, rm)
    k3 = f(x + dt / 2 * k2, rm)
    k4 = f(x + dt * k3, r1)
    xn = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    X, V, z = x[0:6], x[6:12], x[12:18]
    o = law(platform.ik(X), platform.jacobian(X)[0] @ V, z, r0[0:6], r0[6:12], r0[12:18], k)
    return ca.Function("cl_step", [x, r0, rm, r1, k, d], [xn, o[5], o[4]])


@pytest.mark.parametrize("fip", ["measured", "desired"])
def test_closed_loop_ideal_force_source_converges(rodless, fip):
    """Perturbed start (5 mm, 5 mrad): both e and eps decay under the law (paper's claim).

    E converges at the rate set by Lam, K1, K2; then z = int(eps) relaxes through
    z' = -beta T T^T z + T E, whose slowest rate is beta a^2 lambda_2(L)^2 ~ 0.06 1/s
    for beta = 0.2 m^2/s: e and eps keep decaying monotonically after the fast transient.
    """
    dt, T_end = 2e-3, 6.0
    m_p = 12.0
    # Lam [1/s], K1 [N s/m], K2 [N/m] for a ~0.7 t moving mass (the paper's 0.5 / 6 / 10 are hardware units)
    gains = np.array([0.2, 8.0, 4.0e4, 2.0e5])
    step = _ideal_force_step(rodless, m_p, fip, dt)
    X0 = rodless.X0
    Xr, Vr, _ = _Xref(0.0, X0)
    x = np.concatenate([Xr + np.array([0.005, -0.004, 0.005, 0.005, -0.005, 0.004]), Vr, np.zeros(6)])
    e_hist, eps_hist = [], []
    for n in range(int(T_end / dt)):
        r = [np.concatenate(_Xref((n + f) * dt, X0)) for f in (0.0, 0.5, 1.0)]
        xn, e, eps = step(x, *r, gains, np.zeros(6))
        e_hist.append(np.asarray(e).ravel())
        eps_hist.append(np.asarray(eps).ravel())
        x = np.asarray(xn).ravel()
    assert np.all(np.isfinite(x))
    e_hist, eps_hist = np.abs(np.array(e_hist)), np.abs(np.array(eps_hist))
    e0, eps0 = e_hist[0].max(), eps_hist[0].max()
    assert e0 > 3e-3 and eps0 > 1e-3  # the start really is perturbed and unsynchronised

    def win(a, t0, t1):
        return a[int(t0 / dt) : int(t1 / dt)].max()

    for h, h0 in ((e_hist, e0), (eps_hist, eps0)):
        assert win(h, 5.0, 6.0) < 5e-3 * h0  # > 200x reduction
        assert win(h, 5.0, 6.0) < 0.8 * win(h, 3.0, 4.0)  # still decaying: no residual bias
        assert win(h, 3.0, 4.0) < 0.8 * win(h, 1.0, 2.0)


def test_sync_integral_removes_steady_synchronisation_error(rodless):
    """Uneven constant leg disturbances: beta = 0 leaves uneven errors (eps != 0);
    beta > 0 drives eps to 0 (integral action on eps only) while E stays bounded."""
    dt, T_end = 2e-3, 8.0
    step = _ideal_force_step(rodless, 12.0, "desired", dt)
    d = np.array([300.0, -200.0, 150.0, 0.0, -250.0, 100.0])  # [N]
    X0 = rodless.X0
    out = {}
    for beta in (0.0, 2.0):
        gains = np.array([beta, 8.0, 4.0e4, 2.0e5])
        x = np.concatenate([X0, np.zeros(6), np.zeros(6)])
        r = np.concatenate([X0, np.zeros(12)])  # hold the neutral pose
        eps_tail, e_tail = [], []
        for n in range(int(T_end / dt)):
            xn, e, eps = step(x, r, r, r, gains, d)
            if n * dt >= T_end - 1.0:
                eps_tail.append(np.asarray(eps).ravel())
                e_tail.append(np.asarray(e).ravel())
            x = np.asarray(xn).ravel()
        out[beta] = (np.abs(np.array(eps_tail)).max(), np.abs(np.array(e_tail)).max())
    eps_nosync, e_nosync = out[0.0]
    eps_sync, e_sync = out[2.0]
    assert eps_nosync > 5e-4  # ~1 mm uneven errors without synchronisation
    assert eps_sync < 0.1 * eps_nosync
    assert e_sync < 3 * e_nosync  # synchronising does not blow up the tracking error


# -- the composed CasadiLaw -----------------------------------------------------------


@pytest.fixture(scope="module")
def composed(rodless):
    from optctl.models.stewart import load_platform

    design = load_platform("zju6dof")
    g = sy.SyncGains(beta=0.2, Lam=10.0, K1=2.0e4, K2=2.0e5, k_inner=200.0)
    law = sy.build_sync_cascade_law(rodless, design.cylinder, 0.002, m_piston_kg=12.0, gains=g)
    return design, law


def _sample(design, rng):
    X = design.X0 + np.array([0.01, -0.02, 0.03, 0.02, -0.01, 0.015])
    Xd = np.array([0.05, 0.02, -0.04, 0.03, 0.02, -0.02])
    Xdd = np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.1])
    q = design.lengths(X) + 1e-3 * rng.standard_normal(6)
    P1 = 7e6 + 1e5 * rng.standard_normal(6)
    P2 = 6e6 + 1e5 * rng.standard_normal(6)
    return X, Xd, Xdd, q, P1, P2


def test_composed_law_is_outer_force_plus_seed001_inner_loop(rodless, composed):
    """The step's F_d and valve command equal the outer force law (+ friction ff) fed to
    the seed-001 inner loop built separately: composition, not a copy."""
    import casadi as ca

    from optctl.laws.cascade import inner_loop_expr
    from optctl.models.hydraulics import friction_force

    design, law = composed
    rng = np.random.default_rng(4)
    X, Xd, Xdd, q, P1, P2 = _sample(design, rng)
    y = np.concatenate([q, P1, P2])
    r = np.concatenate([X, Xd, Xdd])
    x0 = law.initial_state(y)
    x0[6:12] = 0.01 * rng.standard_normal(6)  # velocity filter state
    x0[18:24] = 1e-3 * rng.standard_normal(6)  # z
    p = law.default_params()
    x0_copy = x0.copy()
    u, xn, info = law.step(x0, y, r, p)
    assert np.array_equal(x0, x0_copy)  # no hidden mutation
    assert info.status in (0, 1)
    # the velocity the law used: q_d' + difference + LPF of the tracking error
    wcv = p[sy.SYNC_CASCADE_PARAMS.index("wc_v_rad_s")]
    a = np.exp(-wcv * 0.002)
    qd, qd_dot, _ = (np.asarray(v).ravel() for v in sy.joint_reference_function(rodless)(X, Xd, Xdd))
    e_dot = a * x0[6:12] + (1 - a) * ((q - qd) - x0[0:6]) / 0.002
    assert np.allclose(xn[6:12], e_dot)
    assert np.allclose(xn[0:6], q - qd)
    v = qd_dot + e_dot
    f = sy.outer_force_function(rodless, 12.0)
    o = f(q, v, x0[18:24], X, Xd, Xdd, p[:4])
    Fd = np.asarray(o[0]).ravel() + np.array([friction_force(float(w), design.cylinder) for w in np.asarray(o[7]).ravel()])
    Fd_law = info.diag[6:12]
    assert np.allclose(Fd_law, Fd, rtol=1e-9, atol=1e-6)
    # z integrates eps; F_d is stored for the next difference
    assert np.allclose(xn[18:24], x0[18:24] + 0.002 * np.asarray(o[4]).ravel())
    assert np.allclose(xn[24:30], Fd_law)
    wcF = p[sy.SYNC_CASCADE_PARAMS.index("wc_F_rad_s")]
    aF = np.exp(-wcF * 0.002)
    dF = aF * x0[30:36] + (1 - aF) * (Fd_law - x0[24:30]) / 0.002
    il = inner_loop_expr(design.cylinder, ca.DM(q - design.params.q_min_m), ca.DM(v), ca.DM(P1), ca.DM(P2),
                         ca.DM(Fd_law), ca.DM(dF), p[4])
    assert np.allclose(u, np.asarray(il["u"]).ravel(), rtol=1e-9, atol=1e-12)
    assert np.all(np.abs(u) <= design.cylinder.u_max)


def test_composed_law_bad_input_and_compiled_equivalence(composed):
    design, law = composed
    rng = np.random.default_rng(5)
    X, Xd, Xdd, q, P1, P2 = _sample(design, rng)
    y = np.concatenate([q, P1, P2])
    r = np.concatenate([X, Xd, Xdd])
    x0 = law.initial_state(y)
    yb = y.copy()
    yb[3] = np.nan
    u, xn, info = law.step(x0, yb, r)
    assert info.status < 0 and np.all(u == 0) and np.array_equal(xn, x0)
    fast = law.compiled()
    u1, x1, i1 = law.step(x0, y, r)
    u2, x2, i2 = fast.step(x0, y, r)
    assert np.allclose(u1, u2, rtol=1e-10, atol=1e-12) and np.allclose(x1, x2, rtol=1e-10)
    assert i1.status == i2.status
    # measured-mode F_ip: same F_d when the legs sit exactly on the reference
    from optctl.models.stewart import load_platform

    rodless = load_platform("zju6dof", body__m_rod_kg=0.0)
    lm = sy.build_sync_cascade_law(rodless, design.cylinder, 0.002, m_piston_kg=12.0, fip="measured")
    ld = sy.build_sync_cascade_law(rodless, design.cylinder, 0.002, m_piston_kg=12.0, fip="desired")
    y0 = np.concatenate([design.lengths(X), P1, P2])
    xs = lm.initial_state(y0)
    xs[0:12] = 0.0  # error filter at rest on the reference: the rate estimate is exactly J Xd
    _, xm, im = lm.step(xs, y0, r)
    _, _, idd = ld.step(xs, y0, r)
    assert np.allclose(xm[6:12], 0.0, atol=1e-9)
    # symbolic FK (2 Newton steps from X_d) recovers X_d, so both modes give the same F_d
    assert np.allclose(im.diag[6:12], idd.diag[6:12], rtol=1e-8, atol=1e-6)
    # ... and differ once the legs are off the reference (FK sees a different pose)
    y1 = y0.copy()
    y1[:6] += np.array([2e-3, -1e-3, 0.0, 1e-3, 0.0, -2e-3])
    xs1 = xs.copy()
    xs1[0:6] = y1[:6] - y0[:6]  # previous error equal to the current one: zero error rate
    _, _, im1 = lm.step(xs1, y1, r)
    _, _, id1 = ld.step(xs1, y1, r)
    assert 1e-3 < np.max(np.abs(im1.diag[6:12] - id1.diag[6:12])) < 0.05 * np.max(np.abs(id1.diag[6:12]))
    with pytest.raises(ConfigError):
        sy.build_sync_cascade_law(rodless, design.cylinder, 0.002)  # rodless model needs m_piston_kg
