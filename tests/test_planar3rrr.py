"""Planar 3-RRR model (seeds 003/004): kinematics, Jacobians, dynamics, Pinocchio cross-check."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.exceptions import ConfigError, ModelError
from optctl.models.planar3rrr import Planar3RRR, load_planar3rrr

CENTRE = np.array([0.29, 0.25])


@pytest.fixture(scope="module")
def model() -> Planar3RRR:
    return Planar3RRR(load_planar3rrr())


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return CENTRE + rng.uniform(-0.08, 0.08, size=(n, 2))


def test_params_validated(tmp_path):
    p = load_planar3rrr()
    assert p.A_m[1] == (0.433, 0.0) and p.l1_m == 0.244
    from optctl.models.config import params_path

    text = params_path("planar3rrr").read_text().replace("elbow_sign = [1.0, 1.0, 1.0]", "elbow_sign = [1.0, 0.5, 1.0]")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match="elbow_sign"):
        load_planar3rrr(bad)
    text2 = params_path("planar3rrr").read_text().replace("m1_kg = 0.80", "m1_kg = -0.80")
    bad.write_text(text2)
    with pytest.raises(ConfigError, match="m1_kg"):
        load_planar3rrr(bad)


def test_true_plant_is_mismatched():
    p = load_planar3rrr()
    t = p.true_plant()
    assert t.m1_kg == pytest.approx(p.m1_kg * p.mismatch["mass_factor"])
    assert t.f_c_Nm[0] == pytest.approx(p.f_c_Nm[0] * p.mismatch["f_c_factor"])
    assert t.l1_m == p.l1_m


def test_ik_fk_round_trip(model):
    for qe in _poses(30, 1):
        qa, qb = model.ik(qe)
        np.testing.assert_allclose(model.fk(qa), qe, atol=1e-12)
        # every chain tip reaches P
        for i in range(3):
            tip = model.A[i] + model.l1 * np.array([np.cos(qa[i]), np.sin(qa[i])]) + model.l2 * np.array(
                [np.cos(qa[i] + qb[i]), np.sin(qa[i] + qb[i])]
            )
            np.testing.assert_allclose(tip, qe, atol=1e-12)
        # stable branch: elbow sign fixed, relative angle sign = -sigma
        assert np.all(np.sign(qb) == -np.array(model.params.elbow_sign))


def test_ik_is_continuous_over_workspace(model):
    # a fine path across the workspace: no branch switch, no 2 pi jumps
    path = CENTRE + np.c_[np.linspace(-0.08, 0.08, 400), 0.05 * np.sin(np.linspace(0, 6, 400))]
    qa = np.array([model.ik(p)[0] for p in path])
    assert np.max(np.abs(np.diff(qa, axis=0))) < 0.02


def test_jacobians_vs_finite_differences(model):
    h = 1e-6
    for qe in _poses(10, 2):
        J, Jp = model.jacobians(qe)
        for k in range(2):
            dq = np.zeros(2)
            dq[k] = h
            qa_p, qb_p = model.f_ik(qe + dq)
            qa_m, qb_m = model.f_ik(qe - dq)
            np.testing.assert_allclose(J[:, k], (np.array(qa_p) - np.array(qa_m)).ravel() / (2 * h), rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(Jp[:, k], (np.array(qb_p) - np.array(qb_m)).ravel() / (2 * h), rtol=1e-6, atol=1e-7)
        # FK Jacobian is a left inverse of J on consistent configurations
        qa, _ = model.ik(qe)
        Jfk = np.zeros((2, 3))
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            Jfk[:, k] = (np.array(model.f_fk(qa + d)) - np.array(model.f_fk(qa - d))).ravel() / (2 * h)
        np.testing.assert_allclose(Jfk @ J, np.eye(2), atol=1e-6)


def test_jdot_v_vs_finite_differences(model):
    h = 1e-6
    rng = np.random.default_rng(3)
    for qe in _poses(5, 3):
        ve = rng.normal(0, 0.3, 2)
        Jdv = np.asarray(model.f_task(qe, ve)[3]).ravel()
        Jp_ = np.asarray(model.f_jac(qe + h * ve)[0])
        Jm_ = np.asarray(model.f_jac(qe - h * ve)[0])
        np.testing.assert_allclose(Jdv, (Jp_ - Jm_) @ ve / (2 * h), rtol=1e-5, atol=1e-8)


def test_singular_and_outside_poses_raise(model):
    d = CENTRE - model.A[0]
    stretched = model.A[0] + d / np.linalg.norm(d) * (model.l1 + model.l2) * 0.99995
    with pytest.raises(ModelError, match="singular"):
        model.ik(stretched)
    with pytest.raises(ModelError, match="outside the workspace"):
        model.ik(model.A[0] + d / np.linalg.norm(d) * 0.6)
    # the measure is well away from the threshold on the test paths
    assert float(model.f_sing(CENTRE)) > 0.5


def _ddt(f, qe, ve, h=1e-6):
    return (np.asarray(f(qe + h * ve)) - np.asarray(f(qe - h * ve))) / (2 * h)


def test_task_inertia_and_skew_symmetry(model):
    rng = np.random.default_rng(4)
    for qe in _poses(5, 4):
        ve = rng.normal(0, 0.3, 2)
        Me, Ce, _, _ = (np.asarray(x) for x in model.f_task(qe, ve))
        assert np.all(np.linalg.eigvalsh(Me) > 0)
        np.testing.assert_allclose(Me, Me.T, atol=1e-14)
        Medot = _ddt(lambda q: model.f_task(q, ve)[0], qe, ve)
        N = Medot - 2 * Ce
        np.testing.assert_allclose(N + N.T, 0, atol=1e-6 * np.abs(Me).max())


def test_active_form_properties_and_equivalence(model):
    rng = np.random.default_rng(5)
    for qe in _poses(5, 5):
        ve = rng.normal(0, 0.3, 2)
        J, _ = model.jacobians(qe)
        va = J @ ve
        Ma, Ca, A, Adv = (np.asarray(x) for x in model.f_active(qe, va))
        Me, Ce, _, Jdv = (np.asarray(x) for x in model.f_task(qe, ve))
        assert np.all(np.linalg.eigvalsh(Ma) > 0)  # M_a positive definite (003 Sec. III)
        np.testing.assert_allclose(A @ J, 0, atol=1e-12)  # A q_a' = 0 on feasible motion
        np.testing.assert_allclose(J.T @ Ma @ J, Me, rtol=1e-10)
        # Coriolis vectors agree: J^T (M_a J' v + C_a J v) = C_e v
        np.testing.assert_allclose(J.T @ (Ma @ Jdv.ravel() + Ca @ va), Ce @ ve, rtol=1e-8, atol=1e-12)
        # M_a' - 2 C_a skew along the feasible motion
        Madot = _ddt(lambda q: model.f_active(q, va)[0], qe, ve)
        N = Madot - 2 * Ca
        np.testing.assert_allclose(N + N.T, 0, atol=1e-6 * np.abs(Ma).max())
        # A' q' by finite differences of A
        Adot = _ddt(lambda q: model.f_active(q, va)[2], qe, ve)
        np.testing.assert_allclose(Adv.ravel(), Adot @ va, rtol=1e-5, atol=1e-9)
        # the two forward dynamics agree: q_a'' = J q_e'' + J' q_e'
        tau = rng.normal(0, 3, 3)
        ae = np.asarray(model.f_fd_task(qe, ve, tau)).ravel()
        aa, lam = model.f_fd_active(qe, va, tau)
        np.testing.assert_allclose(np.asarray(aa).ravel(), J @ ae + Jdv.ravel(), rtol=1e-9, atol=1e-12)


def test_pinocchio_constraint_dynamics_cross_check(model):
    pin = pytest.importorskip("pinocchio")
    pm, cms, order = model.pinocchio_model()
    data = pm.createData()
    cds = pin.StdVec_RigidConstraintData()
    for c in cms:
        cds.append(c.createData())
    pin.initConstraintDynamics(pm, data, cms, cds)
    rng = np.random.default_rng(6)
    for qe in _poses(20, 6):
        ve = rng.normal(0, 0.4, 2)
        tau = rng.normal(0, 5, 3)
        qa, qb = model.ik(qe)
        J, Jp = model.jacobians(qe)
        th, dth = np.r_[qa, qb], np.r_[J @ ve, Jp @ ve]
        f = np.asarray(model.f_friction(J @ ve)).ravel()
        tt = np.r_[tau - f, 0.0, 0.0, 0.0]
        prox = pin.ProximalSettings(1e-14, 1e-12, 1e-10, 100)
        a = pin.constraintDynamics(pm, data, th[order], dth[order], tt[order], cms, cds, prox)
        a_th = np.zeros(6)
        a_th[order] = a
        aa, _ = model.f_fd_active(qe, J @ ve, tau)
        aa = np.asarray(aa).ravel()
        assert np.linalg.norm(a_th[:3] - aa) <= 1e-8 * np.linalg.norm(aa)
        ae = np.asarray(model.f_fd_task(qe, ve, tau)).ravel()
        Jdv = np.asarray(model.f_task(qe, ve)[3]).ravel()
        ae_pin = np.linalg.lstsq(J, a_th[:3] - Jdv, rcond=None)[0]
        assert np.linalg.norm(ae_pin - ae) <= 1e-8 * np.linalg.norm(ae)
