"""Seed 001 per-term ablations (issue 15 section 4): no feedback linearisation, fixed-prior curve.

- The cascade law's ``feedback_linearisation`` flag (:func:`optctl.laws.cascade.inner_loop_expr`):
  the default is the paper's law bit for bit — compared with outputs recorded from the law
  *before* the flag existed (``tests/data/seed001_cascade_golden.npz``: zju6dof design, 150
  steps of a recorded input, the DOB + Kalman law at seed 001's tuned cascade-dob gains and
  the fixed-prior + difference law at its defaults; recorded at commit 37edc25); with the
  flag off the command is the hand-computed :math:`v/g_0`, and the paper's command makes the
  design model's force rate equal :math:`v` (eq. 31 with eq. 34) where the linear one does not.
- ``cascade-nofl`` in the experiment is that law with cascade-dob's gains.
- The fixed-prior sensitivity curve (``extra["prior_curve"]``) on short runs: keys, seeds,
  factors, finite values, and the offset a wrong prior causes (low prior: legs sag).
"""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from optctl.laws.cascade import build_cascade_law, g_floor, g_linear, inner_loop_expr
from optctl.models.hydraulics import fluid_force, inner_loop_fg, pressure_rates
from optctl.models.stewart import load_platform
from optctl.protocol import Status

from optctl.experiments._seed001_common import (CONTROLLERS, PRIOR_CURVE_FACTORS, PRIOR_CURVE_SEEDS,
                                                controller_law, controller_params, sensor_variance_m2)
from optctl.experiments.seed001_dob_cascade import EXPERIMENT as E

GOLDEN = Path(__file__).parent / "data" / "seed001_cascade_golden.npz"
CASES = {"dob_kalman": dict(dob=True, velocity="kalman"),
         "prior_diff": dict(dob=False, velocity="diff", Fd_prior_N=1250.0)}


@pytest.fixture(scope="module")
def pf():
    return load_platform("zju6dof")


@pytest.fixture(scope="module")
def golden():
    return dict(np.load(GOLDEN))


def _replay(law, Y, R, p):
    """Step ``law`` through the recorded inputs from its initial state: (u, x, status, diag)."""
    x = law.initial_state(Y[0])
    out = {"u": [], "x": [], "status": [], "diag": [], "x_in": []}
    for k in range(len(Y)):
        out["x_in"].append(x)
        u, x, info = law.step(x, Y[k], R[k], p)
        out["u"].append(u)
        out["x"].append(x)
        out["status"].append(info.status)
        out["diag"].append(np.asarray(info.diag))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("flag", [None, True])
def test_default_law_is_the_recorded_paper_law(pf, golden, case, flag):
    # bit for bit on the CasADi build that recorded it (3.8.2); 1e-12 relative leaves room for
    # another build's operation order, still far below any change of the law (>= 0.05 of full
    # scale on this input: test_no_fl_law_on_the_recorded_input_is_v_over_g0)
    kw = dict(CASES[case]) if flag is None else dict(CASES[case], feedback_linearisation=flag)
    law = build_cascade_law(pf, dt_s=0.002, **kw)
    p = golden[f"{case}_p"]
    rec = _replay(law, golden["Y"], golden["R"], p)
    np.testing.assert_array_equal(rec["status"], golden[f"{case}_status"], err_msg=f"{case} status")
    for k in ("u", "x", "diag"):
        np.testing.assert_allclose(rec[k], golden[f"{case}_{k}"], rtol=1e-12, atol=1e-12 * np.abs(golden[f"{case}_{k}"]).max(),
                                   err_msg=f"{case} {k}")


def test_g0_is_eq33_at_the_linearisation_point(pf):
    c = pf.cylinder
    Pm = 0.5 * (c.p_supply_Pa + c.p_return_Pa)
    f, g_ext = inner_loop_fg(0.5 * c.stroke_m, 0.0, Pm, Pm, 1.0, c)
    _, g_ret = inner_loop_fg(0.5 * c.stroke_m, 0.0, Pm, Pm, -1.0, c)
    assert f == 0.0 and g_ext == pytest.approx(g_ret, rel=1e-12)  # the branches coincide there
    assert g_linear(c) == pytest.approx(g_ext, rel=1e-12) and g_linear(c) == pytest.approx(50 * g_floor(c))


