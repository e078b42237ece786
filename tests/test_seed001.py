"""Seed-001 experiments at their CI durations: the ranking the simulation shows, asserted.

Paper (Pi & Wang 2010, Section 4): the cascade with the observer beats P + velocity
feed-forward and PID; without the observer, fixed prior estimates change the result;
the error grows at the faster trajectory. Issue 15 section 4: P+FF with one feed-forward
gain per direction (``p-ff-dir``) halves the paper-literal P+FF's error.

The gains are the recorded results of each experiment's own tuning,
:meth:`Seed001Experiment.tune` (:func:`optctl.tuning_policy.tune`; built-in zju6dof,
mismatch seed 0, reported seed 0 -> tuning noise seed 1000, default tuning run:
17 s for seed001-dob-cascade, 4 s for seed001-fast; 2026-12-24, the runs recorded in
``experiments/seed001_dob_cascade.py``), fixed here with :func:`optctl.tuning.fixed_gains`:
repeating the searches (~560 candidates, 8-10 min on this machine) is not a unit test.
The policy's wiring is tested in ``tests/test_seed001_policy.py``. Every number below is
measured at the CI duration on noise seed 0 with these gains.
"""

from __future__ import annotations

import math

import pytest

from optctl import tuning_policy as tp
from optctl.runner import get_experiment
from optctl.runner import Progress
from optctl.tuning import fixed_gains

PRIORS = ("cascade-prior-lo", "cascade-prior-mid", "cascade-prior-hi")
TUNED = ("cascade-dob", "p-ff", "p-ff-dir", "pid")

#: Recorded :meth:`Seed001Experiment.tune` results (module docstring).
RECORDED_GAINS = {
    "seed001-dob-cascade": {
        "cascade-dob": {"lam_per_s": 89.56489932746942, "phi_m_s": 0.0946838486225107,
                        "ki_per_s": 389.19916659871114, "ko_per_s": 10.232481795210827,
                        "m_kg": 190.60482245691838},
        "p-ff": {"Kp": 19.780755111585517, "Kv": 1.0150903046696036},
        "p-ff-dir": {"Kp": 11.296736251221663, "Kv": 2.113604927560105, "Kv_ratio": 1.4461853418460364},
        "pid": {"Kp": 12.736782447468201, "Ki": 1156.1800870878758, "Kd": 0.00013714383060177285},
    },
    "seed001-fast": {
        "cascade-dob": {"lam_per_s": 210.2174929982336, "phi_m_s": 0.6348231524387238,
                        "ki_per_s": 849.1204755294342, "ko_per_s": 165.04571780714795,
                        "m_kg": 78.56480345452029},
        "p-ff": {"Kp": 23.832198303919476, "Kv": 2.0241836372419706},
        # no candidate met the policy (search limit, see the seed001_dob_cascade docstring):
        # the least violating one
        "p-ff-dir": {"Kp": 133.37803734604705, "Kv": 3.263036474585225, "Kv_ratio": 0.6798222770218223},
        "pid": {"Kp": 10.526448847634924, "Ki": 1737.5830036081234, "Kd": 0.2687884631197156},
    },
}


@pytest.fixture(scope="module")
def results():
    out = {}
    for name in ("seed001-dob-cascade", "seed001-fast"):
        exp = get_experiment(name)
        with fixed_gains(RECORDED_GAINS[name]):
            out[name] = exp.run(exp.ci_duration_s, 0, Progress(False))
    return out


