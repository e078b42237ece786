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
    # the proposed law beats P + velocity feed-forward (paper: yes)
    assert dob < 0.5 * M["p-ff"]["rmse_joint_mm"]
    assert M["cascade-dob"]["max_task_mm"] < M["p-ff"]["max_task_mm"]
    if name == "seed001-fast":
        # ... and PID at the fast trajectory (paper: yes)
        assert dob < 0.5 * M["pid"]["rmse_joint_mm"]
        assert M["cascade-dob"]["max_task_mm"] < M["pid"]["max_task_mm"]
    else:
        # DISAGREES with the paper at the slow trajectory: the auto-tuned PID (large
        # integral gain: the valve-controlled leg is itself an integrator, so PI gives
        # a type-2 loop) is as good as the cascade here — within a factor 2 either way
        # on RMS (measured 0.029 vs 0.035 mm, seed 0, 8 s) — see the issue-3 closing note.
        assert 0.5 < M["pid"]["rmse_joint_mm"] / dob < 2.0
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


# -- the recorded gain search used by these experiments (optctl.tuning) ----------------

from optctl.tuning import coordinate_search, grid_search  # noqa: E402


def _bowl(g):
    """Minimum at Kp = 8, Ki = 300 (log-space bowl); diverges (inf) for Kp > 50."""
    if g["Kp"] > 50:
        return float("inf")
    return (math.log(g["Kp"] / 8.0)) ** 2 + (math.log(g["Ki"] / 300.0)) ** 2


def test_coordinate_search_coarse_to_fine_finds_a_far_minimum_and_logs_everything():
    stages = (((1 / 16, 1 / 4, 4.0, 16.0), 2), ((0.5, 2.0), 2), ((0.7, 1.4), 1))
    r = coordinate_search(_bowl, {"Kp": 20.0, "Ki": 10.0}, stages=stages, description="bowl")
    assert r.gains["Kp"] == pytest.approx(8.0, rel=0.3)
    assert r.gains["Ki"] == pytest.approx(300.0, rel=0.3)
    assert r.cost == min(e["cost"] for e in r.log)
    assert len({tuple(e["gains"].values()) for e in r.log}) == r.evaluations  # memoised, no repeats
    assert any(math.isinf(e["cost"]) for e in r.log)  # the diverged trial was logged, not fatal
    d = r.to_dict()
    assert d["gains"] == r.gains and "bowl" in d["procedure"] and d["evaluations"] == len(d["log"])


def test_single_stage_search_gets_stuck_where_the_staged_one_does_not():
    """Why the experiments use stages: narrow steps from a poor start stop early."""
    narrow = coordinate_search(_bowl, {"Kp": 20.0, "Ki": 10.0}, factors=(0.7, 1.4), sweeps=2)
    assert narrow.cost > 1.0
    assert narrow.gains["Ki"] < 50.0


def test_grid_search_and_bounds():
    g = grid_search(_bowl, {"Kp": [4.0, 8.0, 16.0, 64.0], "Ki": [100.0, 300.0]})
    assert g.gains == {"Kp": 8.0, "Ki": 300.0} and g.cost == 0.0 and g.evaluations == 8
    b = coordinate_search(_bowl, {"Kp": 20.0, "Ki": 300.0}, factors=(0.5, 2.0), bounds={"Kp": (12.0, 40.0)})
    assert 12.0 <= b.gains["Kp"] <= 40.0