def _inner(c, fl):
    xL, vL, P1, P2, Fpd, dFpd, ki = (ca.SX.sym(s) for s in ("xL", "vL", "P1", "P2", "Fpd", "dFpd", "ki"))
    il = inner_loop_expr(c, xL, vL, P1, P2, Fpd, dFpd, ki, u_max=10.0, feedback_linearisation=fl)
    return ca.Function("il", [xL, vL, P1, P2, Fpd, dFpd, ki], [il["u"], il["v"], il["f"], il["g"]])


def test_feedback_linearisation_makes_the_design_force_rate_v_and_the_linear_loop_does_not(pf):
    c = pf.cylinder
    fl, lin = _inner(c, True), _inner(c, False)
    A1, A2 = c.A1_m2, c.A2_m2
    # a moving, loaded leg off the linearisation point: extending at 0.05 m/s, 8 / 3 MPa
    pt = (0.12, 0.05, 8e6, 3e6, 1.1 * (A1 * 8e6 - A2 * 3e6), 2e4, 300.0)
    u1, v1, f1, g1 = (float(a) for a in fl(*pt))
    u0, v0, f0, g0 = (float(a) for a in lin(*pt))
    assert v1 == v0 and f1 == f0 and f1 < 0  # eq. 35 is common; the drift of eq. 32 is there
    assert u1 == pytest.approx((v1 - f1) / g1, rel=1e-12) and u0 == pytest.approx(v0 / g_linear(c), rel=1e-12)
    assert g0 == pytest.approx(g_linear(c), rel=1e-12)

    def force_rate(u):  # design model (constant beta_e), static valve x_v = u: A1 dP1/dt - A2 dP2/dt
        dP1, dP2 = pressure_rates(pt[0], pt[1], pt[2], pt[3], u, c, air_release=False)
        return A1 * dP1 - A2 * dP2

    assert force_rate(u1) == pytest.approx(v1, rel=1e-9)  # dFp/dt = f + g u = v: eq. 36 exact
    assert abs(force_rate(u0) - v0) > 0.1 * abs(v0)  # without the inversion it is not
    # at the linearisation point (mid-stroke, at rest, mean pressure) both commands agree
    Pm = 0.5 * (c.p_supply_Pa + c.p_return_Pa)
    mid = (0.5 * c.stroke_m, 0.0, Pm, Pm, 1000.0, 5e3, 300.0)
    assert float(lin(*mid)[0]) == pytest.approx(float(fl(*mid)[0]), rel=1e-12)


def test_no_fl_law_on_the_recorded_input_is_v_over_g0(pf, golden):
    """Same state update, the command the hand computation gives, and a non-zero difference."""
    p = golden["dob_kalman_p"]
    Y, R = golden["Y"], golden["R"]
    law = build_cascade_law(pf, dt_s=0.002, feedback_linearisation=False, **CASES["dob_kalman"])
    rec = _replay(law, Y, R, p)
    n, c = pf.n, pf.cylinder
    names = list(law.param_names)
    ki = p[names.index("ki_per_s")]
    assert p[names.index("kff")] == 1.0
    Fp, Fpd, v_hat = rec["diag"][:, :n], rec["diag"][:, n : 2 * n], rec["diag"][:, 3 * n : 4 * n]
    dF = rec["x"][:, -n:]  # the filtered force-rate feed-forward of this step
    np.testing.assert_allclose(Fp, fluid_force(Y[:, n : 2 * n], Y[:, 2 * n :], c), rtol=1e-12)
    v = dF - ki * (Fp - Fpd)
    np.testing.assert_allclose(rec["u"], np.clip(v / g_linear(c), -c.u_max, c.u_max), rtol=1e-9, atol=1e-12)
    assert np.all(rec["status"] == int(Status.OK))
    # the state update does not depend on the command: step the FL law from the same states
    fl = build_cascade_law(pf, dt_s=0.002, **CASES["dob_kalman"])
    u_fl = np.empty_like(rec["u"])
    for k in range(len(Y)):
        u_fl[k], x_fl, _ = fl.step(rec["x_in"][k], Y[k], R[k], p)
        np.testing.assert_array_equal(x_fl, rec["x"][k])
    # the paper's command on the same states: (v - f)/g with eqs. 32-33 by hand
    xL = Y[:, :n] - pf.params.q_min_m
    f, g_e = inner_loop_fg(xL, v_hat, Y[:, n : 2 * n], Y[:, 2 * n :], 1.0, c)
    _, g_r = inner_loop_fg(xL, v_hat, Y[:, n : 2 * n], Y[:, 2 * n :], -1.0, c)
    g = np.maximum(np.where(v - f >= 0, g_e, g_r), g_floor(c))
    np.testing.assert_allclose(u_fl, np.clip((v - f) / g, -c.u_max, c.u_max), rtol=1e-9, atol=1e-12)
    # the removed term is not zero on this input: the commands differ by more than 0.05 of full scale
    assert np.max(np.abs(u_fl - rec["u"])) > 0.05


