"""Seed-001 cascade law: inner force loop rate, outer sliding loop, composed law, guards."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from optctl.laws.cascade import (
    build_cascade_law_n,
    build_outer_force_law,
    force_limits,
    inner_loop_expr,
)
from optctl.models.hydraulics import (
    equilibrium_pressures,
    fluid_force,
    load_cylinder,
    pressure_rates,
)
from optctl.protocol import Status

DT = 0.002  # [s] 500 Hz
CYL = load_cylinder("zju6dof")
M_LOAD = 120.0  # [kg] moving mass carried by one leg (about 1/6 of platform + payload + rod)
K_LOAD = 2.0e5  # [N/m] load spring
F0 = 1250.0  # [N] static load at xL = 0.25 m
Q0 = 1.4471  # [m] retracted length


def _cylinder_step(n_sub: int = 20, dt_s: float = DT, k_load: float = K_LOAD) -> ca.Function:
    """Design-model cylinder (static valve xv = u, constant beta) + mass-spring load, RK4."""
    s = ca.SX.sym("s", 4)  # xL, vL, P1, P2
    u = ca.SX.sym("u")
    Fext = ca.SX.sym("Fext")

    def rates(z):
        xL, vL, P1, P2 = z[0], z[1], z[2], z[3]
        dP1, dP2 = pressure_rates(xL, vL, P1, P2, u, CYL, air_release=False)
        acc = (fluid_force(P1, P2, CYL) - F0 - k_load * (xL - 0.25) - Fext) / M_LOAD
        return ca.vertcat(vL, acc, dP1, dP2)

    h = dt_s / n_sub
    z = s
    for _ in range(n_sub):
        k1 = rates(z)
        k2 = rates(z + h / 2 * k1)
        k3 = rates(z + h / 2 * k2)
        k4 = rates(z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("cyl", [s, u, Fext], [z])


def _rest_state():
    P1, P2 = equilibrium_pressures(F0, CYL)
    return np.array([0.25, 0.0, P1, P2])


def _inner_step_response(ki, dt_s, n_sub, t_end_s):
    sym = [ca.SX.sym(nm) for nm in ("xL", "vL", "P1", "P2", "Fpd")]
    il = inner_loop_expr(CYL, *sym, 0.0, ki)
    inner = ca.Function("inner", sym, [il["u"]])
    plant = _cylinder_step(n_sub, dt_s)
    z = _rest_state()
    Fpd = F0 + 600.0
    errs = []
    for _ in range(int(round(t_end_s / dt_s))):
        errs.append(float(fluid_force(z[2], z[3], CYL)) - Fpd)
        u = float(inner(z[0], z[1], z[2], z[3], Fpd))
        z = np.asarray(plant(z, u, 0.0)).reshape(-1)
    errs = np.array(errs)
    t = np.arange(len(errs)) * dt_s
    tau = -1.0 / np.polyfit(t, np.log(np.abs(errs)), 1)[0]
    return errs, tau, z


@pytest.mark.parametrize("ki", [30.0, 60.0])
def test_inner_loop_force_error_time_constant(ki):
    """Force step of +600 N, exact measurements, 120 kg + spring load: tau = 1/ki within 5 %.

    Sampled at 50 kHz so that the sampled loop approximates the continuous law
    (hydraulic natural frequency 272 rad/s, omega_h T = 0.005).
    """
    errs, tau, z = _inner_step_response(ki, 2e-5, 1, 3.0 / ki)
    assert errs[0] == pytest.approx(-600.0, rel=1e-6)
    assert tau == pytest.approx(1.0 / ki, rel=0.05)
    # the piston really moved (the loop compensated the changing volumes and velocity)
    assert abs(z[0] - 0.25) > 1e-4


def test_inner_loop_at_500hz_converges_but_slower():
    """At the paper's 500 Hz the same load has omega_h T = 0.54: the ZOH command cannot
    follow f's drift within a period (f ~ -beta (A1^2/V1 + A2^2/V2) v changes with the
    load's acceleration), so the decay is slower than exp(-ki t) — measured, not hidden."""
    ki = 30.0
    errs, tau, _ = _inner_step_response(ki, DT, 20, 3.0 / ki)
    assert abs(errs[-1]) < 0.15 * abs(errs[0])  # converges
    assert 1.2 < tau * ki < 1.8  # measured 1.46 (seeded-free, deterministic)


def _mass_with_force(M, Fp, Fd, x, v):
    """Exact ZOH step of M x'' = Fp - Fd."""
    a = (Fp - Fd) / M
    return x + v * DT + 0.5 * a * DT * DT, v + a * DT


