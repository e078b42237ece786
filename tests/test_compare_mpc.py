"""compare-analytic-mpc, shortened (the CI check of issue 8).

Runs the experiment at its ``ci_duration_s`` on seed 0 (sensor-noise seed; plant
mismatch seed 0) and checks that every MPC variant stays finite and within the
constraints it enforces, and that on the constrained scenario the best MPC variant
asks for less beyond the valve limit (``constraint_violation``) than the analytic
cascade. Also unit checks of the glue (:mod:`optctl.laws.mpc_cascade`).
"""

from __future__ import annotations

import numpy as np
import pytest

from optctl.experiments.compare_analytic_mpc import (
    CONTROLLERS,
    EXPERIMENT,
    MPC_CONTROLLERS,
    STROKE_MARGIN_M,
    _preview,
)
from optctl.laws.mpc_cascade import valve_velocity_limits
from optctl.models.hydraulics import load_cylinder, orifice_flows
from optctl.runner import Progress


#: The recorded result of the cascade-dob tuning this experiment runs on zju6dof
#: (:meth:`CompareAnalyticMPC.cascade_gains`, built-in rig: seed 001's *pre-policy* procedure,
#: grid then coordinate search, 6 s runs, noise seed 1000, which compare_analytic_mpc still runs
#: through ``_seed001_common.GRIDS / STAGES / cost_function``; seed 001 itself now tunes by
#: ``optctl.tuning_policy``, issue 15); 78 evaluations, cost 2.606e-5;
#: ``EXPERIMENT.cascade_gains(0, Progress(False))`` on 2026-12-16, identical before and after the
#: public-API refactor 9605b85. Repeating its 78 six-second runs here took most of this file's time.
RECORDED_CASCADE_TUNING = {
    "gains": {"lam_per_s": 140.0, "phi_m_s": 0.3, "ki_per_s": 420.0, "m_kg": 132.33333333333331, "ko_per_s": 120.0},
    "cost": 2.6060145816608413e-05,
    "evaluations": 78,
    "procedure": "seed001-dob-cascade's cascade-dob procedure (recorded result, see tests/test_compare_mpc.py)",
}


@pytest.fixture(scope="module")
def result():
    mp = pytest.MonkeyPatch()
    mp.setattr(EXPERIMENT, "cascade_gains", lambda *a, **k: dict(RECORDED_CASCADE_TUNING))
    try:
        return EXPERIMENT.run(EXPERIMENT.ci_duration_s, 0, Progress(False))
    finally:
        mp.undo()


def test_valve_velocity_limits_satisfy_the_orifice_law():
    """At the returned speed the orifice flows equal A1 v and A2 v with A1 P1 - A2 P2 = F."""
    cyl = load_cylinder("zju6dof")
    F = 1300.0
    v_ext, v_ret = valve_velocity_limits(cyl, F)
    assert 0.2 < v_ext < 2.0 and 0.2 < v_ret < 2.0
    A1, A2 = cyl.A1_m2, cyl.A2_m2
    den = A1 + A2**3 / A1**2
    # extend: P1 = Ps - (A1 v / kq)^2, P2 = Pr + (A2 v / kq)^2
    P1 = cyl.p_supply_Pa - (A1 * v_ext / cyl.kq) ** 2
    P2 = cyl.p_return_Pa + (A2 * v_ext / cyl.kq) ** 2
    assert A1 * P1 - A2 * P2 == pytest.approx(F, rel=1e-9)
    Q1, Q2 = (float(q) for q in orifice_flows(1.0, P1, P2, cyl))
    assert Q1 == pytest.approx(A1 * v_ext, rel=1e-3) and Q2 == pytest.approx(A2 * v_ext, rel=1e-3)
    P1 = cyl.p_return_Pa + (A1 * v_ret / cyl.kq) ** 2
    P2 = cyl.p_supply_Pa - (A2 * v_ret / cyl.kq) ** 2
    assert A1 * P1 - A2 * P2 == pytest.approx(F, rel=1e-9)
    assert den > 0


