"""Planar 3-RRR plant and laws: AJ-S, Slotine-Li tracking, cross-coupled (s_e1/s_e2), APD."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from optctl.laws.ajs import build_ajs_law
from optctl.laws.crosscoupled import build_apd_law, build_crosscoupled_law, contour_projector
from optctl.laws.slotine_li import build_tracking_law
from optctl.models.planar3rrr import S_RING, Planar3RRR, load_planar3rrr
from optctl.protocol import Status
from optctl.sim.loop import simulate
from optctl.sim.planar_plant import PlanarPlant

Q0 = np.array([0.29, 0.26])


@pytest.fixture(scope="module")
def setup():
    p = load_planar3rrr()
    m = Planar3RRR(p)
    laws = {
        "ajs": build_ajs_law(m),
        "tracking": build_tracking_law(m),
        "cc-se1": build_crosscoupled_law(m, "se1"),
        "cc-se2": build_crosscoupled_law(m, "se2"),
        "apd": build_apd_law(m),
    }
    return p, m, laws


def _ref(m, law, qe, ve=np.zeros(2), th=0.3, thd=0.0):
    if law.nr == 9:
        J = np.asarray(m.f_jac(qe)[0])
        return np.r_[m.ik(qe)[0], J @ ve, np.zeros(3)]
    return np.r_[qe, ve, 0.0, 0.0, th, thd]


def test_step_is_pure_and_sized(setup):
    p, m, laws = setup
    y = m.ik(Q0 + np.array([1e-4, -5e-5]))[0]
    for name, law in laws.items():
        x = law.initial_state(y - 1e-4)
        x_copy = x.copy()
        ref = _ref(m, law, Q0, np.array([0.1, -0.05]))
        u1, xn1, i1 = law.step(x, y, ref)
        u2, xn2, i2 = law.step(x, y, ref)
        np.testing.assert_array_equal(x, x_copy)  # inputs not mutated
        np.testing.assert_array_equal(u1, u2)
        np.testing.assert_array_equal(xn1, xn2)
        assert u1.shape == (3,) and xn1.shape == (law.nx,) and i1.status >= 0
        assert len(law.diag_names) == len(i1.diag), name


def test_ajs_reduces_to_tracking_without_synchronisation(setup):
    p, m, laws = setup
    y = m.ik(Q0)[0] + np.array([2e-3, -1e-3, 5e-4])
    x0 = laws["ajs"].initial_state(y - np.array([1e-4, 0, -2e-4]))
    ref = _ref(m, laws["ajs"], Q0, np.array([0.05, 0.1]))
    pa = laws["ajs"].default_params()
    pa[2] = pa[3] = 0.0  # beta = K_eps = 0
    pt = laws["tracking"].default_params()
    pt[0], pt[1] = pa[0], pa[1]
    ua, _, _ = laws["ajs"].step(x0, y, ref, pa)
    ut, _, _ = laws["tracking"].step(x0, y, ref, pt)
    np.testing.assert_allclose(ua, ut, rtol=1e-12, atol=1e-12)
    # and the synchronisation terms do change the command
    ub, _, _ = laws["ajs"].step(x0, y, ref)
    assert np.max(np.abs(ub - ut)) > 1e-3


def test_torques_are_minimum_norm_and_produce_the_task_force(setup):
    p, m, laws = setup
    rng = np.random.default_rng(1)
    for name, law in laws.items():
        y = m.ik(Q0 + 1e-4 * rng.standard_normal(2))[0] + 1e-6 * rng.standard_normal(3)
        qe = np.asarray(m.f_fk(y)).ravel()
        J = np.asarray(m.f_jac(qe)[0])
        A = np.asarray(m.f_active(qe, np.zeros(3))[2])
        u, _, info = law.step(law.initial_state(y), y, _ref(m, law, Q0))
        assert info.status == Status.OK, name
        np.testing.assert_allclose(A @ u, 0.0, atol=1e-12)  # no internal force
        if law.nr == 8:  # task laws: J^T tau = F (allocation equality)
            F = info.diag[list(law.diag_names).index("Fx_N") : list(law.diag_names).index("Fx_N") + 2]
            np.testing.assert_allclose(J.T @ u, F, rtol=1e-10, atol=1e-10)


def test_contour_projector_is_the_normal_projection():
    import casadi as ca

    for th in (0.0, 0.7, 2.5, -1.2):
        Pi, dPi = (np.asarray(ca.DM(z)) for z in contour_projector(th))
        t = np.array([np.cos(th), np.sin(th)])
        nrm = np.array([-np.sin(th), np.cos(th)])
        np.testing.assert_allclose(Pi @ t, 0, atol=1e-15)
        np.testing.assert_allclose(Pi @ nrm, nrm, atol=1e-15)
        h = 1e-6
        Pp = np.asarray(ca.DM(contour_projector(th + h)[0]))
        Pm = np.asarray(ca.DM(contour_projector(th - h)[0]))
        np.testing.assert_allclose(dPi, (Pp - Pm) / (2 * h), atol=1e-8)


def test_nonfinite_measurement_and_saturation_status(setup):
    p, m, laws = setup
    y = m.ik(Q0)[0]
    for law in laws.values():
        x = law.initial_state(y)
        u, _, info = law.step(x, np.array([np.nan, y[1], y[2]]), _ref(m, law, Q0))
        assert info.status == Status.E_NONFINITE and np.all(u == 0)
        # a 0.1 rad jump of every joint asks for far more than the drive limit
        u, _, info = law.step(x, y + np.array([0.1, -0.1, 0.1]), _ref(m, law, Q0))
        assert info.status == Status.SATURATED and np.max(np.abs(u)) == pytest.approx(p.tau_max_Nm)


def test_compiled_laws_match(setup):
    p, m, laws = setup
    y = m.ik(Q0)[0] + 1e-3
    for law in (laws["ajs"], laws["cc-se1"]):
        fast = law.compiled()
        x = law.initial_state(y - 1e-4)
        ref = _ref(m, law, Q0, np.array([0.1, 0.0]))
        u1, x1, _ = law.step(x, y, ref)
        u2, x2, _ = fast.step(x, y, ref)
        np.testing.assert_allclose(u1, u2, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(x1, x2, rtol=1e-12, atol=1e-14)


def test_plant_quantisation_and_passive_decay(setup):
    p, m, _ = setup
    plant = PlanarPlant(p, Q0, noise_counts=0.0, x0_sigma_m=0.0, realism=False)  # the ideal rigid plant
    rng = np.random.default_rng(2)
    x = np.r_[Q0, 0.2, -0.1, 0.0, 0.0, 0.0]
    y, _ = plant.measure(x, plant.initial_sensor_state(x), rng)
    counts = y / plant.count_rad
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.max(np.abs(y - plant.joint_angles(x))) <= 0.5 * plant.count_rad + 1e-15
    # unforced: friction dissipates, kinetic energy decreases every period
    def ke(xx):
        Me = np.asarray(plant.model.f_task(xx[0:2], xx[2:4])[0])
        return 0.5 * xx[2:4] @ Me @ xx[2:4]

    energies = []
    for _ in range(50):
        energies.append(ke(x))
        x = plant.advance(x, np.zeros(3), np.zeros(3))
    assert np.all(np.diff(energies) < 0) and energies[-1] < 0.1 * energies[0]
    # the drive follows the saturated command with its first-order lag
    x = np.r_[Q0, 0, 0, 0, 0, 0]
    x1 = plant.advance(x, np.array([100.0, 0, 0]), np.zeros(3))
    expect = p.tau_max_Nm * (1 - np.exp(-2 * np.pi * p.bandwidth_Hz * p.dt_s))
    assert x1[4] == pytest.approx(expect, rel=2e-3)


def test_compiled_plant_matches_casadi(setup):
    p, m, _ = setup
    plant = PlanarPlant(p, Q0, realism=False)
    x = np.r_[Q0, 0.1, 0.2, 1.0, -0.5, 0.3]
    u, w = np.array([2.0, -1.0, 0.5]), np.array([0.01, 0.0, -0.02])
    np.testing.assert_allclose(plant.advance(x, u, w), np.asarray(plant.step_function(x, u, w)).ravel(), rtol=1e-12)


@pytest.mark.parametrize("name", ["ajs", "tracking", "cc-se1", "cc-se2", "apd"])
def test_closed_loop_regulation_converges(setup, name):
    """Every law regulates a 2.5 mm initial offset on the mismatched, quantised plant.

    Gains near the tuned ones of the experiments; the joint-space laws keep a larger
    residual: the 30 % unmodelled Coulomb friction over the stiffness K_D*Lambda
    (Slotine-Li has no integral action; AJ-S integrates only the joint disagreement).
    """
    p, m, laws = setup
    law = laws[name].compiled()
    pars = law.default_params()
    tol = 5e-5
    if name == "cc-se1":
        pars[0] = 1.0  # R: the paper's 30 multiplies J^T S J ~ 60 e_t here (see experiment)
    if name == "ajs":
        pars[:4] = [80.0, 5.0, 10.0, 190.0]
        tol = 1e-4
    if name == "tracking":
        pars[:2] = [80.0, 10.0]
        tol = 1e-4
    plant = PlanarPlant(p, Q0, x0_sigma_m=0.0, realism=False)
    n = 250
    ref = np.tile(_ref(m, law, Q0), (n, 1))
    x0 = np.r_[Q0 + np.array([2e-3, -1.5e-3]), 0, 0, 0, 0, 0]
    tr = simulate(plant, law, ref, seed=3, params=pars, x0=x0)
    assert not tr.diverged, tr.message
    err = np.linalg.norm(tr.truth["q_e_m"] - Q0, axis=1)
    assert err[0] > 2e-3 and err[-20:].max() < tol  # 2.5 mm -> < 50-100 um in 0.5 s
    e = tr.truth["q_a_rad"] - m.ik(Q0)[0]
    assert np.abs(e[-20:] @ S_RING.T).max() < 5e-4  # synchronisation errors too


def test_qp_allocation_vs_pseudo_inverse(setup):
    from optctl.experiments.seed004_cc_circle import compare_allocation

    p, m, _ = setup
    rng = np.random.default_rng(4)
    q_e = Q0 + 0.03 * rng.uniform(-1, 1, (30, 2))
    F = rng.normal(0, 20, (30, 2))
    loose = compare_allocation(m, q_e, F, p.tau_max_Nm)
    assert loose["max_diff_Nm"] < 1e-8 and loose["max_residual_qp_N"] < 1e-8  # limits inactive: QP = pinv
    tight = compare_allocation(m, q_e, F, 0.8 * loose["peak_pinv_Nm"])
    assert tight["peak_qp_Nm"] <= 0.8 * loose["peak_pinv_Nm"] + 1e-9
    # the QP keeps J^T tau = F wherever the limits allow it (least squares otherwise);
    # clipping the pseudo-inverse breaks it much more
    assert tight["max_residual_clipped_pinv_N"] > 5 * tight["max_residual_qp_N"]


def test_mismatch_is_active(setup):
    p, m, _ = setup
    exact = PlanarPlant(p, Q0, mismatch=False, compiled=False, realism=False)
    real = PlanarPlant(p, Q0, realism=False)
    x = np.r_[Q0, 0.2, 0.1, 1.0, 0.5, -0.5]
    assert np.max(np.abs(exact.advance(x, np.ones(3), np.zeros(3)) - real.advance(x, np.ones(3), np.zeros(3)))) > 1e-5
    assert dataclasses.asdict(real.model.params) != dataclasses.asdict(p)


@pytest.mark.parametrize("velocity", ["diff-lpf", "kalman"])
def test_velocity_front_ends_on_quantised_ramp(velocity):
    import casadi as ca

    from optctl.laws.ajs import frontend_init, velocity_expr

    dt, count = 0.002, 2 * np.pi / 500000
    x9 = ca.SX.sym("x", 9)
    q = ca.SX.sym("q", 3)
    v, a, xn = velocity_expr(x9, q, 2 * np.pi * 60, 2 * np.pi * 20, dt, velocity, 1e4, count)
    f = ca.Function("fe", [x9, q], [v, a, xn])
    rate = np.array([0.5, -0.3, 1.0])  # [rad/s]
    x = frontend_init(np.zeros(3), velocity)
    vs = []
    for k in range(1, 400):
        qk = np.round(rate * k * dt / count) * count
        vk, ak, x = (np.asarray(z).ravel() for z in f(x, qk))
        vs.append(vk)
    vs = np.array(vs)
    # unbiased after the transient, noise well below one count per sample
    np.testing.assert_allclose(vs[-100:].mean(axis=0), rate, atol=2e-3)
    assert np.max(np.std(vs[-100:], axis=0)) < count / dt


def test_kalman_front_end_law_converges(setup):
    p, m, _ = setup
    law = build_apd_law(m, velocity="kalman").compiled()
    plant = PlanarPlant(p, Q0, x0_sigma_m=0.0, realism=False)
    ref = np.tile(_ref(m, law, Q0), (250, 1))
    x0 = np.r_[Q0 + np.array([2e-3, -1.5e-3]), 0, 0, 0, 0, 0]
    tr = simulate(plant, law, ref, seed=3, x0=x0)
    assert not tr.diverged
    assert np.linalg.norm(tr.truth["q_e_m"][-20:] - Q0, axis=1).max() < 5e-5


def test_internal_force_multiplier_estimate(setup):
    """lambda_hat (003 eq. 16 from the filtered acceleration) tracks the true multiplier."""
    from optctl.experiments.seed003_ajs_line import joint_reference, trapezoid_line

    p, m, laws = setup
    law = laws["ajs"].compiled()
    fine = dataclasses.replace(p, counts_per_rev=2**30)
    plant = PlanarPlant(fine, (0.22, 0.19), mismatch=False, noise_counts=0.0, x0_sigma_m=0.0, realism=False)
    _, pp, v, a, _ = trapezoid_line((0.22, 0.19), (0.35, 0.29), 0.2, 5.0, p.dt_s, 400)
    tr = simulate(plant, law, joint_reference(m, pp, v, a), seed=0)
    lam_hat = tr.diag[:, list(law.diag_names).index("lambda_hat_Nm")]
    lam = np.empty(tr.n)
    for k in range(tr.n):
        qe, ve = tr.truth["q_e_m"][k], tr.truth["v_e_m_s"][k]
        J = np.asarray(m.f_jac(qe)[0])
        lam[k] = float(m.f_fd_active(qe, J @ ve, tr.truth["tau_act_Nm"][k])[1])
    assert np.sqrt(np.mean(lam**2)) > 0.1  # the closure does carry internal load
    assert np.sqrt(np.mean((lam - lam_hat) ** 2)) < 0.2 * np.sqrt(np.mean(lam**2))