def _outer_run(law, params, n_steps, Fd_of_t, x0=0.1):
    M = 120.0
    x, v = x0, 0.0
    s_log, e_log = [], []
    Fp = Fd_of_t(0.0)
    st = law.initial_state(np.array([x, v, Fp]))
    for k in range(n_steps):
        t = k * DT
        xd, vd, ad = 0.02 * np.sin(2 * np.pi * 0.2 * t), 0.02 * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t), -0.02 * (2 * np.pi * 0.2) ** 2 * np.sin(2 * np.pi * 0.2 * t)
        u, st, info = law.step(st, np.array([x, v, Fp]), np.array([xd, vd, ad]), params)
        assert info.status == Status.OK
        Fp = u[0]  # ideal inner loop: the fluid force equals the demand over the period
        s_log.append(info.diag[1])
        e_log.append(x - xd)
        x, v = _mass_with_force(M, Fp, Fd_of_t(t), x, v)
    return np.array(s_log), np.array(e_log)


def test_outer_loop_with_ideal_inner_loop_reaches_boundary_layer():
    """Design mass = true mass, slowly varying disturbance: |s| -> phi, |x~| -> phi/lam."""
    lam, phi, k = 5.0, 0.01, 1.0  # [1/s], [m/s], [m/s^2]
    law = build_outer_force_law(1, DT, ko=60.0, m_kg=120.0)
    p = law.default_params()
    p[2:5] = [lam, phi, k]
    Fd = lambda t: 1250.0 + 300.0 * np.sin(2 * np.pi * 0.5 * t)  # noqa: E731
    s, e = _outer_run(law, p, 3000, Fd)
    assert abs(s[0]) > 10 * phi  # starts far outside the layer (x~(0) = 0.1 m)
    t_in = np.argmax(np.abs(s) <= phi)
    # reaching time bound |s(0)|/eta with eta = k - zeta, zeta ~ 0 once the observer converged
    assert t_in * DT < abs(s[0]) / (0.5 * k)
    assert np.all(np.abs(s[t_in:]) <= phi * 1.001)
    late = e[int(2.0 / DT):]
    assert np.max(np.abs(late)) <= phi / lam
    # and the layer is what bounds it (error not trivially zero)
    assert np.max(np.abs(late)) > 1e-6


def test_outer_loop_without_observer_leaves_the_layer():
    """Same loop, no observer and no prior (zeta = g > k): the bound is lost, as the paper warns."""
    lam, phi, k = 5.0, 0.01, 1.0
    law = build_outer_force_law(1, DT, dob=False, m_kg=120.0, Fd_prior_N=0.0)
    p = law.default_params()
    p[2:5] = [lam, phi, k]
    s, e = _outer_run(law, p, 1500, lambda t: 1250.0)
    assert np.max(np.abs(s[-250:])) > phi
    assert np.max(np.abs(e[-250:])) > phi / lam


def _closed_loop(law, n_steps, ref_fn, Fext=lambda t: 0.0, params=None):
    plant = _cylinder_step(10, DT, 0.0)  # inertia + gravity-like load, no spring (as a platform leg)
    z = _rest_state()
    y = lambda z: np.array([Q0 + z[0], z[2], z[3]])  # noqa: E731
    st = law.initial_state(y(z))
    log = []
    for k in range(n_steps):
        t = k * DT
        u, st, info = law.step(st, y(z), ref_fn(t), params)
        log.append((z[0] + Q0 - ref_fn(t)[0], info.status, u[0], *info.diag))
        z = np.asarray(plant(z, u[0], Fext(t))).reshape(-1)
    return np.array(log)


def _sine(t, a=0.02, f=0.5):
    w = 2 * np.pi * f
    return np.array([Q0 + 0.25 + a * np.sin(w * t), a * w * np.cos(w * t), -a * w * w * np.sin(w * t)])


# Gains retuned for the simulated leg (the paper's are in unknown hardware units):
# design mass = the leg's moving mass, stiffer force loop and sliding layer.
GAINS = dict(m_kg=120.0, ki=150.0, velocity="kalman")


def _law(**kw):
    law = build_cascade_law_n(1, CYL, Q0, DT, **{**GAINS, **kw})
    p = law.default_params()
    p[law.param_names.index("lam_per_s")] = 10.0
    p[law.param_names.index("phi_m_s")] = 0.03
    law._p0 = p
    return law


def test_composed_law_tracks_on_a_single_cylinder_and_dob_converges():
    law = _law()
    Fext = lambda t: 400.0 * (t > 1.0)  # noqa: E731  extra 400 N load step at 1 s
    log = _closed_loop(law, 1500, _sine, Fext)
    e = log[:, 0]
    assert np.all(np.isfinite(log))
    assert np.max(np.abs(e[250:])) < 1e-3  # [m] (20 mm, 0.5 Hz sine)
    # observer estimate follows the load step: Fd = Fp - m x'' ~ F0 + spring + 400 N
    Fd_hat = log[:, 3 + 2]
    assert Fd_hat[-1] - Fd_hat[400] == pytest.approx(400.0, abs=80.0)


