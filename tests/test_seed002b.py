"""Seed 002 (b) experiments: the paper's direction on the simulated HPM-2AR table.

Closed loops on the experiment plant (all imperfections on, mismatch seed 0) with
fixed gains of the order the recorded tuning procedure picks (the procedure itself
runs in the experiment; here the claims are tested, not the search).
"""

from __future__ import annotations

import numpy as np
import pytest

import optctl.experiments._seed002b_common as common
from optctl.experiments import seed002b_actuator_loss as loss_exp
from optctl.experiments import seed002b_shaking_table as table_exp
from optctl.laws.shaking_table import CascadeQPController, build_hybrid_law
from optctl.runner import Progress
from optctl.sim import simulate

POS = {"kP": 20.0, "kI": 7.0, "k_af": 0.0015}
CQP = {"kp_per_s2": 8960.0, "kd_per_s": 112.0, "ki_per_s3": 43.75, "ki_force_per_s": 336.0}
MPCA = {"omega_c_rad_s": 210.0, "W_internal": 1.87e-8}  # the recorded procedure's pick (seed 0)
# the recorded procedure's picks, seed 0 (common.tune(0, which=(...)): 27, 19 and 41 evaluations, 24 s)
TUNED = {"position-only": {"gains": POS},
         "internal-force-pi": {"gains": {**POS, "k_fP": 0.7, "k_fI": 44.8}},
         "cascade-qp": {"gains": {"kp_per_s2": 8960.0, "kd_per_s": 112.0, "ki_per_s3": 15.625,
                                  "ki_force_per_s": 336.0}},
         "mpc-alloc": {"gains": MPCA}}  # tune(0, which=("mpc-alloc",)): 210, 1.866e-8 (19 evaluations, 54 s)


@pytest.fixture(scope="module")
def setup():
    plant = common.make_plant()
    law = build_hybrid_law(plant.design, common.DT).compiled()
    return plant, law


def _hyb(setup, g, duration_s, seed=3, r_rest=False):
    plant, law = setup
    t, X_ref, r = common.reference(plant, duration_s)
    if r_rest:  # table held at its home pose
        r[:, :18] = np.concatenate([r[0, :6], np.zeros(12)])
        X_ref = np.tile(X_ref[0], (len(t), 1))
    tr = simulate(plant, law, r, seed=seed, params=common.hybrid_gains_params(plant.design.n, g))
    assert not tr.diverged, tr.message
    return tr, X_ref, law.E_ref


def test_internal_force_loop_cuts_internal_force_vs_position_only(setup):
    plant = setup[0]
    res = {}
    for name, g in (("position-only", POS), ("internal-force-pi", {**POS, "k_fP": 2.0, "k_fI": 0.5})):
        tr, X_ref, E_ref = _hyb(setup, g, 3.0)
        res[name] = common.table_metrics(plant.design, E_ref, tr, X_ref)
    po, pi = res["position-only"], res["internal-force-pi"]
    assert po["peak_internal_MPa"] > 1.0  # the imperfections create MPa-level internal force
    assert pi["peak_internal_MPa"] < 0.25 * po["peak_internal_MPa"]
    assert pi["rms_internal_MPa"] < 0.25 * po["rms_internal_MPa"]
    assert pi["peak_tension_MPa"] < po["peak_tension_MPa"]
    assert pi["peak_thrust_MPa"] < po["peak_thrust_MPa"]
    assert pi["max_task_mm"] < 1.1 * po["max_task_mm"]  # the force loop does not cost tracking


def test_force_loop_integral_removes_null_bias_offset(setup):
    # table held at home: the valve null bias leaves a constant internal force under
    # position-only control; the internal-force loop removes it, and at a low
    # proportional gain it is the integral term that does (paper: offsets
    # "eliminated through the integral element")
    plant = setup[0]
    off = {}
    for name, kfP, kfI in (("position-only", 0.0, 0.0), ("P", 0.05, 0.0), ("PI", 0.05, 0.5), ("paper", 2.0, 0.5)):
        tr, X_ref, E_ref = _hyb(setup, {**POS, "k_fP": kfP, "k_fI": kfI}, 3.0, r_rest=True)
        Fr = common.internal_force_MPa(plant.design, E_ref, tr.truth["X"], tr.truth["Fp"])
        off[name] = np.abs(Fr[tr.t_s > 2.5].mean(axis=0)).max()
    assert off["position-only"] > 0.1  # [MPa]
    assert off["paper"] < 0.1 * off["position-only"]
    assert off["PI"] < 0.5 * off["P"]


