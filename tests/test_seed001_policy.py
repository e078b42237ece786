"""Seed 001 on the one tuning policy (issue #15 section 3) and its direction-dependent P+FF (section 4).

Cheap checks of the wiring, not of the tuned result (the heavy runs are recorded in
``experiments/seed001_dob_cascade.py`` and ``docs/plant.md``): :meth:`Seed001Experiment.tune`
calls :func:`optctl.tuning_policy.tune` exactly once, without ``map_fn``, with the
stated cost, uncertainty set, seeds, error bound and roughness budget; the evaluation
is a picklable job; a run reports ``robust_ok`` for every tuned controller, the paper /
start-gain runs beside the tuned ones, and the cache serves the second run. Seeds:
reported noise seed 0 (tuning seed 1000), mismatch seed 0.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from optctl import tuning_policy as tp
from optctl.exceptions import ConfigError
from optctl.laws import p_ff_dir_law, p_ff_dir_params
from optctl.protocol import Status
from optctl.runner import Progress

from optctl.experiments._seed001_common import CONTROLLERS, TUNED, controller_law, controller_params, pff_dir_gains
from optctl.experiments.seed001_dob_cascade import EXPERIMENT as E


# -- the law -----------------------------------------------------------------------------

def test_direction_dependent_feedforward_uses_one_gain_per_direction():
    law = p_ff_dir_law(3, 0.002, Kp=10.0, Kv_ext=2.0, Kv_ret=0.5)
    x = law.initial_state(np.zeros(9))
    r = np.r_[[0.01, 0.0, 0.0], [0.1, -0.2, 0.0], np.zeros(3)]  # e = 10 mm on leg 0; leg 1 retracting
    u, x1, info = law.step(x, np.zeros(9), r)
    np.testing.assert_allclose(u, [10 * 0.01 + 2.0 * 0.1, 0.5 * -0.2, 0.0])
    assert info.status == int(Status.OK)
    # the compiled C step agrees
    uc, _, _ = law.compiled().step(x, np.zeros(9), r)
    np.testing.assert_allclose(uc, u, rtol=1e-12)
    # saturation is reported, the command limited
    u, _, info = law.step(x, np.zeros(9), np.r_[[1.0, 0, 0], np.zeros(6)])
    assert u[0] == 1.0 and info.status == int(Status.SATURATED)
    # a non-finite length holds the last command
    y = np.zeros(9)
    y[1] = np.nan
    u2, x2, info = law.step(x1, y, r)
    assert info.status == int(Status.E_NONFINITE)
    np.testing.assert_allclose(u2, x1)
    p = p_ff_dir_params(3, 1.0, 2.0, 3.0)
    assert list(p) == [1, 1, 1, 2, 2, 2, 3, 3, 3, 1.0] and law.p_names[3] == "Kv_ext0"
    with pytest.raises(ConfigError):
        p_ff_dir_law(0)
    g = pff_dir_gains({"Kp": 5.0, "Kv": 2.0, "Kv_ratio": 4.0})
    assert g == {"Kp": 5.0, "Kv_ext": 1.0, "Kv_ret": 4.0}


# -- the policy wiring -----------------------------------------------------------------------

def test_tune_calls_the_policy_once_without_map_fn(monkeypatch):
    calls = []
    real = tp.tune

    def spy(evaluate, space, **kw):
        calls.append((evaluate, dict(space), dict(kw)))
        return real(evaluate, space, **kw)

    monkeypatch.setattr(tp, "tune", spy)
    res = E.tune("p-ff-dir", 1.2, 0, tune_budget=3)
    assert len(calls) == 1
    evaluate, space, kw = calls[0]
    assert "map_fn" not in kw
    assert set(space) == {"Kp", "Kv", "Kv_ratio"}  # Kv_ext = Kv / sqrt(ratio), Kv_ret = Kv sqrt(ratio)
    assert kw["uncertainty"] is tp.HYDRAULIC_SET and kw["seed"] == 0 and kw["budget"] == 3
    assert kw["error_bound"] == pytest.approx(0.2 * 50.0)  # [mm] a fifth of the 50 mm heave amplitude
    assert kw.get("roughness_budget", tp.ROUGHNESS_BUDGET) == tp.ROUGHNESS_BUDGET  # the one budget
    assert isinstance(res, tp.TuningResult)
    assert res.policy["tuning_seed"] == 1000 and res.policy["reported_seed"] == 0
    assert isinstance(res.robust_ok, bool) and "robust_ok" in res.metrics()
    assert any(e["gains"]["Kv_ratio"] != 1.0 for e in res.log)  # the directions' gains are searched apart
    # the evaluation is a picklable job: the same numbers after a round trip
    again = pickle.loads(pickle.dumps(evaluate))
    g = res.log[0]["gains"]
    a, b = evaluate(g, tp.NOMINAL, 1000), again(g, tp.NOMINAL, 1000)
    assert a["metric"] == b["metric"] and math.isfinite(a["metric"]) and a["roughness"] >= 0


def test_tune_refuses_untuned_controllers_and_unknown_keywords():
    with pytest.raises(ConfigError, match="not tuned"):
        E.tune("cascade-prior-mid", 1.2, 0, tune_budget=2)
    with pytest.raises(ConfigError, match="unknown keyword"):
        E.tune("pid", 1.2, 0, map_fn=map)


def test_evaluation_sees_the_variant_plant_not_a_retuned_controller():
    """The loop-gain x 2 variant doubles the valve command of the same law (and gains)."""
    ev = E.evaluation("p-ff", None, 1.2)
    g = {"Kp": 20.0, "Kv": 3.0}
    nom = ev(g, tp.NOMINAL, 1000)
    x2 = ev(g, tp.HYDRAULIC_SET["loop_gain_x2"], 1000)
    assert not nom["diverged"] and nom["metric"] != x2["metric"]
    law = controller_law("p-ff", E.plant().design, 0.002)
    np.testing.assert_array_equal(controller_params("p-ff", law, g)[:6], 20.0)


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    """Two 1.2 s runs with a 2-candidate budget, the tuning cache in a temporary folder."""
    import optctl.tuning as tuning

    d = tmp_path_factory.mktemp("tuning_cache")
    mp = pytest.MonkeyPatch()
    mp.setattr(tuning, "tuning_cache_path", lambda e, c, r, p: d / f"{e}__{c}__{r[:16]}__{p[:8]}.json")
    try:
        first = E.run(1.2, 0, Progress(False), tune_budget=2)
        second = E.run(1.2, 0, Progress(False), tune_budget=2)
    finally:
        mp.undo()
    return first, second


def test_run_reports_robust_ok_and_paper_gains(short_runs):
    r, _ = short_runs
    assert [run.name for run in r.runs] == list(CONTROLLERS)
    for run in r.runs:
        m = run.metrics
        assert isinstance(m["robust_ok"], bool), run.name
        assert math.isfinite(m["roughness"]) and m["roughness"] >= 0
        assert all(isinstance(v, (bool, int, float)) for v in m.values()), run.name  # metrics.json: numbers
        rob = r.extra["robustness"][run.name]
        assert set(rob["error_mm"]) == {v.name for v in tp.HYDRAULIC_SET.variants}
        assert rob["robust_ok"] == m["robust_ok"] == (not rob["failures"])
        if run.name in TUNED:
            assert isinstance(m["robust_ok_tuning_seed"], bool)
            t = r.extra["tuning"][run.name]["tuning"]
            assert t["policy"]["uncertainty_set"]["name"] == "hydraulic" and t["policy"]["tuning_seed"] == 1000
    assert set(r.extra["paper_gain_runs"]) == set(TUNED)
    assert r.extra["paper_gain_runs"]["cascade-dob"]["gains"]["ki_per_s"] == 30.0
    assert all(isinstance(v["robust_ok"], bool) for v in r.extra["paper_gain_runs"].values())
    assert r.extra["tuning_policy"]["error_bound_mm"] == pytest.approx(10.0)


def test_second_run_is_served_from_the_cache(short_runs):
    first, second = short_runs
    assert all(v["source"] == "tuned" for v in first.extra["tuning"].values())
    assert all(v["source"] == "cache" for v in second.extra["tuning"].values())
    assert first.extra["gains"] == second.extra["gains"]
    a = {run.name: run.metrics["rmse_joint_mm"] for run in first.runs}
    b = {run.name: run.metrics["rmse_joint_mm"] for run in second.runs}
    assert a == b