def test_cascade_nofl_controller_is_the_no_fl_law_with_cascade_dob_gains(pf, golden):
    assert CONTROLLERS.index("cascade-nofl") > CONTROLLERS.index("cascade-prior-hi")
    design = E.plant().design
    law = controller_law("cascade-nofl", design, 0.002)
    ref = build_cascade_law(design, dob=True, velocity="kalman", dt_s=0.002, feedback_linearisation=False,
                            kalman_R_m2=sensor_variance_m2(design))
    g = {k: float(golden["dob_kalman_p"][list(law.param_names).index(k)])
         for k in ("lam_per_s", "phi_m_s", "ki_per_s", "ko_per_s", "m_kg")}
    p = controller_params("cascade-nofl", law, g, prior_N=999.0)  # the prior is ignored: DOB on
    assert np.all(p[-design.n :] == 0.0)
    p_dob = controller_params("cascade-dob", controller_law("cascade-dob", design, 0.002), g)
    np.testing.assert_array_equal(p, p_dob)
    Y, R = golden["Y"][:40], golden["R"][:40]
    a, b = _replay(law, Y, R, p), _replay(ref, Y, R, p)
    np.testing.assert_allclose(a["u"], b["u"], rtol=1e-9, atol=1e-12)
    d = _replay(controller_law("cascade-dob", design, 0.002), Y, R, p)
    assert np.max(np.abs(a["u"] - d["u"])) > 0.05


def test_prior_curve_rows_have_the_shape_and_the_sign_of_the_offset():
    g = {"lam_per_s": 89.56489932746942, "phi_m_s": 0.0946838486225107, "ki_per_s": 389.19916659871114,
         "ko_per_s": 10.232481795210827, "m_kg": 190.60482245691838}  # tests/test_seed001.py's recorded gains
    rows = E.prior_curve_rows(g, 1281.5, 2.0, 0)
    seeds = sorted(set(PRIOR_CURVE_SEEDS) | {0})
    assert len(rows) == len(seeds) * (1 + len(PRIOR_CURVE_FACTORS))
    keys = {"factor", "prior_N", "seed", "controller", "diverged", "rmse_joint_mm", "max_joint_mm",
            "mean_joint_mm", "sat_fraction", "valve_sat_fraction", "roughness"}
    for r in rows:
        assert set(r) == keys, r
        assert not r["diverged"] and 0.0 <= r["valve_sat_fraction"] <= r["sat_fraction"] <= 1.0
        assert all(math.isfinite(r[k]) for k in ("rmse_joint_mm", "max_joint_mm", "mean_joint_mm", "roughness"))
        if r["factor"] is None:
            assert r["controller"] == "cascade-dob" and r["prior_N"] == 0.0
        else:
            assert r["prior_N"] == pytest.approx(r["factor"] * 1281.5)
    assert {(r["seed"], r["factor"]) for r in rows} == {(s, f) for s in seeds for f in (None, *PRIOR_CURVE_FACTORS)}
    for s in seeds:
        by_f = {r["factor"]: r for r in rows if r["seed"] == s}
        # a low prior under-compensates the load (legs sag: q_d - q > 0), a high one over-compensates
        assert by_f[0.25]["mean_joint_mm"] > 0 > by_f[2.0]["mean_joint_mm"]
        # the far priors are worse than the right one, and the observer beats every prior
        assert by_f[0.25]["rmse_joint_mm"] > 1.5 * by_f[1.0]["rmse_joint_mm"]
        assert by_f[2.0]["rmse_joint_mm"] > 1.5 * by_f[1.0]["rmse_joint_mm"]
        assert by_f[None]["rmse_joint_mm"] < min(r["rmse_joint_mm"] for f, r in by_f.items() if f is not None)