@pytest.mark.parametrize("name", ["seed001-dob-cascade", "seed001-fast"])
def test_ranking(results, name):
    r = results[name]
    M = {run.name: run.metrics for run in r.runs}
    assert set(M) == {"cascade-dob", *PRIORS, "cascade-nofl", "p-ff", "p-ff-dir", "pid"}
    assert all(v["source"] == "fixed" for v in r.extra["tuning"].values())
    dob = M["cascade-dob"]["rmse_joint_mm"]
    # the proposed law beats P + velocity feed-forward (paper: yes)
    assert dob < 0.5 * M["p-ff"]["rmse_joint_mm"]
    assert M["cascade-dob"]["max_task_mm"] < M["p-ff"]["max_task_mm"]
    if name == "seed001-fast":
        # ... and PID at the fast trajectory (paper: yes), but not by 2x any more under
        # the policy (measured 0.496 vs 0.633 mm)
        assert dob < M["pid"]["rmse_joint_mm"]
        assert M["cascade-dob"]["max_task_mm"] < M["pid"]["max_task_mm"]
        for p in PRIORS:  # the fixed priors lose the reference at this speed (saturated)
            assert M[p]["rmse_joint_mm"] > 10 * dob and M[p]["sat_fraction"] > 0.5
    else:
        # DISAGREES with the paper at the slow trajectory: the tuned PID (large integral
        # gain: the valve-controlled leg is itself an integrator, so PI gives a type-2
        # loop) is as good as the cascade here — within a factor 2 either way on RMS
        # (measured 0.0241 vs 0.0235 mm, seed 0, 8 s) — see the issue-3 closing note.
        assert 0.5 < M["pid"]["rmse_joint_mm"] / dob < 2.0
        # separate extending / retracting feed-forward gains: the single-rod cylinder's
        # area ratio 0.53 (issue 15 s.4: "separate gains halve its error"; measured 0.116
        # vs 0.752 mm, seed 0, 8 s)
        assert M["p-ff-dir"]["rmse_joint_mm"] < 0.5 * M["p-ff"]["rmse_joint_mm"]
        # without the observer every prior is clearly worse ...
        for p in PRIORS:
            assert M[p]["rmse_joint_mm"] > 2.0 * dob
        # the observer works: estimate error well below the load it estimates
        assert M["cascade-dob"]["rmse_dob_N"] < 0.2 * r.extra["mean_true_load_N"]
    # ... and the prior shifts the error: a low prior under-compensates the load (legs sag,
    # q_d - q > 0), a high one over-compensates
    means = [M[p]["mean_joint_mm"] for p in PRIORS]
    assert means[0] > means[1] > means[2]
    assert means[0] - means[2] > 0.02  # [mm]
    # every controller reports the policy's checks; the tuned ones keep the roughness budget
    for run in r.runs:
        assert isinstance(run.metrics["robust_ok"], bool), run.name
        assert not run.diverged, (run.name, run.message)
    for k in TUNED:
        assert M[k]["roughness"] <= tp.ROUGHNESS_BUDGET, (k, M[k]["roughness"])
    assert M["cascade-dob"]["robust_ok"] and M["pid"]["robust_ok"]
    # without the feedback linearisation of the force loop (cascade-dob's gains, issue 15 s.4)
    # the cascade is far worse and not robust (measured, seed 0: 1.59 vs 0.0235 mm at 8 s slow,
    # 14.6 vs 0.496 mm at 4 s fast)
    assert M["cascade-nofl"]["rmse_joint_mm"] > 10 * dob
    assert not M["cascade-nofl"]["robust_ok"]
    # the fixed-prior curve is part of the slow experiment only
    assert ("prior_curve" in r.extra) == (name == "seed001-dob-cascade")
    # the paper's cascade gains (design mass: leg share) are not robust on this plant
    assert not r.extra["paper_gain_runs"]["cascade-dob"]["robust_ok"]


def test_error_grows_at_the_faster_trajectory(results):
    slow = results["seed001-dob-cascade"].run("cascade-dob").metrics
    fast = results["seed001-fast"].run("cascade-dob").metrics
    assert fast["rmse_joint_mm"] > 2.0 * slow["rmse_joint_mm"]
    assert fast["rmse_force_N"] > slow["rmse_force_N"]
    att = results["seed001-fast"].extra["valve_attribution"]
    assert not att["diverged"] and math.isfinite(att["rmse_joint_mm"])
    # a 10x faster valve explains part of the growth (measured 0.311 vs 0.496 mm)
    assert att["rmse_joint_mm"] < fast["rmse_joint_mm"]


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
