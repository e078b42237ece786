"""The realistic planar 3-RRR plant (issue #18) and the labelled law variants.

Each imperfection of ``[imperfections]`` is checked to act (and to be switchable);
the law variants are checked for what they were introduced for (the unit-consistent
synchronisation error's eigenvalues, the path-frame contour integral, the measured
internal-force term, Slotine-Li + integral reducing to Slotine-Li).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.laws.ajs import build_ajs_law
from optctl.laws.crosscoupled import build_crosscoupled_law
from optctl.laws.slotine_li import build_tracking_i_law, build_tracking_law
from optctl.models.planar3rrr import S_RING, Planar3RRR, load_planar3rrr
from optctl.sim.loop import simulate
from optctl.sim.planar_plant import PlanarPlant, stribeck_friction

Q0 = np.array([0.29, 0.26])


@pytest.fixture(scope="module")
def params():
    return load_planar3rrr()


@pytest.fixture(scope="module")
def model(params):
    return Planar3RRR(params)


@pytest.fixture(scope="module")
def real(params):
    return PlanarPlant(params, Q0, compiled=False)  # single steps here: the CasADi VM, no C build


def test_shipped_file_switches_everything_on(params, real):
    im = params.imperfections
    for k in ("compliance", "calibration", "ripple", "stribeck", "quantisation", "drive_dynamics"):
        assert im[k] is True, k
    assert im["delay_samples"] == 1
    # q_e, v_e, theta_m, omega_m, tau_act, u_prev
    assert real.nx == 16 and set(real.index) == {"q_e", "v_e", "theta_m", "omega_m", "tau_act", "u_prev"}
    ideal = PlanarPlant(params, Q0, realism=False, compiled=False)
    assert ideal.nx == 7


def test_unknown_imperfection_is_a_config_error(params):
    with pytest.raises(ConfigError, match="unknown imperfection 'stiffness'"):
        PlanarPlant(params, Q0, imperfections={"stiffness": 1.0}, compiled=False)


def test_calibration_error_moves_geometry_and_encoders(params, real):
    t = real.true_params
    assert t.A_m != params.A_m and any(d != 0 for d in t.l1_delta_m + t.l2_delta_m)
    assert np.allclose(real.offset_rad, params.imperfections["encoder_offset_rad"])
    # the true mechanism's IK at Q0 differs from the nominal model's by ~ mrad
    qa_true = real.joint_angles(real.rest_state(Q0))
    qa_nom = Planar3RRR(params).ik(Q0)[0]
    d = qa_true - qa_nom
    assert 1e-4 < np.max(np.abs(d)) < 1e-2
    # the readings are not a consistent pose of the nominal model: its FK of them is off
    x = real.rest_state(Q0)
    y = real.encoder_angles(x)
    q_fk = np.asarray(Planar3RRR(params).f_fk(y)).ravel()
    assert 2e-4 < np.linalg.norm(q_fk - Q0) < 3e-3  # the order of the paper's +-1 mm
    # the per-chain-length model still closes: IK -> general FK round trip
    m_true = real.model
    np.testing.assert_allclose(np.asarray(m_true.f_fk(qa_true)).ravel(), Q0, atol=1e-12)


def test_compliance_deflects_and_the_encoder_reads_the_motor(params):
    pl = PlanarPlant(params, Q0, imperfections={"delay_samples": 0, "ripple": False}, compiled=False)
    x = pl.rest_state(Q0)
    u = np.array([3.0, -2.0, 1.0])
    for _ in range(40):
        x = pl.advance(x, u, np.zeros(3))
    link = pl.joint_angles(x)
    motor = x[pl.index["theta_m"]]
    defl = motor - link
    assert np.max(np.abs(defl)) > 1e-5  # torque through the gear spring: deflection
    # the encoders report the motor side (+ offset), not the link
    np.testing.assert_allclose(pl.encoder_angles(x), motor + pl.offset_rad, atol=1e-15)
    rigid = PlanarPlant(params, Q0, imperfections={"delay_samples": 0, "ripple": False, "compliance": False}, compiled=False)
    assert rigid.nx == 7
    xr = rigid.rest_state(Q0)
    np.testing.assert_allclose(rigid.encoder_angles(xr), rigid.joint_angles(xr) + rigid.offset_rad, atol=1e-15)


def test_one_sample_delay(params):
    on = PlanarPlant(params, Q0, imperfections={"ripple": False}, compiled=False)
    off = PlanarPlant(params, Q0, imperfections={"ripple": False, "delay_samples": 0}, compiled=False)
    u = np.array([2.0, 0.0, 0.0])
    x_on = on.advance(on.rest_state(Q0), u, np.zeros(3))
    x_off = off.advance(off.rest_state(Q0), u, np.zeros(3))
    assert np.all(x_on[on.index["tau_act"]] == 0.0)  # the command has not acted yet
    assert x_off[off.index["tau_act"]][0] > 1.0
    np.testing.assert_array_equal(x_on[on.index["u_prev"]], u)
    x_on2 = on.advance(x_on, np.zeros(3), np.zeros(3))  # ... it acts one period later
    np.testing.assert_allclose(x_on2[on.index["tau_act"]], x_off[off.index["tau_act"]], rtol=1e-12)


def test_drive_dynamics_switch_and_saturation(params):
    pl = PlanarPlant(params, Q0, imperfections={"ripple": False, "delay_samples": 0, "drive_dynamics": False}, compiled=False)
    x = pl.advance(pl.rest_state(Q0), np.array([100.0, -1.0, 0.5]), np.zeros(3))
    np.testing.assert_allclose(x[pl.index["tau_act"]], [params.tau_max_Nm, -1.0, 0.5])


def test_stribeck_breakaway_above_coulomb():
    fc, fv = [0.6] * 3, [0.3] * 3
    v = np.array([0.005, 0.02, 1.0])
    f = stribeck_friction(v, fc, fv, 1e-3, 1.4, 0.02)
    plain = stribeck_friction(v, fc, fv, 1e-3, 1.0, 0.02)
    assert f[0] > 1.3 * 0.6 and f[0] > plain[0] + 0.2  # near-static: breakaway level
    assert f[2] == pytest.approx(plain[2], abs=1e-12)  # well above v_s: Coulomb + viscous


def test_ripple_is_periodic_in_the_motor_angle(params):
    a = PlanarPlant(params, Q0, imperfections={"delay_samples": 0, "stribeck": False}, compiled=False)
    b = PlanarPlant(params, Q0, imperfections={"delay_samples": 0, "stribeck": False, "ripple": False}, compiled=False)
    u = np.array([5.0, 5.0, 5.0])
    xa, xb = a.rest_state(Q0), b.rest_state(Q0)
    diffs = []
    for _ in range(30):
        xa, xb = a.advance(xa, u, np.zeros(3)), b.advance(xb, u, np.zeros(3))
        diffs.append(np.max(np.abs(xa[a.index["omega_m"]] - xb[b.index["omega_m"]])))
    assert max(diffs) > 1e-4  # 2 % ripple + cogging change the motion


def test_realism_false_is_the_ideal_plant(params):
    ideal = PlanarPlant(params, Q0, realism=False, compiled=False)
    assert ideal.true_params.A_m == params.A_m and np.all(ideal.offset_rad == 0)
    assert ideal.opts["compliance"] is False and ideal.opts["delay_samples"] == 0


def test_unit_consistent_sync_error_eigenvalues(model):
    """J^T S J (the paper-literal s_e1 map) has eigenvalues of tens per m^2: with the
    paper's R = 30 the integral pole is far beyond the 2 ms sampling; J^+ S J is
    dimensionless with eigenvalues of positive real part (the Lyapunov condition)."""
    S = S_RING
    for qe in (np.array([0.29, 0.31]), np.array([0.35, 0.25]), np.array([0.23, 0.25])):
        J = np.asarray(model.f_jac(qe)[0])
        lit = np.linalg.eigvals(J.T @ S @ J)
        con = np.linalg.eigvals(np.linalg.pinv(J) @ S @ J)
        assert np.min(np.abs(lit)) * 30 * 0.002 > 1.0  # R |lambda| dt > 1: unstable integral at R = 30
        assert np.all(con.real > 0.2) and np.max(np.abs(con)) < 3.0


def test_cc_variants_regulate_where_the_literal_se1_fails(params, model):
    """Regulation of a 2 mm offset on the ideal plant at the paper's gains: the
    unit-consistent s_e1 converges, the paper-literal one does not (the defect)."""
    plant = PlanarPlant(params, Q0, x0_sigma_m=0.0, realism=False)
    ref = np.tile(np.r_[Q0, 0, 0, 0, 0, 0.3, 0.0], (200, 1))
    x0 = np.r_[Q0 + np.array([2e-3, -1.5e-3]), 0, 0, 0, 0, 0]
    res = {}
    for sync in ("se1", "se1-jpinv", "se2-path"):
        tr = simulate(plant, build_crosscoupled_law(model, sync).compiled(), ref, seed=3, x0=x0)
        err = np.linalg.norm(tr.truth["q_e_m"] - Q0, axis=1)
        res[sync] = np.inf if tr.diverged else float(err[-20:].max())
    assert res["se1-jpinv"] < 1e-4 and res["se2-path"] < 1e-4
    assert res["se1"] > 1e-3


def test_path_frame_integral_has_no_tangential_component(model):
    """The se2-path integral state only carries the normal (contour) error."""
    law = build_crosscoupled_law(model, "se2-path")
    y = model.ik(Q0)[0]
    th = 0.7
    t = np.array([np.cos(th), np.sin(th)])
    x = law.initial_state(y)
    # desired point displaced along the tangent: zero contour error, no integration
    u, xn, _ = law.step(x, y, np.r_[Q0 + 1e-3 * t, 0, 0, 0, 0, th, 0.0])
    assert abs(xn[9]) < 1e-9 and xn[10] == 0.0
    nrm = np.array([-np.sin(th), np.cos(th)])
    u, xn, _ = law.step(x, y, np.r_[Q0 + 1e-3 * nrm, 0, 0, 0, 0, th, 0.0])
    assert xn[9] == pytest.approx(-1e-3 * law.dt_s, rel=1e-3)


def test_ajs_paper_carries_the_measured_internal_force(params, model):
    lp = build_ajs_law(model, internal_force="measured")
    lj = build_ajs_law(model)
    assert lp.name == "ajs-paper" and lj.name == "ajs"
    y = model.ik(Q0)[0]
    x = lp.initial_state(y - 1e-5)
    x[12:15] = [1.0, 2.0, -0.5]  # previous torque with an internal component
    ref = np.r_[y, np.zeros(6)]
    u, _, info = lp.step(x, y, ref)
    A = np.asarray(model.f_active(np.asarray(model.f_fk(y)).ravel(), np.zeros(3))[2]).ravel()
    lam_hat = info.diag[list(lp.diag_names).index("lambda_hat_Nm")]
    assert abs(lam_hat) > 0.1
    assert A @ u == pytest.approx(lam_hat, rel=1e-9)  # internal torque = the measured multiplier
    u2, _, _ = lj.step(x, y, ref)
    assert abs(A @ u2) < 1e-12  # projection form: none
    with pytest.raises(ConfigError):
        build_ajs_law(model, internal_force="guess")


def test_tracking_i_reduces_to_tracking(model):
    ti, t = build_tracking_i_law(model), build_tracking_law(model)
    y = model.ik(Q0)[0] + np.array([1e-3, -5e-4, 2e-4])
    x = t.initial_state(y - 1e-4)
    ref = np.r_[model.ik(Q0)[0], np.zeros(6)]
    p = ti.default_params()
    p[2] = 0.0  # beta = 0
    np.testing.assert_allclose(ti.step(x, y, ref, p)[0], t.step(x, y, ref)[0], rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(ti.step(x, y, ref)[0] - t.step(x, y, ref)[0])) > 1e-3


def test_params_without_the_section_load_as_ideal(tmp_path):
    from optctl.models.config import params_path

    text = params_path("planar3rrr").read_text()
    cut = text[: text.index("\n[imperfections]")]
    f = tmp_path / "old.toml"
    f.write_text(cut)
    p = load_planar3rrr(f)
    assert p.imperfections["compliance"] is False and p.imperfections["calibration"] is False
    assert dataclasses.replace(p).imperfections["delay_samples"] == 0