def test_reallocation_keeps_tracking_after_actuator_loss():
    plant = common.make_plant(failing=True)
    design = plant.design
    t, X_ref, r = common.reference(plant, 3.2, fail_at_s=common.FAIL_T_S)
    w = np.zeros((len(t), 7))
    w[t >= common.FAIL_T_S, 6] = 1.0
    after, before, failed_force = {}, {}, {}
    E_ref = build_hybrid_law(design).E_ref
    for realloc in (True, False):
        c = CascadeQPController(design, common.DT, reallocate=realloc)
        tr = simulate(plant, c, r, w=w, seed=5, params=common.cascade_params(c, CQP), fused=False)
        assert not tr.diverged, tr.message
        before[realloc] = common.table_metrics(design, E_ref, tr, X_ref, 1.0, common.FAIL_T_S)
        after[realloc] = common.table_metrics(design, E_ref, tr, X_ref, common.FAIL_T_S)
        failed_force[realloc] = np.abs(tr.truth["Fp"][t[: tr.n] > common.FAIL_T_S + 0.1, common.FAIL_LEG]).max()
        if realloc:
            fd = tr.diag[t[: tr.n] > common.FAIL_T_S + 0.05, 6 + common.FAIL_LEG]
            assert np.all(fd == 0.0)  # the allocator dropped the failed actuator
    assert not hasattr(plant, "fused_period")  # the switching plant never takes the fused path
    assert max(failed_force.values()) < 300.0  # the failed actuator really carries ~no force [N]
    assert before[True]["rmse_task_mm"] == pytest.approx(before[False]["rmse_task_mm"], rel=1e-9)
    assert after[True]["rmse_task_mm"] < 0.85 * after[False]["rmse_task_mm"]
    assert after[True]["max_rot_mrad"] < 0.85 * after[False]["max_rot_mrad"]


def test_experiments_run_report_and_plot(monkeypatch, tmp_path):
    gains = {"position-only": {"gains": POS}, "internal-force-pi": {"gains": {**POS, "k_fP": 2.0, "k_fI": 0.5}},
             "cascade-qp": {"gains": CQP}, "mpc-alloc": {"gains": MPCA}, "procedure": "fixed for the test"}
    monkeypatch.setattr(table_exp, "tune", lambda seed, say=None, which=None: gains)
    monkeypatch.setattr(loss_exp, "tune", lambda seed, say=None, which=None: gains)
    res = table_exp.EXPERIMENT.run(1.6, 0, Progress(False), null_bias_draws=2)
    names = ["position-only", "internal-force-pi", "cascade-qp", "mpc-alloc"]
    dist = [f"{n} (null bias, median of 2)" for n in table_exp.DISTRIBUTION_CONTROLLERS]
    assert [r.name for r in res.runs] == (names + [f"{n} (plant {k})" for k in common.ROBUST_PLANTS for n in names]
                                          + dist)
    nb = res.extra["null_bias_distribution"]
    assert len(nb["draws"]) == 2 and nb["not_in_distribution"] == []
    assert "median" in res.run(dist[0]).message and res.run(dist[1]).metrics["peak_internal_cut_x"] > 1.0
    import json

    json.dumps(res.extra, allow_nan=False, default=lambda v: v.tolist())  # settings.json is strict JSON
    for r in res.runs:
        assert not r.diverged
        for k in ("peak_internal_MPa", "rms_internal_MPa", "peak_thrust_MPa", "peak_tension_MPa", "max_task_mm"):
            assert np.isfinite(r.metrics[k])
    assert res.run("cascade-qp").metrics["qp_solve_us_median"] > 0.0
    ma = res.run("mpc-alloc").metrics
    assert 0.0 < ma["qp_solve_us_median"] < ma["step_us_median"]
    assert all(p.exists() for p in table_exp.EXPERIMENT.plot(res, tmp_path))
    res2 = loss_exp.EXPERIMENT.run(2.4, 0, Progress(False))
    assert {r.name for r in res2.runs} == {"cascade-qp-realloc", "cascade-qp-norealloc"}
    assert all(np.isfinite(r.metrics["rmse_task_after_mm"]) for r in res2.runs)
    assert all(p.exists() for p in loss_exp.EXPERIMENT.plot(res2, tmp_path))


