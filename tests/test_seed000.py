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


def test_gains_file_records_the_search():
    from optctl.experiments.seed000_sync_cascade import GAINS_FILE

    g = json.loads(GAINS_FILE.read_text())
    for name, final in (("pid", None), ("sync-cascade", "fine-at-beta")):
        searches = g[name]["searches"]
        logs = [e for k, s in searches.items() if final is None or k == final for e in s["log"]]
        assert sum(len(s["log"]) for s in searches.values()) > 30  # a real search, every evaluation logged
        best = min((e for e in logs if e["cost"] is not None), key=lambda e: e["cost"])
        # the saved gains are the best evaluated (for sync: in the final search, at the chosen beta)
        assert g[name]["cost"] == pytest.approx(best["cost"])
        gains = {k: v for k, v in g[name]["gains"].items() if k != "beta_m2_s"}
        assert gains == pytest.approx(best["gains"])
    assert g["sync-cascade"]["gains"]["beta_m2_s"] > 0
    assert {"Kp", "Ki", "Kd"} == set(g["pid"]["gains"])
    # the search started from the paper's gains (hardware units) among others
    assert g["sync-cascade"]["starts"]["paper"]["K1_Ns_per_m"] == 6.0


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


def test_sync_cascade_beats_pid_on_max_task_error(result):
    _, res = result
    assert res.run("sync-cascade").metrics["max_task_mm"] < res.run("pid").metrics["max_task_mm"]


def test_synchronisation_reduces_sync_error(result):
    _, res = result
    assert res.run("sync-cascade").metrics["rmse_sync_mm"] < res.run("cascade-nosync").metrics["rmse_sync_mm"]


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
    assert len(paths) == 4
    for p in paths:
        assert p.is_file() and p.stat().st_size > 10_000