def test_prior_estimate_without_dob_depends_on_the_prior():
    e_max = {}
    for prior in (1100.0, 1250.0, 1400.0):
        law = _law(dob=False, Fd_prior_N=prior)
        log = _closed_loop(law, 1000, _sine)
        e_max[prior] = float(np.sqrt(np.mean(log[250:, 0] ** 2)))
    law = _law()
    e_dob = float(np.sqrt(np.mean(_closed_loop(law, 1000, _sine)[250:, 0] ** 2)))
    # a wrong prior (+-12 %) costs an order of magnitude; the observer needs no prior
    assert e_dob < 0.2 * min(e_max[1100.0], e_max[1400.0])
    # the exact prior (this test load is exactly 1250 N, no friction) is as good as the DOB
    assert e_max[1250.0] < 0.2 * min(e_max[1100.0], e_max[1400.0])
    assert e_dob < 1.5 * e_max[1250.0]


@pytest.mark.parametrize("slot", [0, 1, 2])
def test_nonfinite_input_gives_finite_safe_command_and_error_status(slot):
    law = build_cascade_law_n(6, CYL, Q0, DT)
    P1, P2 = equilibrium_pressures(F0, CYL)
    y = np.concatenate([np.full(6, Q0 + 0.25), np.full(6, P1), np.full(6, P2)])
    ref = np.concatenate([np.full(6, Q0 + 0.26), np.zeros(12)])
    x = law.initial_state(y)
    y_bad = y.copy()
    y_bad[6 * slot + 2] = np.nan
    u, xn, info = law.step(x, y_bad, ref)
    assert info.status == Status.E_NONFINITE
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= CYL.u_max)
    np.testing.assert_array_equal(xn, x)
    y_bad[6 * slot + 2] = np.inf
    u, xn, info = law.step(x, y_bad, ref)
    assert info.status == Status.E_NONFINITE and np.all(np.isfinite(u))
    # and the same input without the NaN moves the valve
    u, _, info = law.step(x, y, ref)
    assert info.status in (Status.OK, Status.SATURATED) and np.all(u != 0.0)


def test_saturation_is_flagged_and_bounded():
    law = build_cascade_law_n(2, CYL, Q0, DT)
    P1, P2 = equilibrium_pressures(F0, CYL)
    y = np.concatenate([np.full(2, Q0 + 0.25), np.full(2, P1), np.full(2, P2)])
    x = law.initial_state(y)
    ref = np.concatenate([np.full(2, Q0 + 0.45), np.full(2, 2.0), np.full(2, 1e4)])  # unreachable demand
    u, _, info = law.step(x, y, ref)
    assert info.status == Status.SATURATED
    assert np.all(np.abs(u) <= CYL.u_max)
    Fmin, Fmax = force_limits(CYL)
    assert np.all(info.diag[2:4] == pytest.approx(Fmax))  # Fpd clamped to what the supply allows


def test_compiled_law_matches_and_handles_nan():
    law = build_cascade_law_n(6, CYL, Q0, DT)
    fast = law.compiled()
    rng = np.random.default_rng(0)
    P1, P2 = equilibrium_pressures(F0, CYL)
    y = np.concatenate([Q0 + 0.25 + 1e-3 * rng.standard_normal(6), np.full(6, P1), np.full(6, P2)])
    ref = np.concatenate([np.full(6, Q0 + 0.251), np.zeros(12)])
    x = law.initial_state(y)
    a, b = law.step(x, y, ref), fast.step(x, y, ref)
    np.testing.assert_allclose(b[0], a[0], rtol=1e-12, atol=1e-12)
    y[8] = np.nan
    u, xn, info = fast.step(x, y, ref)
    assert info.status == Status.E_NONFINITE and np.all(np.isfinite(u)) and np.all(np.isfinite(xn))


def test_pose_cascade_law_equals_joint_cascade_on_ik_reference():
    """The complete pose-reference controller (IK inside the step) gives the joint-reference
    cascade's commands when that one is fed the IK of the same pose trajectory."""
    from optctl.laws.cascade import build_cascade_law, build_pose_cascade_law
    from optctl.models.stewart import load_platform
    from optctl.sim.reference import SineAxis, joint_reference, sine_pose_trajectory

    pf = load_platform("zju6dof")
    law_j, law_p = build_cascade_law(pf), build_pose_cascade_law(pf)
    t = np.arange(60) * 0.002
    X, Xd, Xdd = sine_pose_trajectory(pf.X0, [SineAxis(axis=2, amplitude=0.05, freq_hz=1.0),
                                              SineAxis(axis=4, amplitude=0.02, freq_hz=2.0)], t, ramp_s=0.02)
    Rj = joint_reference(pf, X, Xd, Xdd)
    rng = np.random.default_rng(3)
    q0 = np.asarray(pf.ik(pf.X0)).ravel()
    xj, xp = law_j.initial_state(), law_p.initial_state()
    for k in range(len(t)):
        y = np.r_[q0 + 1e-3 * rng.standard_normal(6), 8e6 + 1e5 * rng.standard_normal(6), 2e6 + 1e5 * rng.standard_normal(6)]
        uj, xj, ij = law_j.step(xj, y, Rj[k])
        up, xp, ip = law_p.step(xp, y, np.r_[X[k], Xd[k], Xdd[k]])
        np.testing.assert_allclose(up, uj, rtol=1e-12, atol=1e-14)
        assert ip.status == ij.status