def test_mpc_alloc_tracks_within_force_limits_with_less_internal_force(setup):
    from optctl.laws.mpc_alloc import MPCAllocController

    plant = setup[0]
    design = plant.design
    t, X_ref, r = common.reference(plant, 2.0)
    c = MPCAllocController(design, common.DT, weights=MPCA)
    tr = simulate(plant, c, r, seed=3, fused=False)
    assert not tr.diverged, tr.message
    ma = common.table_metrics(design, c.E_ref, tr, X_ref)
    tr0, X_ref0, E_ref = _hyb(setup, POS, 2.0)
    po = common.table_metrics(design, E_ref, tr0, X_ref0)
    f_star = tr.diag[:, : design.n]
    # planned forces in bounds (measured max |f_star| 13.2 kN of 36 kN: the bounds are not active
    # on this reference; their enforcement is tested in tests/test_mpc.py)
    assert np.all(f_star >= c.f_min - 1e-6) and np.all(f_star <= c.f_max + 1e-6)
    assert np.all(tr.diag[:, -5] == 0)  # every QP solved
    assert ma["sat_fraction"] == 0.0  # the valves never clip
    assert ma["peak_internal_MPa"] < 0.25 * po["peak_internal_MPa"]  # measured 0.47 vs 3.81 MPa
    assert ma["rms_internal_MPa"] < 0.25 * po["rms_internal_MPa"]  # measured 0.19 vs 1.99 MPa
    assert ma["rmse_task_mm"] < 1.0  # [mm] on a 60 mm heave (measured 0.53 mm at seed 0)


def test_internal_force_weight_places_the_null_space_pole():
    import scipy.linalg as sla

    from optctl.exceptions import ConfigError
    from optctl.laws.mpc_alloc import internal_force_weight

    ki, T, r = 150.0, common.DT, 7.5e-10
    a = np.exp(-ki * T)
    b = 1.0 - a
    for p in (0.1, a * a, 0.7):
        W = internal_force_weight(ki, T, r, p)
        P = sla.solve_discrete_are(np.array([[a]]), np.array([[b]]), np.array([[W]]), np.array([[r]]))[0, 0]
        K = a * b * P / (r + b * b * P)
        assert a - b * K == pytest.approx(p, rel=1e-8)
    with pytest.raises(ConfigError):
        internal_force_weight(ki, T, r, a + 0.01)


def test_mpc_alloc_state_is_explicit(setup):
    # replaying a step from a stored state reproduces its command: everything the law
    # remembers (estimators, integral, plan, multipliers, rho) is in the state vector
    from optctl.laws.mpc_alloc import MPCAllocController

    design = setup[0].design
    n = design.n
    rng = np.random.default_rng(7)
    c = MPCAllocController(design, common.DT, weights=MPCA)
    f0 = design.static_leg_forces(design.X0)
    P1 = 14e6 + 0.5 * f0 / design.cylinder.A1_m2
    P2 = 14e6 - 0.5 * f0 / design.cylinder.A1_m2
    t, _, r = common.reference(setup[0], 0.2)
    ys = [np.concatenate([design.lengths(design.X0) + 1e-4 * rng.standard_normal(n), P1 + 1e4 * rng.standard_normal(n),
                          P2, np.zeros(6)]) for _ in range(8)]
    s = c.initial_state(ys[0])
    states, us = [], []
    for k, y in enumerate(ys):
        states.append(s)
        u, s, info = c.step(s, y, r[50 + k])
        assert info.status >= 0
        us.append(u)
    for k in (3, 6):
        c.step(states[0], ys[0], r[50])  # disturb whatever the solver object holds
        u, _, _ = c.step(states[k], ys[k], r[50 + k])
        np.testing.assert_allclose(u, us[k], atol=1e-9)  # measured: identical; |u| ~ 0.25, step-to-step 0.03-0.06


def test_null_bias_plant_changes_only_the_valve_bias(setup):
    plant, law = setup
    g = common.hybrid_gains_params(plant.design.n, POS)
    _, _, r = common.reference(plant, 1.2)
    # the seed-0 bias through the override reproduces the experiment plant (measured: identical, 0.0 N)
    same = common.NullBiasPlant("shaking_table", plant.u_bias)
    a, b = simulate(plant, law, r, seed=0, params=g), simulate(same, law, r, seed=0, params=g)
    np.testing.assert_allclose(b.truth["Fp"], a.truth["Fp"], rtol=0, atol=1e-6)
    # another draw: the fused loop and the Python loop both see it (measured: identical)
    pl = common.null_bias_plant(4)
    assert np.allclose(pl.u_bias, common.null_bias_draw(4)) and not np.allclose(pl.u_bias, plant.u_bias, atol=1e-4)
    assert np.allclose(pl.cylinders[3].kq, plant.cylinders[3].kq)  # the other imperfections are seed 0's
    f, py = simulate(pl, law, r, seed=0, params=g), simulate(pl, law, r, seed=0, params=g, fused=False)
    np.testing.assert_allclose(py.truth["Fp"], f.truth["Fp"], rtol=0, atol=1e-6)
    assert np.abs(f.truth["Fp"] - a.truth["Fp"]).max() > 1e3  # [N] the new bias changes the forces (16 kN)
    # open valves at rest: each spool settles on its own null bias
    x = pl.initial_state(np.random.default_rng(0))
    for _ in range(200):
        x = pl.advance(x, np.zeros(pl.n), np.zeros(6))
    np.testing.assert_allclose(pl.truth(x)["xv"], pl.u_bias, rtol=1e-3, atol=1e-7)


