"""Experiment seed000-sync-cascade at its CI duration: the paper's claims, shortened."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from optctl.runner import Progress


@pytest.fixture(scope="module")
def result():
    from optctl.experiments.seed000_sync_cascade import EXPERIMENT

    return EXPERIMENT, EXPERIMENT.run(EXPERIMENT.ci_duration_s, seed=0, progress=Progress(enabled=False))


def test_all_controllers_run_and_metrics_are_finite(result):
    ex, res = result
    assert [r.name for r in res.runs] == ["sync-cascade", "cascade-nosync", "pid"]
    for r in res.runs:
        assert not r.diverged, r.message
        for k in ("max_task_mm", "rmse_task_mm", "max_task_mrad", "rmse_sync_mm"):
            assert math.isfinite(r.metrics[k]) and r.metrics[k] > 0, (r.name, k)
    for name in ("sync-cascade", "cascade-nosync"):
        assert math.isfinite(res.run(name).metrics["rmse_force_N"])
    assert "rmse_force_N" not in res.run("pid").metrics


def test_every_tuned_controller_reports_the_policy(result):
    """robust_ok and the rest of TuningResult.metrics() beside each tuned controller's
    metrics, from the package file's policy record; the package gains are robust."""
    from optctl import tuning_policy as tp
    from optctl.experiments.seed000_sync_cascade import policy_metrics

    _, res = result
    for r in res.runs:
        rec = res.extra["gain_sources"][r.name]
        assert rec["source"] == "package"
        pm = policy_metrics(rec["tuning"])
        assert {k: r.metrics[k] for k in pm if pm[k] is not None} == {k: v for k, v in pm.items() if v is not None}
        assert all(isinstance(v, (bool, float)) for v in r.metrics.values()), r.metrics
        assert r.metrics["robust_ok"] is True, r.name
        assert r.metrics["roughness_budget"] == tp.ROUGHNESS_BUDGET
        assert 0 < r.metrics["roughness_run"] <= tp.ROUGHNESS_BUDGET, r.name
        for v in tp.HYDRAULIC_SET.variants:
            assert r.metrics[f"tune_{v.name}_metric"] <= res.extra["error_bound_mm"], (r.name, v.name)
        # the reported seed's check of the same set: consistent with its failures
        a = res.extra["assessment_reported_seed"][r.name]
        assert r.metrics["robust_ok_reported_seed"] is (not a["failures"]) is a["robust_ok"]
        assert set(a["variants"]) == {v.name for v in tp.HYDRAULIC_SET.variants}
        # the same run, forward kinematics on every 5th sample: a subset of the reported peak's samples
        assert 0.8 * r.metrics["max_task_mm"] <= a["variants"]["nominal"]["metric"] <= r.metrics["max_task_mm"]
    assert res.extra["tuning_seed"] == 1000 and res.extra["tuning_policy"] == "optctl.tuning_policy.tune"
    assert res.extra["gains"]["cascade-nosync"].keys() == res.extra["gains"]["sync-cascade"].keys() - {"beta_m2_s"}


def test_paper_gains_are_reported_beside_the_tuned(result):
    from optctl.laws.synchronous import PAPER_GAINS

    _, res = result
    pg = res.extra["paper_gain_runs"]
    assert set(pg) == {"sync-cascade", "cascade-nosync", "pid"}
    assert pg["sync-cascade"]["gains"] == {"k_inner_per_s": PAPER_GAINS.k_inner, "K2_N_per_m": PAPER_GAINS.K2,
                                          "K1_Ns_per_m": PAPER_GAINS.K1, "Lam_per_s": PAPER_GAINS.Lam,
                                          "beta_m2_s": PAPER_GAINS.beta}
    assert "beta_m2_s" not in pg["cascade-nosync"]["gains"]
    for name, r in pg.items():
        assert r["diverged"] or math.isfinite(r["max_task_mm"]), name
        assert r["robust_ok"] is (not r["failures"]), name
        if r["diverged"]:
            assert not r["robust_ok"] and "nominal" in r["failures"], name
        # the tuning is visible: the tuned law is better than at the paper's (start) gains
        assert r["diverged"] or res.run(name).metrics["max_task_mm"] < r["max_task_mm"], name


def test_beta_sweep_runs_from_zero_until_it_diverges(result):
    from optctl.experiments.seed000_sync_cascade import BETA_SWEEP, ERROR_BOUND_MM

    _, res = result
    rows = res.extra["beta_sweep"]
    betas = [r["beta_m2_s"] for r in rows]
    tuned = res.extra["gains"]["sync-cascade"]["beta_m2_s"]
    grid = sorted(set(BETA_SWEEP) | {tuned})
    assert betas == grid[: len(betas)] and betas[0] == 0.0
    bad = [not (not r["diverged"] and r["max_task_mm"] <= ERROR_BOUND_MM) for r in rows]
    assert not any(bad[:-1])  # it stops at the first diverged / unbounded run
    assert bad[-1] or len(rows) == len(grid)
    assert tuned in betas  # the tuned beta is inside the bounded part of the sweep
    assert res.extra["beta_sweep_s"] == min(4.0, res.duration_s)


def test_sync_cascade_beats_pid_on_max_task_error(result):
    _, res = result
    assert res.run("sync-cascade").metrics["max_task_mm"] < res.run("pid").metrics["max_task_mm"]


def test_synchronisation_reduces_sync_error(result):
    """With the tuned sync-cascade gains held, the tuned beta lowers the synchronisation
    error below beta = 0 (the sweep). Against cascade-nosync tuned on its own (other
    gains) it does not at this seed and length (measured: 0.091 vs 0.078 mm), so that
    is not asserted."""
    _, res = result
    rows = {r["beta_m2_s"]: r for r in res.extra["beta_sweep"]}
    tuned = res.extra["gains"]["sync-cascade"]["beta_m2_s"]
    assert rows[tuned]["rmse_sync_mm"] < 0.8 * rows[0.0]["rmse_sync_mm"]


def test_metrics_consistent_with_truth(result):
    """FK of the measured legs agrees with the plant's true pose within the sensor chain:
    200 Hz first-order LPF lag at ~0.1 m/s leg rates (~80 um) plus noise."""
    _, res = result
    r = res.run("sync-cascade")
    s = r.series
    pos_true = s["X_true"][:, :3] - s["X_ref"][:, :3]
    gap = np.abs(pos_true - s["task_pos_err_m"])
    assert np.max(gap) < 1.5e-4
    assert r.metrics["max_task_true_mm"] == pytest.approx(r.metrics["max_task_mm"], abs=0.15)


def test_plots(result, tmp_path):
    ex, res = result
    paths = ex.plot(res, tmp_path)
    assert res.extra["beta_sweep"]  # so the report shows the sync-gain ablation (issue 15 s. 4)
    assert [p.name for p in paths][-1] == "beta_sweep.png" and len(paths) == 5
    for p in paths:
        assert p.is_file() and p.stat().st_size > 10_000
