"""The NMPC real-time iteration as one ``casadi.Function`` law (``HydraulicNMPC.casadi_law``).

Plant of every closed loop: the zju6dof cylinder with air release (pressure-dependent
bulk modulus, which the design model does not have), RK4 with 10 sub-steps per 2 ms
sample, load 1250 N, start at rest at 0.25 m (:func:`optctl.mpc.nonlinear.nmpc_cylinder_trajectory`
measures it with seeded sensor noise). Horizon N = 8 here (short C build); the codegen
target uses N = 20.
"""

from __future__ import annotations

import numpy as np
import pytest

from optctl.protocol import CasadiLaw, Status

DT = 0.002  # [s] 500 Hz
M_KG, FD_N = 120.0, 1250.0  # [kg], [N]
N = 8


@pytest.fixture(scope="module")
def setup():
    from optctl.models.hydraulics import equilibrium_pressures, load_cylinder
    from optctl.mpc.nonlinear import HydraulicNMPC, cylinder_ode, rk4_map

    cyl = load_cylinder("zju6dof")
    nmpc = HydraulicNMPC(cyl, m_kg=M_KG, dt_s=DT, N=N, solver="rti", preview=True)
    law = nmpc.casadi_law()
    plant = rk4_map(cylinder_ode(cyl, M_KG, friction="viscous", air_release=True), DT, 10)
    P1, P2 = equilibrium_pressures(FD_N, cyl)
    return nmpc, law, plant, np.array([0.25, 0.0, P1, P2])


@pytest.fixture(scope="module")
def fast(setup):
    from optctl.codegen.build import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler")
    return setup[1].compiled()


def _loop(ctrl, plant, x0, ref_fn, steps):
    """Noise-free closed loop; returns commands, statuses, positions, final state."""
    x = x0.copy()
    s = ctrl.initial_state()
    U, S, XL = [], [], []
    for k in range(steps):
        r = ref_fn((k + np.arange(N + 1)) * DT)
        u, s, info = ctrl.step(s, np.r_[x, FD_N], r)
        U.append(u[0])
        S.append(info.status)
        x = np.asarray(plant(x, u[0], FD_N)).ravel()
        XL.append(x[0])
    return np.array(U), np.array(S), np.array(XL), s


def heave(t):
    return 0.25 + 0.05 * np.sin(2 * np.pi * 0.6 * t)  # [m] seed-001 style heave


def heave_step(t):
    return heave(t) + 0.02 * (t >= 0.1)  # [m] + 20 mm step at 0.1 s: the valve saturates


def test_is_a_qp_casadi_law_with_the_python_state_layout(setup):
    from optctl.mpc.linear import QPCasadiLaw

    nmpc, law, _, _ = setup
    assert isinstance(law, QPCasadiLaw) and isinstance(law, CasadiLaw)
    assert law.nx == nmpc.nx and law.ny == 5 and law.nr == N + 1 and law.nu == 1
    assert law.fallback_function.name_in() == law.function.name_in() == ["x", "y", "r", "p"]
    np.testing.assert_array_equal(law.initial_state(), nmpc.initial_state())