def test_distribution_counts_a_diverged_draw_as_worst():
    d = common.distribution([1.0, 2.0, 3.0, 4.0])
    assert d["median"] == 2.5 and d["min"] == 1.0 and d["max"] == 4.0 and d["p5"] == pytest.approx(1.15)
    d = common.distribution([1.0, 2.0, np.inf, np.nan])  # nan dropped, inf kept
    assert d["n"] == 3 and d["median"] == 2.0 and d["max"] == np.inf and d["p95"] == np.inf


def test_null_bias_distribution_internal_force_cut_on_the_median():
    # issue 15 done-when (seed002b): internal force cut >= 8x on the median of the null-bias
    # draws. CI length (3 s), 10 draws, the recorded tuned gains (not retuned per draw), noise
    # seed 0. Measured: position-only peak 3.59 .. 34.9 MPa (median 8.98), internal-force-pi
    # 0.213 .. 0.220 (median 0.217, x41.4), cascade-qp 0.525 .. 0.622 (median 0.563, x16.0),
    # mpc-alloc 0.428 .. 0.509 (median 0.456, x19.7); per draw the cascade-qp cut drops to x6.7
    # on the mildest draws (not asserted: the done-when is on the median). ~17 s.
    names = ("position-only", "internal-force-pi", "cascade-qp", "mpc-alloc")
    nb = table_exp.EXPERIMENT.null_bias_distribution(10, TUNED, names, 3.0, 0, Progress(False))
    assert len(nb["draws"]) == 10
    s, cut = nb["summary"], nb["cut_on_median"]
    for n in names:
        assert s[n]["draws_diverged"] == 0
    assert s["position-only"]["peak_internal_MPa"]["max"] > 3.0 * s["position-only"]["peak_internal_MPa"]["min"]
    for n in ("internal-force-pi", "cascade-qp", "mpc-alloc"):
        assert cut[n]["peak_internal_MPa"]["on_median"] >= 8.0
        assert cut[n]["rms_internal_MPa"]["on_median"] >= 8.0
        # the force loops remove the bias-driven part: their internal force hardly moves with the draw
        assert s[n]["peak_internal_MPa"]["max"] < 1.3 * s[n]["peak_internal_MPa"]["min"]
        # and tracking is not traded for it (median max error vs position-only's)
        assert s[n]["max_task_mm"]["median"] < 1.1 * s["position-only"]["max_task_mm"]["median"]
    assert [r.name for r in nb["rows"]] == [f"{n} (null bias, median of 10)" for n in names]


def test_campaign_sample_values_reach_the_plant():
    # a campaign sample's rig (SampledRig: the nominal rig's content hash, sampled values)
    # builds its own plant, with the nominal design shown to the controllers
    from optctl.campaign.engine import SampledRig
    from optctl.rig import Rig

    nom = Rig.builtin("shaking_table")
    a = common.make_plant(rig=SampledRig(nom, {"body__m_payload_kg": 2000.0}))
    b = common.make_plant(rig=SampledRig(nom, {"body__m_payload_kg": 1000.0}))
    n = common.make_plant(rig=nom)
    assert common.make_plant(rig=SampledRig(nom, {"body__m_payload_kg": 2000.0})) is a  # cached by values
    pay = [p.mismatch_report["payload_kg"] for p in (a, b, n)]
    assert pay == pytest.approx([2200.0, 1100.0, 880.0])  # x MISMATCH.payload_scale 1.1
    assert a.design.lengths(a.design.X0) == pytest.approx(n.design.lengths(n.design.X0))
    assert a.u_bias == pytest.approx(n.u_bias)  # the same mismatch draw (seed 0)


def test_ci_durations_and_registry():
    from optctl.runner import registry

    reg = registry()
    assert reg["seed002b-shaking-table"].ci_duration_s <= 3.0
    assert reg["seed002b-actuator-loss"].ci_duration_s > common.FAIL_T_S + 1.0
