"""Seed-001 experiments at their CI durations: the ranking the simulation shows, asserted.

Paper (Pi & Wang 2010, Section 4): the cascade with the observer beats P + velocity
feed-forward and PID; without the observer, fixed prior estimates change the result;
the error grows at the faster trajectory. Every controller is tuned by the same
recorded search inside the experiment (seed 0, tuning noise seed 1000).
"""

from __future__ import annotations

import math

import pytest

from optctl.runner import get_experiment
from optctl.runner import Progress

PRIORS = ("cascade-prior-lo", "cascade-prior-mid", "cascade-prior-hi")


@pytest.fixture(scope="module")
def results():
    out = {}
    for name in ("seed001-dob-cascade", "seed001-fast"):
        exp = get_experiment(name)
        out[name] = exp.run(exp.ci_duration_s, 0, Progress(False))
    return out


@pytest.mark.parametrize("name", ["seed001-dob-cascade", "seed001-fast"])
def test_ranking(results, name):
    r = results[name]
    M = {run.name: run.metrics for run in r.runs}
    assert set(M) == {"cascade-dob", *PRIORS, "p-ff", "pid"}
    assert not any(run.diverged for run in r.runs), [run.message for run in r.runs]
    dob = M["cascade-dob"]["rmse_joint_mm"]
    # the proposed law beats both baselines
    assert dob < M["p-ff"]["rmse_joint_mm"]
    assert dob < M["pid"]["rmse_joint_mm"]
    assert M["cascade-dob"]["max_task_mm"] < min(M["p-ff"]["max_task_mm"], M["pid"]["max_task_mm"])
    # without the observer every prior is clearly worse ...
    for p in PRIORS:
        assert M[p]["rmse_joint_mm"] > 2.0 * dob
    # ... and the prior shifts the error: a low prior under-compensates the load (legs sag,
    # q_d - q > 0), a high one over-compensates
    means = [M[p]["mean_joint_mm"] for p in PRIORS]
    assert means[0] > means[1] > means[2]
    assert means[0] - means[2] > 0.02  # [mm]
    # the observer works: estimate error well below the load it estimates
    assert M["cascade-dob"]["rmse_dob_N"] < 0.2 * r.extra["mean_true_load_N"]
    # tuning was recorded, with gains and every evaluation
    for k in ("cascade-dob", "p-ff", "pid"):
        t = r.extra["tuning"][k]
        assert t["evaluations"] == len(t["log"]) > 5 and math.isfinite(t["cost"])


def test_error_grows_at_the_faster_trajectory(results):
    slow = results["seed001-dob-cascade"].run("cascade-dob").metrics
    fast = results["seed001-fast"].run("cascade-dob").metrics
    assert fast["rmse_joint_mm"] > 2.0 * slow["rmse_joint_mm"]
    assert fast["rmse_force_N"] > slow["rmse_force_N"]
    att = results["seed001-fast"].extra["valve_attribution"]
    assert not att["diverged"] and math.isfinite(att["rmse_joint_mm"])