def test_generated_c_closed_loop_equals_casadi_vm(setup, fast):
    """(1) The same closed loop with the law in the CasADi VM and as generated C
    (optctl.codegen.build, main + fallback cores): equal to 1e-9 relative, including
    the saturating step (active-set changes in qrqp)."""
    _, law, plant, x0 = setup
    U0, S0, X0, s0 = _loop(law, plant, x0, heave_step, 120)
    U1, S1, X1, s1 = _loop(fast, plant, x0, heave_step, 120)
    assert np.abs(U0).max() == pytest.approx(1.0)  # the step saturates the valve
    np.testing.assert_array_equal(S0, S1)
    np.testing.assert_allclose(U1, U0, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(X1, X0, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(s1, s0, rtol=1e-9, atol=1e-9)
    # the codegen target's seeded closed loop (sensor noise seed 0, valve-saturating 3 Hz sine)
    from optctl.mpc.nonlinear import nmpc_cylinder_trajectory

    Yv, Rv = nmpc_cylinder_trajectory(law, steps=100, seed=0)
    Yc, Rc = nmpc_cylinder_trajectory(fast, steps=100, seed=0)
    np.testing.assert_array_equal(Rc, Rv)
    np.testing.assert_allclose(Yc, Yv, rtol=1e-9, atol=1e-12)


def test_casadi_law_tracks_like_the_osqp_rti(setup):
    """(2) qrqp law vs the Python RTI with OSQP on the same loop.

    Tolerance: OSQP stops at eps_abs = eps_rel = 1e-5 on the scaled QP residuals
    (optctl.mpc.qp.DEFAULT_OSQP_SETTINGS) while qrqp solves the same QP to its
    active-set exactness (1e-8 on primal/dual residuals), so the first valve command
    may differ by O(1e-5) (normalised) per step; the closed loops then differ by the
    plant's response to that, far below the position noise floor. Measured (N = 8,
    150 steps): max |du| = 2.2e-6, max |dx_L| = 5.7e-9 m on the heave; 4.7e-6 and
    1.4e-8 m on the saturating step (tracking rms equal to 1e-6 relative). Bounds: 1e-5
    (the OSQP tolerance) on u, 1e-7 m on x_L, 0.1 % on the rms.
    """
    nmpc, law, plant, x0 = setup
    U0, S0, X0, _ = _loop(nmpc, plant, x0, heave, 150)
    U1, S1, X1, _ = _loop(law, plant, x0, heave, 150)
    assert np.all(S0 == Status.OK) and np.all(S1 == Status.OK)
    assert np.abs(U1 - U0).max() < 1e-5
    assert np.abs(X1 - X0).max() < 1e-7  # [m]
    ref = heave((np.arange(150) + 1) * DT)
    assert np.sqrt(np.mean((X1[20:] - ref[20:]) ** 2)) < 5e-5  # [m] tracks the heave
    U0, S0, X0, _ = _loop(nmpc, plant, x0, heave_step, 150)
    U1, S1, X1, _ = _loop(law, plant, x0, heave_step, 150)
    assert np.all(S0 == Status.OK) and np.all(S1 == Status.OK) and np.abs(U1).max() == pytest.approx(1.0)
    assert np.abs(U1 - U0).max() < 1e-5
    assert np.abs(X1 - X0).max() < 1e-7  # [m]
    ref = heave_step((np.arange(150) + 1) * DT)
    e0, e1 = (np.sqrt(np.mean((X - ref) ** 2)) for X in (X0, X1))
    assert e1 == pytest.approx(e0, rel=1e-3)


def test_nonfinite_input_gives_finite_command_and_status(setup):
    """(3) NaN/Inf measurement or reference: E_NONFINITE, finite command. The Python
    class centres the valve (u = 0) and drops the plan; ``CasadiLaw.step`` applies the
    generated C's policy (input checked before the graph runs: last command and state
    held), so the graph's own guard (``on_nonfinite``) is seen through the raw function."""
    nmpc, law, plant, x0 = setup
    _, _, _, s = _loop(law, plant, x0, heave, 20)
    assert s[nmpc._sl["valid"]] == 1.0 and s[nmpc._sl["u_prev"]] != 0.0
    r = heave((20 + np.arange(N + 1)) * DT)
    hold = nmpc.casadi_law(on_nonfinite="hold")
    for y, rr in ((np.r_[np.nan, x0[1:], FD_N], r), (np.r_[x0, np.inf], r), (np.r_[x0, FD_N], np.r_[np.nan, r[1:]])):
        u, sn, info = law.step(s, y, rr)
        u_py, sn_py, info_py = nmpc.step(s, y, rr)
        assert info.status == info_py.status == Status.E_NONFINITE
        assert np.all(np.isfinite(u)) and u[0] == s[nmpc._sl["u_prev"]] and u_py[0] == 0.0
        np.testing.assert_array_equal(sn, s)
        # the graph's default guard (the Python class's policy) behind the C-policy step
        u_g, sn_g, st_g, _ = (np.asarray(a, float).reshape(-1) for a in law.function(s, y, rr, law.default_params()))
        assert st_g[0] == Status.E_NONFINITE and u_g[0] == 0.0
        np.testing.assert_array_equal(sn_g, sn_py)
        u, sn, st_h, _ = (np.asarray(a, float).reshape(-1) for a in hold.function(s, y, rr, hold.default_params()))
        assert st_h[0] == Status.E_NONFINITE and u[0] == s[nmpc._sl["u_prev"]]
        assert sn[nmpc._sl["valid"]] == 1.0 and np.all(np.isfinite(sn))


def test_infeasible_qp_falls_back_like_the_python_rti(setup, fast):
    """(4) Piston 1 mm from the stroke end moving out at 2 m/s: the hard stroke bound
    cannot hold, qrqp fails (generated C: non-zero return, fallback core). Without a
    plan: centred valve; with one: the shifted plan's first command, as the Python
    class (HydraulicNMPC._fallback); VM and generated C agree."""
    nmpc, law, plant, x0 = setup
    y_bad = np.r_[nmpc.cyl.stroke_m - 0.001, 2.0, x0[2:], FD_N]
    r = np.full(N + 1, 0.25)
    for s in (law.initial_state(), _loop(law, plant, x0, heave, 20)[3]):
        u, sn, info = law.step(s, y_bad, r)
        u_py, sn_py, info_py = nmpc.step(s, y_bad, r)
        assert info.status == info_py.status == Status.FALLBACK
        assert np.isfinite(u[0]) and abs(u[0]) <= nmpc.u_max
        assert u[0] == pytest.approx(u_py[0], abs=1e-12)
        sl = nmpc._sl
        np.testing.assert_allclose(sn[sl["w"]], sn_py[sl["w"]], rtol=1e-12, atol=1e-12)
        for key in ("u_prev", "valid", "fails", "k"):
            assert sn[sl[key]] == sn_py[sl[key]]
        assert info.diag[2] == -1 and info.diag[3] == sn[sl["fails"]]
        uc, snc, infoc = fast.step(s, y_bad, r)
        assert infoc.status == Status.FALLBACK
        np.testing.assert_allclose(uc, u, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(snc, sn, rtol=1e-9, atol=1e-9)
    # N consecutive failures drop the plan: centred valve
    s = _loop(law, plant, x0, heave, 20)[3]
    for _ in range(N):
        u, s, info = law.step(s, y_bad, r)
        assert info.status == Status.FALLBACK
    assert u[0] == 0.0 and s[nmpc._sl["valid"]] == 0.0


def test_codegen_target_and_trajectory_maker(setup):
    """The former ``nmpc_rti`` law's factory (no target any more: the dense split RTI
    measured faster everywhere) + the seeded closed-loop maker returning (Y, R)."""
    from optctl.mpc import nonlinear

    assert nonlinear.CODEGEN_TARGETS == {}
    factory, maker = nonlinear.nmpc_rti_target, nonlinear.nmpc_cylinder_trajectory
    assert callable(factory)
    _, law, _, _ = setup
    Y, R = maker(law, steps=30, seed=3)
    Y2, R2 = maker(law, steps=30, seed=3)
    assert Y.shape == (30, 5) and R.shape == (30, N + 1) and np.all(np.isfinite(Y))
    np.testing.assert_array_equal(Y, Y2)  # seeded: reproducible
    np.testing.assert_array_equal(R, R2)
    assert not np.array_equal(Y, maker(law, steps=30, seed=4)[0])