def test_preview_rows_hold_the_last_sample():
    q = np.arange(12.0).reshape(4, 3)
    P = _preview(q, 2)
    assert P.shape == (4, 9)
    np.testing.assert_array_equal(P[0], [0, 1, 2, 3, 4, 5, 6, 7, 8])
    np.testing.assert_array_equal(P[3], [9, 10, 11] * 3)


def test_every_controller_ran_on_every_scenario(result):
    names = {r.name for r in result.runs}
    for sc in ("heave", "multiaxis", "constrained"):
        for c in CONTROLLERS:
            assert f"{sc}/{c}" in names


def test_mpc_variants_finite_and_within_constraints(result):
    for r in result.runs:
        sc, c = r.name.split("/")
        if c not in MPC_CONTROLLERS:
            continue
        assert not r.diverged, (r.name, r.message)
        s = r.series
        for k in ("e_joint_m", "u", "u_request", "Fp_N"):
            assert np.all(np.isfinite(s[k])), (r.name, k)
        assert np.max(np.abs(s["u"])) <= 1.0 + 1e-12  # applied valve commands within +-u_max
        # the stroke band the MPCs enforce (soft bounds): never left
        assert r.metrics["violation_stroke_mm"] == 0.0, r.name
        assert r.metrics["violation_force_N"] == 0.0, r.name
        for k in ("rmse_joint_mm", "max_task_mm", "rmse_sync_mm", "step_us_median", "step_us_p99",
                  "qp_iters_median", "constraint_violation"):
            assert np.isfinite(r.metrics[k]), (r.name, k)
        if c == "nmpc-rti":  # the valve command is a bounded QP variable
            assert r.metrics["constraint_violation"] == 0.0


def test_best_mpc_winds_up_less_than_the_cascade_when_constrained(result):
    cv = {r.name.split("/")[1]: r.metrics["constraint_violation"] for r in result.runs
          if r.name.startswith("constrained/")}
    assert cv["cascade-dob"] > 0.1  # the scenario does drive the cascade into the valve limit
    best = min(cv[c] for c in MPC_CONTROLLERS if c != "nmpc-rti")  # the force-commanding variants
    assert best < cv["cascade-dob"], cv
    assert min(cv[c] for c in MPC_CONTROLLERS) < cv["cascade-dob"]


def test_solver_comparisons_reported(result):
    rv = result.extra["rti_vs_ipopt"]
    assert np.isfinite(rv["cost_ratio_rti_over_ipopt"]) and rv["cost_ratio_rti_over_ipopt"] > 0
    ws = result.extra["warm_start"]
    assert ws["warm"]["qp_iters_mean"] > 0 and ws["cold"]["qp_iters_mean"] > 0


def test_force_cascade_measurement_and_nonfinite_guard():
    """The MPC sees [q - q_n, v_hat, A1 P1 - A2 P2] per leg; a NaN measurement holds the state."""
    from optctl.protocol import Status

    c = EXPERIMENT.mpc_controller("mpc-offset-free", 150.0, 20.0)
    D = EXPERIMENT.design()
    d = D["platform"]
    cyl = d.cylinder
    n = d.n
    q = D["q_n"] + 0.01 * np.arange(n)
    P1 = np.full(n, 5e6)
    P2 = np.full(n, 3e6)
    y = np.r_[q, P1, P2]
    s = c.initial_state(y)
    x_mpc, Fd, v, _ = (np.asarray(o).ravel() for o in c.est(s[: 4 * n], y))
    np.testing.assert_allclose(x_mpc[0::3], q - D["q_n"], atol=1e-12)
    np.testing.assert_allclose(x_mpc[2::3], cyl.A1_m2 * P1 - cyl.A2_m2 * P2, rtol=1e-12)
    np.testing.assert_allclose(Fd, cyl.A1_m2 * P1 - cyl.A2_m2 * P2, rtol=1e-9)  # DOB starts at Fp
    ref = np.tile(q, c.N + 1)
    u, s1, info = c.step(s, y, ref)
    assert info.status >= 0 and np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
    yb = y.copy()
    yb[2] = np.nan
    u, s2, info = c.step(s1, yb, ref)
    assert info.status == int(Status.E_NONFINITE)
    np.testing.assert_array_equal(u, 0.0)
    np.testing.assert_array_equal(s2, s1)
