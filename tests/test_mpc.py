"""Tests of the MPC formulations (optctl.mpc): LQR equivalence, constraints, failures,
warm start, cross-coupling, offset-free tracking and the nonlinear RTI vs IPOPT."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from optctl.mpc.linear import LinearMPC, force_limits, masked_actuator_model
from optctl.protocol import Status

DT = 0.002  # [s] 500 Hz, the seed-001 control rate


def _lqr_mpc(N, P, backend="osqp"):
    mdl = masked_actuator_model(2.0, 30.0, 0.01, n=2)
    Q = np.diag([100.0, 1.0, 1e-3] * 2)
    R = 1e-2 * np.eye(2)
    settings = (
        dict(eps_abs=1e-12, eps_rel=1e-12, polishing=True, max_iter=20000) if backend == "osqp" else None
    )
    return LinearMPC(mdl["A"], mdl["B"], dt_s=0.01, N=N, Q=Q, R=R, P=P, backend=backend, settings=settings)


def _first_move_gain(mpc):
    K = np.zeros((mpc.nu, mpc._nx_model))
    for i in range(mpc._nx_model):
        x = np.zeros(mpc._nx_model)
        x[i] = 1.0
        u, _, info = mpc.step(mpc.initial_state(), x, np.zeros(mpc._nx_model))
        assert info.status == Status.OK
        K[:, i] = -u
    return K


def test_unconstrained_long_horizon_reproduces_dlqr_gain():
    """Terminal weight Q (not the DARE), N = 300: the first move is the DARE LQR law."""
    mpc = _lqr_mpc(300, np.diag([100.0, 1.0, 1e-3] * 2))
    Pd = sla.solve_discrete_are(mpc.A, mpc.B, mpc.Qx, mpc.Ru)
    K = np.linalg.solve(mpc.Ru + mpc.B.T @ Pd @ mpc.B, mpc.B.T @ Pd @ mpc.A)
    assert np.abs(K).max() > 1.0  # a non-trivial gain
    np.testing.assert_allclose(_first_move_gain(mpc), K, rtol=0, atol=1e-6)


@pytest.mark.parametrize("backend", ["osqp", "quadprog", "daqp"])
def test_dare_terminal_weight_gives_lqr_gain_any_backend(backend):
    mpc = _lqr_mpc(8, None, backend)
    np.testing.assert_allclose(_first_move_gain(mpc), mpc.lqr_gain(), rtol=0, atol=1e-6)


# --------------------------------------------------------------------------- masked model
M_KG, KI = 500.0, 30.0
F_MIN, F_MAX = -2.0e4, 2.0e4  # [N]
STROKE = 0.22  # [m] bound on q (relative to mid-stroke)


def _masked_mpc(n=2, N=20, **kw):
    mdl = masked_actuator_model(M_KG, KI, DT, n=n)
    C = mdl["C"]
    Q = 1e6 * C.T @ C + np.diag([0.0, 1e2, 1e-10] * n)  # PD (dense backends need it)
    args = dict(
        dt_s=DT,
        N=N,
        Q=Q,
        R=1e-6 * np.eye(n),
        C=C,
        E=mdl["E"],
        x_lb=[-STROKE, -np.inf, F_MIN] * n,
        x_ub=[STROKE, np.inf, F_MAX] * n,
        u_lb=F_MIN,
        u_ub=F_MAX,
        du_lb=-2e6,
        du_ub=2e6,
        x_scale=[0.01, 0.1, 1e4] * n,
        u_scale=[1e4] * n,
    )
    args.update(kw)
    return LinearMPC(mdl["A"], mdl["B"], **args), mdl


def _closed_loop(mpc, mdl, ref_fn, d, steps, x0=None):
    n = mpc.nu
    x = np.zeros(3 * n) if x0 is None else np.array(x0, float)
    s = mpc.initial_state(np.r_[x, d])
    X, U, S, IT = [], [], [], []
    for k in range(steps):
        r = ref_fn(k)
        u, s, info = mpc.step(s, np.r_[x, d], r)
        U.append(u)
        S.append(info.status)
        IT.append(info.diag[0])
        x = mdl["A"] @ x + mdl["B"] @ u + mdl["E"] @ d
        X.append(x)
    return np.array(X), np.array(U), np.array(S), np.array(IT)


def test_force_limits_from_supply_and_areas():
    lo, hi = force_limits(21e6, 0.5e6, 3.0e-3, 1.5e-3)
    assert hi == pytest.approx(3.0e-3 * 21e6 - 1.5e-3 * 0.5e6)
    assert lo == pytest.approx(3.0e-3 * 0.5e6 - 1.5e-3 * 21e6)


def test_constraints_respected_in_closed_loop():
    """A 0.2 m step toward a 0.22 m stroke bound (hard): force, rate and stroke limits bind."""
    mpc, mdl = _masked_mpc(N=20)
    d = np.array([3000.0, -1000.0])
    X, U, S, _ = _closed_loop(mpc, mdl, lambda k: np.array([0.2, -0.2]), d, 300)
    assert np.all(S == Status.OK)
    tol_F = 1e-3 * F_MAX
    assert U.max() <= F_MAX + 1e-9 and U.min() >= F_MIN - 1e-9
    assert np.abs(np.diff(U, axis=0)).max() <= 2e6 * DT * (1 + 1e-9)
    assert U.max() >= F_MAX - 1.0 or U.min() <= F_MIN + 1.0  # force limit active
    assert np.abs(np.diff(U, axis=0)).max() >= 2e6 * DT * (1 - 1e-6)  # rate limit active
    assert np.abs(X[:, 2::3]).max() <= F_MAX + tol_F
    assert np.abs(X[:, 0::3]).max() <= STROKE + 1e-4
    assert np.abs(X[:, 0::3]).max() >= STROKE - 1e-3  # the stroke bound is reached
    np.testing.assert_allclose(X[-1, 0::3], [0.2, -0.2], atol=1e-3)  # offset-free with measured d


def test_infeasible_returns_status_and_finite_command():
    """Hard stroke bound, piston already past it and moving out: the QP is infeasible."""
    mpc, mdl = _masked_mpc()
    d = np.zeros(2)
    x = np.array([0.25, 2.0, 0.0, 0.0, 0.0, 0.0])
    s = mpc.initial_state(np.r_[x, d])
    u, s1, info = mpc.step(s, np.r_[x, d], np.zeros(2))
    assert info.status == Status.FALLBACK and info.diag[2] == -1  # infeasible, fallback law
    assert np.all(np.isfinite(u)) and np.all(u <= F_MAX) and np.all(u >= F_MIN)
    assert u[0] < 0  # the LQR fallback brakes toward the reference
    # after a feasible step, failure applies the previous plan shifted
    mpc2, _ = _masked_mpc()
    x_ok = np.zeros(6)
    _, s_ok, info_ok = mpc2.step(mpc2.initial_state(), np.r_[x_ok, d], np.array([0.05, 0.0]))
    assert info_ok.status == Status.OK
    u2, s2, info2 = mpc2.step(s_ok, np.r_[x, d], np.zeros(2))
    assert info2.status == Status.FALLBACK and np.all(np.isfinite(u2))
    assert s2[mpc2._sl["fails"]] == 1 and s2[mpc2._sl["valid"]] == 1
    # non-finite measurement: error status, finite held command
    u3, _, info3 = mpc2.step(s_ok, np.r_[np.full(6, np.nan), d], np.zeros(2))
    assert info3.status == Status.E_NONFINITE and np.all(np.isfinite(u3))


def test_soft_stroke_keeps_qp_feasible():
    mpc, mdl = _masked_mpc(soft_x=[True, False, False] * 2, soft_weight=(1e8, 1e6))
    x = np.array([0.25, 2.0, 0.0, 0.0, 0.0, 0.0])
    u, s, info = mpc.step(mpc.initial_state(), np.r_[x, 0.0, 0.0], np.zeros(2))
    assert info.status == Status.OK
    assert mpc.qp.slacks(s[mpc._sl["z"]])[0] > 0.01  # the violation is priced, not hidden


def test_warm_start_cuts_iterations():
    """Same closed loop warm (shifted plan + duals) vs cold: iteration counts are exact."""
    ref = lambda k: 0.05 * np.sin(2 * np.pi * 0.6 * k * DT) * np.array([1.0, 0.5])  # noqa: E731
    d = np.array([3000.0, -1000.0])
    runs = {}
    for warm in (True, False):
        mpc, mdl = _masked_mpc(warm_start=warm)
        X, U, S, IT = _closed_loop(mpc, mdl, ref, d, 300)
        assert np.all(S == Status.OK)
        runs[warm] = (X, IT)
    np.testing.assert_allclose(runs[True][0][:, 0::3], runs[False][0][:, 0::3], atol=1e-5)  # same loop
    assert runs[True][1].sum() < 0.8 * runs[False][1].sum()  # measured: 6950 vs 10445 (300 steps)


def test_step_is_pure_function_of_its_arguments():
    mpc, mdl = _masked_mpc()
    y = np.r_[0.01, 0.0, 100.0, -0.02, 0.1, 0.0, 500.0, 0.0]
    s0 = mpc.initial_state(y)
    out1 = mpc.step(s0, y, np.array([0.03, 0.01]))
    mpc.step(out1[1], y * 1.1, np.array([0.0, 0.04]))  # workspace used in between
    out2 = mpc.step(s0, y, np.array([0.03, 0.01]))
    np.testing.assert_array_equal(out1[0], out2[0])
    np.testing.assert_array_equal(out1[1], out2[1])
    assert out1[2].diag[0] == out2[2].diag[0]


def test_backends_agree_on_a_constrained_step():
    y = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3000.0, 0.0]
    us = {}
    for be in ("osqp", "quadprog"):
        settings = dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True) if be == "osqp" else None
        mpc, _ = _masked_mpc(backend=be, settings=settings)
        u, _, info = mpc.step(mpc.initial_state(y), y, np.array([0.2, -0.2]))
        assert info.status == Status.OK
        us[be] = u
    np.testing.assert_allclose(us["osqp"], us["quadprog"], atol=1e-3 * F_MAX)


def test_pose_dependent_model_through_casadi_function():
    """linearise(y) -> (A, B): scaling the mass with the measured position changes u; with
    a constant function the result equals the static model exactly."""
    import casadi as ca

    mdl = masked_actuator_model(M_KG, KI, DT, n=1)
    y = ca.SX.sym("y", 4)
    f_const = ca.Function("lin", [y], [ca.DM(mdl["A"]), ca.DM(mdl["B"])])
    kw = dict(dt_s=DT, N=15, Q=np.diag([1e6, 1e2, 0.0]), R=1e-6 * np.eye(1), C=mdl["C"], E=mdl["E"],
              u_lb=F_MIN, u_ub=F_MAX, x_scale=[0.01, 0.1, 1e4], u_scale=[1e4])
    a = LinearMPC(mdl["A"], mdl["B"], **kw)
    b = LinearMPC(mdl["A"], mdl["B"], linearise=f_const, **kw)
    yv = np.array([0.0, 0.0, 0.0, 1000.0])
    ua = a.step(a.initial_state(), yv, np.array([0.01]))[0]
    ub = b.step(b.initial_state(), yv, np.array([0.01]))[0]
    np.testing.assert_allclose(ua, ub, rtol=1e-9, atol=1e-6)
    # a heavier effective mass (pose-dependent) needs more force for the same move
    Ah = ca.SX(mdl["A"])
    Bh = ca.SX(mdl["B"])
    heavy = masked_actuator_model(2 * M_KG, KI, DT, n=1)
    mix = ca.fmin(ca.fmax(y[0] / 0.1, 0), 1)  # 0 at q = 0, 1 at q >= 0.1 m
    f_var = ca.Function("lin", [y], [Ah + mix * (ca.DM(heavy["A"]) - Ah), Bh + mix * (ca.DM(heavy["B"]) - Bh)])
    c = LinearMPC(mdl["A"], mdl["B"], linearise=f_var, **kw)
    s = c.initial_state()
    u_light = c.step(s, yv, np.array([0.001]))[0]
    u_heavy = c.step(s, np.array([0.1, 0.0, 0.0, 1000.0]), np.array([0.101]))[0]
    assert abs(u_light[0]) < 0.9 * F_MAX and abs(u_heavy[0]) < 0.9 * F_MAX  # unsaturated
    assert u_heavy[0] > u_light[0] * 1.3


# --------------------------------------------------------------------------- cross-coupled
def _cc_run(W, T_update="reference", steps=400):
    from optctl.mpc.crosscoupled import CrossCoupledMPC

    n, N = 3, 20
    mdl = masked_actuator_model(M_KG, KI, DT, n=n)
    plant = masked_actuator_model([400.0, 500.0, 650.0], KI, DT, n=n)  # unmodelled mass spread
    C = mdl["C"]
    mpc = CrossCoupledMPC(
        mdl["A"], mdl["B"], W_sync=W, q0_m=1.54, T_update=T_update, dt_s=DT, N=N,
        Q=1e6 * C.T @ C + np.diag([0.0, 1e2, 1e-10] * n), R=1e-6 * np.eye(n), C=C, E=mdl["E"],
        u_lb=F_MIN, u_ub=F_MAX, du_lb=-2e6, du_ub=2e6, x_scale=[0.01, 0.1, 1e4] * n,
        u_scale=[1e4] * n, preview=True,
    )
    x, d = np.zeros(3 * n), np.zeros(n)
    s = mpc.initial_state(np.r_[x, d])
    E, EPS = [], []
    for k in range(steps):
        tt = (k + np.arange(N + 1)) * DT
        r = np.repeat(0.05 * np.sin(2 * np.pi * 1.2 * tt)[:, None], n, 1).ravel()  # common heave
        u, s, info = mpc.step(s, np.r_[x, d], r)
        assert info.status == Status.OK
        x = plant["A"] @ x + plant["B"] @ u
        E.append(x[0::3] - r[n : 2 * n])
        EPS.append(mpc.sync_error(x[0::3], r[n : 2 * n]))
    return mpc, np.sqrt(np.mean(np.square(E))), np.sqrt(np.mean(np.square(EPS)))


def test_crosscoupled_weight_matches_seed000_T_and_reduces_sync_error():
    mpc, e0, eps0 = _cc_run(0.0)
    a = 1.0 / (1.54 + np.array([0.01, 0.02, 0.03]))
    T = mpc.T_matrix(np.array([0.01, 0.02, 0.03]))
    np.testing.assert_allclose(T[0], [2 * a[0], -a[1], -a[2]])  # cyclic row of seed 000
    _, e1, eps1 = _cc_run(1e8)
    _, e2, eps2 = _cc_run(1e8, "nominal")
    assert eps1 < 0.25 * eps0  # measured (deterministic): 0.23 mm vs 1.52 mm rms
    assert e1 < 1.05 * e0  # tracking not traded away
    assert abs(eps2 - eps1) < 0.05 * eps1  # nominal T is a close approximation here


# --------------------------------------------------------------------------- offset-free
def _offset_run(kind, steps=600):
    from optctl.mpc.offset_free import OffsetFreeMPC

    n = 2
    mdl = masked_actuator_model(M_KG, KI, DT, n=n)
    plant = masked_actuator_model([550.0, 450.0], KI, DT, n=n)
    d_true = np.array([3000.0, -1500.0])  # [N] unknown constant load
    C = mdl["C"]
    kw = dict(dt_s=DT, N=20, Q=1e6 * C.T @ C + np.diag([0.0, 1e2, 1e-10] * n), R=1e-6 * np.eye(n), C=C,
              E=mdl["E"], u_lb=F_MIN, u_ub=F_MAX, x_scale=[0.01, 0.1, 1e4] * n, u_scale=[1e4] * n)
    if kind == "plain":
        mpc = LinearMPC(mdl["A"], mdl["B"], **kw)
    else:
        mpc = OffsetFreeMPC(mdl["A"], mdl["B"], estimator=kind, **kw)
    dob = None
    if kind == "measured":
        from optctl.estimators.dob import build_dob_law

        dob = build_dob_law(n, DT, ko=60.0, m_kg=M_KG)
    x = np.zeros(3 * n)
    yd = np.r_[x[1::3], x[2::3]]
    sd = dob.initial_state(yd) if dob else None
    s = mpc.initial_state(x if kind == "internal" else np.r_[x, 0.0, 0.0])
    r = np.array([0.05, -0.03])
    for _ in range(steps):
        if kind == "internal":
            y = x
        elif kind == "measured":
            d_hat, sd, _ = dob.step(sd, np.r_[x[1::3], x[2::3]], np.zeros(0))
            y = np.r_[x, d_hat]
        else:
            y = np.r_[x, 0.0, 0.0]  # no estimate
        u, s, info = mpc.step(s, y, r)
        assert info.status == Status.OK
        x = plant["A"] @ x + plant["B"] @ u + plant["E"] @ d_true
    return x[0::3] - r


def test_offset_free_removes_constant_load_offset():
    off_plain = _offset_run("plain")
    off_int = _offset_run("internal")
    off_dob = _offset_run("measured")
    assert np.abs(off_plain).max() > 1e-3  # the plain MPC settles off the reference
    assert np.abs(off_int).max() < 1e-6
    assert np.abs(off_dob).max() < 1e-5  # seed-001 DOB estimate as measured disturbance


# --------------------------------------------------------------------------- nonlinear MPC
M_CYL, FD_CYL = 120.0, 1250.0  # [kg] moving mass per leg, [N] load (zju6dof: ~1.25 kN per leg)


@pytest.fixture(scope="module")
def cyl():
    from optctl.models.hydraulics import load_cylinder

    return load_cylinder("zju6dof")


def _nmpc_loop(ctrl, plant, x0, ref_fn, steps, nx_meas=4):
    X = np.array(x0, float)
    s = ctrl.initial_state()
    J, u_prev, E, U, S = 0.0, 0.0, [], [], []
    N, dt = ctrl.N, ctrl.dt_s
    for k in range(steps):
        r = ref_fn((k + np.arange(N + 1)) * dt)
        u, s, info = ctrl.step(s, np.r_[X[:nx_meas], FD_CYL], r)
        S.append(info.status)
        U.append(u[0])
        J += ctrl.stage_cost(X, u[0], u_prev, r[0], (r[1] - r[0]) / dt)
        u_prev = u[0]
        X = np.asarray(plant(X, u[0], FD_CYL)).ravel()
        E.append(X[0] - r[1])
    return J, np.array(E), np.array(U), np.array(S)


def test_nmpc_qp_data_match_finite_differences(cyl):
    """Constraint Jacobian and cost gradient of the RTI QP vs central differences."""
    from optctl.mpc.nonlinear import HydraulicNMPC

    from optctl.models.hydraulics import equilibrium_pressures

    c = HydraulicNMPC(cyl, m_kg=M_CYL, dt_s=DT, N=5, solver="rti", preview=True)
    P1, P2 = equilibrium_pressures(FD_CYL, cyl)
    rng = np.random.default_rng(0)
    y = np.array([0.2, 0.05, P1, P2, FD_CYL])
    w = c._init_plan(y) + 0.05 * rng.standard_normal(c.nw)
    w[c._iu] = 0.3 * rng.standard_normal(c.N)  # both valve branches
    par = c._par(y, 0.2 + 0.01 * np.arange(c.N + 1), 0.1)
    H, g, A, lo, hi, cost = (np.array(ca_dm.full()) for ca_dm in c.qp_fn(w, par))
    h = 1e-6
    Jfd = np.zeros((c.n_g, c.nw))
    gfd = np.zeros(c.nw)
    for i in range(c.nw):
        e = np.zeros(c.nw)
        e[i] = h
        Jfd[:, i] = (np.asarray(c.defect_fn(w + e, par)) - np.asarray(c.defect_fn(w - e, par))).ravel() / (2 * h)
        gfd[i] = (float(c.cost_fn(w + e, par)) - float(c.cost_fn(w - e, par))) / (2 * h)
    np.testing.assert_allclose(A[: c.n_g], Jfd, rtol=1e-5, atol=1e-6 * np.abs(Jfd).max())
    np.testing.assert_allclose(g.ravel(), gfd, rtol=1e-5, atol=1e-6 * np.abs(gfd).max())
    assert np.allclose(H, np.triu(H))  # OSQP upper-triangular Hessian


@pytest.mark.parametrize("amp_m,f_Hz,ratio", [(0.05, 0.6, 1.01), (0.1, 3.0, 1.05)])
def test_nmpc_rti_tracks_and_cost_near_ipopt(cyl, amp_m, f_Hz, ratio):
    """Seed-001 style heave (0.6 Hz) and a valve-saturating fast sine (3 Hz): closed-loop
    cost of the RTI within ``ratio`` of the fully converged IPOPT NMPC.

    Measured (150 steps, 500 Hz, N = 20): 0.6 Hz J_rti/J_ipopt = 1.0003, 3 Hz = 1.012."""
    from optctl.models.hydraulics import equilibrium_pressures
    from optctl.mpc.nonlinear import HydraulicNMPC, cylinder_ode, rk4_map

    plant = rk4_map(cylinder_ode(cyl, M_CYL, friction="viscous", air_release=True), DT, 10)
    P1, P2 = equilibrium_pressures(FD_CYL, cyl)
    x0 = [0.25, 0.0, P1, P2]
    ref = lambda t: 0.25 + amp_m * np.sin(2 * np.pi * f_Hz * t)  # noqa: E731
    out = {}
    for solver in ("rti", "ipopt"):
        c = HydraulicNMPC(cyl, m_kg=M_CYL, dt_s=DT, N=20, solver=solver, preview=True)
        out[solver] = _nmpc_loop(c, plant, x0, ref, 150)
        J, E, U, S = out[solver]
        assert np.all(S >= 0) and np.all(np.isfinite(U)) and np.abs(U).max() <= c.u_max
    J_rti, E_rti = out["rti"][0], out["rti"][1]
    assert J_rti <= ratio * out["ipopt"][0]
    if f_Hz < 1:
        assert np.sqrt(np.mean(E_rti[20:] ** 2)) < 5e-5  # [m] tracks the heave
    else:
        assert np.abs(out["rti"][2]).max() == pytest.approx(1.0)  # the valve saturates


def test_nmpc_rti_on_richer_plant_valve_dynamics_and_coulomb_friction(cyl):
    """Plant with the 100 Hz spool dynamics, Coulomb friction and air release the design
    model does not have: RTI stays valid and tracks within a few mm (measured 2.4 mm rms)."""
    import casadi as ca

    from optctl.models.hydraulics import (
        equilibrium_pressures, fluid_force, friction_force, pressure_rates, spool_opening, valve_rates,
    )
    from optctl.mpc.nonlinear import HydraulicNMPC, rk4_map

    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u")
    d = ca.SX.sym("d")
    dP1, dP2 = pressure_rates(x[0], x[1], x[2], x[3], spool_opening(x[4]), cyl, air_release=True)
    dxv, dvv = valve_rates(x[4], x[5], u, cyl)
    acc = (fluid_force(x[2], x[3], cyl) - d - friction_force(x[1], cyl)) / M_CYL
    f = ca.Function("rich", [x, u, d], [ca.vertcat(x[1], acc, dP1, dP2, dxv, dvv)])
    plant = rk4_map(f, DT, 20)
    P1, P2 = equilibrium_pressures(FD_CYL, cyl)
    c = HydraulicNMPC(cyl, m_kg=M_CYL, dt_s=DT, N=20, solver="rti", preview=True)
    J, E, U, S = _nmpc_loop(c, plant, [0.25, 0.0, P1, P2, 0.0, 0.0],
                            lambda t: 0.25 + 0.05 * np.sin(1.2 * np.pi * t), 250)
    assert np.all(S == Status.OK)
    assert np.sqrt(np.mean(E[50:] ** 2)) < 4e-3


def test_nmpc_failures_return_status_and_safe_command(cyl):
    from optctl.models.hydraulics import equilibrium_pressures
    from optctl.mpc.nonlinear import HydraulicNMPC

    P1, P2 = equilibrium_pressures(FD_CYL, cyl)
    c = HydraulicNMPC(cyl, m_kg=M_CYL, dt_s=DT, N=10, solver="rti")
    u, s, info = c.step(c.initial_state(), np.array([np.nan, 0, P1, P2, FD_CYL]), np.array([0.25]))
    assert info.status == Status.E_NONFINITE and u[0] == 0.0
    # piston at the stroke end moving out at 2 m/s: the hard stroke bound cannot hold
    y_bad = np.array([cyl.stroke_m - 0.001, 2.0, P1, P2, FD_CYL])
    u, s, info = c.step(c.initial_state(), y_bad, np.array([0.25]))
    assert info.status == Status.FALLBACK and np.isfinite(u[0]) and abs(u[0]) <= c.u_max
    # with a previous plan the shifted plan is applied
    _, s_ok, info_ok = c.step(c.initial_state(), np.array([0.25, 0, P1, P2, FD_CYL]), np.array([0.26]))
    assert info_ok.status == Status.OK
    u2, s2, info2 = c.step(s_ok, y_bad, np.array([0.25]))
    assert info2.status == Status.FALLBACK and s2[c._sl["fails"]] == 1
    assert u2[0] == pytest.approx(np.clip(c.shift(s_ok[c._sl["w"]], s_ok[c._sl["lam"]], FD_CYL)[0][c._iu[0]], -1, 1))


def test_nmpc_compiled_qp_data_equals_casadi_vm(cyl):
    from optctl.codegen.build import find_compiler
    from optctl.models.hydraulics import equilibrium_pressures
    from optctl.mpc.nonlinear import HydraulicNMPC, cylinder_ode, rk4_map

    if find_compiler() is None:
        pytest.skip("no C compiler")
    plant = rk4_map(cylinder_ode(cyl, M_CYL), DT, 4)
    P1, P2 = equilibrium_pressures(FD_CYL, cyl)
    ref = lambda t: 0.25 + 0.05 * np.sin(2 * np.pi * 0.6 * t)  # noqa: E731
    outs = []
    for compiled in (False, True):
        c = HydraulicNMPC(cyl, m_kg=M_CYL, dt_s=DT, N=10, solver="rti", preview=True, compiled=compiled)
        outs.append(_nmpc_loop(c, plant, [0.25, 0.0, P1, P2], ref, 30))
    np.testing.assert_allclose(outs[0][2], outs[1][2], rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- allocation-aware
def _table8():
    """8-actuator table: 4 vertical legs at the corners, 2 in x, 2 in y (J rows [u, r x u])."""
    a = 0.8  # [m]
    R = np.array([[a, a, 0], [-a, a, 0], [-a, -a, 0], [a, -a, 0], [0, a, 0], [0, -a, 0], [a, 0, 0], [-a, 0, 0]])
    U = np.array([[0, 0, 1]] * 4 + [[1, 0, 0]] * 2 + [[0, 1, 0]] * 2, float)
    return np.hstack([U, np.cross(R, U)])


def _alloc_run(W_int, cap):
    from optctl.mpc.linear import AllocationAwareMPC

    J = _table8()
    n, k = J.shape
    M = np.array([700.0, 700.0, 700.0, 100.0, 100.0, 100.0])  # [kg, kg m^2]
    w = np.array([0, 0, 700 * 9.81, 0, 0, 0])  # gravity wrench [N]
    f_ub = np.full(n, 2e4)
    f_ub[0] = cap
    c = AllocationAwareMPC(M, J, KI, dt_s=DT, N=20, q_X=[1e6] * 3 + [1e5] * 3, q_Xdot=1e2, W_internal=W_int,
                           r_force=1e-8, f_lb=-f_ub, f_ub=f_ub, df_max=2e6,
                           x_scale=[0.01] * 6 + [0.1] * 6 + [1e3] * 8, u_scale=[1e3] * 8)
    x = np.zeros(2 * k + n)
    x[2 * k :] = np.linalg.pinv(J.T) @ w  # at rest, minimum-norm allocation of gravity
    s = c.initial_state(np.r_[x, w])
    Xr = np.array([0.01, -0.005, 0.01, 0.005, 0.0, -0.01])  # [m, rad] step
    F, FI = [], []
    for _ in range(300):
        u, s, info = c.step(s, np.r_[x, w], Xr)
        assert info.status == Status.OK
        x = c.model["A"] @ x + c.model["B"] @ u + c.model["E"] @ w
        F.append(x[2 * k :].copy())
        FI.append(c.internal_force_norm(x[2 * k :]))
    F = np.array(F)
    pinv_F = F @ J @ np.linalg.pinv(J.T).T  # the same wrenches, allocated by the pseudo-inverse
    return np.abs(x[:k] - Xr).max(), F, pinv_F, np.array(FI)


def test_allocation_aware_mpc_redistributes_around_a_saturated_actuator():
    cap = 2016.75  # [N] actuator 0: 300 N above its static share
    err_free, F_free, _, _ = _alloc_run(0.0, 2e4)
    err, F, pinv_F, _ = _alloc_run(0.0, cap)
    assert np.abs(F_free[:, 0]).max() > 2 * cap  # the free plan would need far more
    assert F[:, 0].max() <= cap + 1e-6  # bound held (measured 1852 N)
    assert np.abs(pinv_F[:, 0]).max() > 2 * cap  # pinv of the same wrench: 4784 N
    assert err < 1e-6 and err_free < 1e-6  # the task is still reached


def test_allocation_aware_mpc_internal_force_penalty():
    _, _, _, FI0 = _alloc_run(0.0, 2e4)
    _, _, _, FI1 = _alloc_run(1e-4, 2e4)
    assert np.median(FI1) < 1e-2 * np.median(FI0)  # measured 5e-5 N vs 0.086 N


def test_nmpc_warm_start_cuts_ipopt_iterations(cyl):
    """IPOPT from the shifted plan vs from the centred-valve simulation, same closed loop."""
    from optctl.models.hydraulics import equilibrium_pressures
    from optctl.mpc.nonlinear import HydraulicNMPC, cylinder_ode, rk4_map

    plant = rk4_map(cylinder_ode(cyl, M_CYL), DT, 4)
    P1, P2 = equilibrium_pressures(FD_CYL, cyl)
    ref = lambda t: 0.25 + 0.05 * np.sin(2 * np.pi * 0.6 * t)  # noqa: E731
    its, U = {}, {}
    for warm in (True, False):
        c = HydraulicNMPC(cyl, m_kg=M_CYL, dt_s=DT, N=20, solver="ipopt", preview=True, warm_start=warm)
        s = c.initial_state()
        X = np.array([0.25, 0.0, P1, P2])
        total, us = 0, []
        for k in range(40):
            u, s, info = c.step(s, np.r_[X, FD_CYL], ref((k + np.arange(21)) * DT))
            assert info.status == Status.OK
            total += info.diag[0]
            us.append(u[0])
            X = np.asarray(plant(X, u[0], FD_CYL)).ravel()
        its[warm], U[warm] = total, np.array(us)
    np.testing.assert_allclose(U[True], U[False], atol=1e-6)  # same optimum
    assert its[True] < 0.8 * its[False]  # measured: 241 vs 387 IPOPT iterations (40 steps)


def test_linear_mpc_as_casadi_law_matches_osqp_and_compiles():
    """The same QP as one casadi.Function (qrqp): same closed loop as the OSQP law, same
    fallback on infeasibility, E_NONFINITE on NaN, and identical as generated C."""
    from optctl.codegen.build import find_compiler
    from optctl.protocol import CasadiLaw

    ref = lambda k: 0.05 * np.sin(2 * np.pi * 0.6 * k * DT) * np.array([1.0, 0.5])  # noqa: E731
    d = np.array([3000.0, -1000.0])
    mpc, mdl = _masked_mpc(N=10, settings=dict(eps_abs=1e-8, eps_rel=1e-8))  # N = 10: faster C build
    law = mpc.casadi_law()
    assert isinstance(law, CasadiLaw)
    X0, U0, S0, _ = _closed_loop(mpc, mdl, ref, d, 60)
    X1, U1, S1, _ = _closed_loop(law, mdl, ref, d, 60)
    assert np.all(S0 == Status.OK) and np.all(S1 == Status.OK)
    np.testing.assert_allclose(U1, U0, atol=1e-4 * F_MAX)
    x_bad = np.array([0.25, 2.0, 0.0, 0.0, 0.0, 0.0])  # infeasible with the hard stroke bound
    u_py, _, i_py = mpc.step(mpc.initial_state(np.r_[x_bad, 0, 0]), np.r_[x_bad, 0.0, 0.0], np.zeros(2))
    u_ca, _, i_ca = law.step(law.initial_state(np.r_[x_bad, 0, 0]), np.r_[x_bad, 0.0, 0.0], np.zeros(2))
    assert i_py.status == i_ca.status == Status.FALLBACK
    np.testing.assert_allclose(u_ca, u_py, atol=1e-6 * F_MAX)
    u_nan, _, i_nan = law.step(law.initial_state(), np.r_[np.full(6, np.nan), d], np.zeros(2))
    assert i_nan.status == Status.E_NONFINITE and np.all(np.isfinite(u_nan))
    if find_compiler() is not None:
        fast = law.compiled()
        X2, U2, S2, _ = _closed_loop(fast, mdl, ref, d, 60)
        np.testing.assert_allclose(U2, U1, rtol=1e-9, atol=1e-6)


def test_casadi_law_generated_c_falls_back_when_qrqp_fails():
    """Generated qrqp returns non-zero on an infeasible QP; the compiled law then runs the
    fallback graph: same command and status as the VM and as the OSQP law."""
    from optctl.codegen.build import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler")
    mpc, _ = _masked_mpc(N=10, settings=dict(eps_abs=1e-8, eps_rel=1e-8))  # the build above, cached
    law = mpc.casadi_law()
    fast = law.compiled()
    x_bad = np.r_[0.25, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    u_vm, s_vm, i_vm = law.step(law.initial_state(x_bad), x_bad, np.zeros(2))
    u_c, s_c, i_c = fast.step(fast.initial_state(x_bad), x_bad, np.zeros(2))
    assert i_vm.status == i_c.status == Status.FALLBACK
    np.testing.assert_allclose(u_c, u_vm, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(s_c, s_vm, rtol=1e-9, atol=1e-9)


def test_joint_space_coupled_model_and_mpc_on_the_platform():
    """Pose-dependent joint-space model from models/stewart.py: equals scipy's exact ZOH,
    and the coupled MPC (linearise) tracks better than the decoupled one on the
    coupled plant (legs moving out of phase excite the inertia coupling)."""
    from optctl.models.stewart import load_platform
    from optctl.mpc.linear import discretise, joint_space_masked_model

    pf = load_platform("zju6dof")
    f = joint_space_masked_model(pf, KI, DT)
    X = pf.X0 + np.array([0.02, -0.01, 0.03, 0.02, -0.01, 0.05])
    A, B, E = (np.array(o) for o in f(np.r_[np.zeros(24), X]))
    J = np.array(pf.jacobian(X)[0])
    Ji = np.linalg.inv(J)
    Mqi = np.linalg.inv(Ji.T @ np.array(pf.dynamics(X, np.zeros(6))[0]) @ Ji)
    Ac, Bc, Ec = np.zeros((18, 18)), np.zeros((18, 6)), np.zeros((18, 6))
    for i in range(6):
        Ac[3 * i, 3 * i + 1], Ac[3 * i + 2, 3 * i + 2], Bc[3 * i + 2, i] = 1.0, -KI, KI
        Ac[3 * i + 1, 2::3], Ec[3 * i + 1, :] = Mqi[i], -Mqi[i]
    Ad, BEd = discretise(Ac, np.hstack([Bc, Ec]), DT)
    np.testing.assert_allclose(A, Ad, atol=1e-12)
    np.testing.assert_allclose(np.hstack([B, E]), BEd, atol=1e-15)
    # closed loop on the coupled plant at the neutral pose
    y0 = np.r_[np.zeros(24), pf.X0]
    Ap, Bp, _ = (np.array(o) for o in f(y0))
    dec = masked_actuator_model(np.diag(np.linalg.inv(Mqi)), KI, DT, n=6)  # same diagonal mass
    C = dec["C"]
    kw = dict(dt_s=DT, N=20, Q=1e6 * C.T @ C + np.diag([0.0, 1e-2, 1e-10] * 6), R=1e-10 * np.eye(6), C=C,
              u_lb=-4e4, u_ub=4e4, x_scale=[0.01, 0.1, 1e4] * 6, u_scale=[1e4] * 6, preview=True)
    coupled = LinearMPC(Ap, Bp, E=dec["E"], linearise=f, ny_extra=6, **kw)
    decoupled = LinearMPC(dec["A"], dec["B"], E=dec["E"], ny_extra=6, **kw)
    rms = {}
    for name, c in (("coupled", coupled), ("decoupled", decoupled)):
        x = np.zeros(18)
        s = c.initial_state(np.r_[x, np.zeros(6), pf.X0])
        err = []
        for k in range(250):
            tt = (k + np.arange(21))[:, None] * DT
            r = (0.02 * np.sin(2 * np.pi * 1.5 * tt + np.pi * np.arange(6)[None, :])).ravel()
            u, s, info = c.step(s, np.r_[x, np.zeros(6), pf.X0], r)
            assert info.status == Status.OK
            x = Ap @ x + Bp @ u
            err.append(x[0::3] - r[6:12])
        rms[name] = np.sqrt(np.mean(np.square(err[50:])))
    assert rms["coupled"] < 0.1 * rms["decoupled"]  # measured: 0.020 mm vs 7.8 mm rms
