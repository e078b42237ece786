"""seed000-sync-cascade on the one tuning policy (issue #15 section 3): the ``tune``
method's contract, the caching by rig content hash, the policy record in the package
gains file and the metrics every tuned controller reports."""

from __future__ import annotations

import json
import math

import pytest

from optctl import tuning_policy as tp
from optctl.exceptions import ConfigError


@pytest.fixture(scope="module")
def mod():
    import optctl.experiments.seed000_sync_cascade as m

    return m


@pytest.fixture(scope="module")
def saved(mod):
    return json.loads(mod.GAINS_FILE.read_text())


def test_tune_calls_the_policy_once_without_map_fn(mod, monkeypatch):
    calls = []
    real = tp.tune

    def spy(*a, **kw):
        calls.append(kw)
        return real(*a, **kw)

    monkeypatch.setattr(tp, "tune", spy)
    res = mod.EXPERIMENT.tune("pid", 1.5, 0, tune_budget=3)
    assert len(calls) == 1 and "map_fn" not in calls[0]
    assert isinstance(res, tp.TuningResult)
    kw = calls[0]
    assert kw["uncertainty"] is tp.HYDRAULIC_SET and kw["error_bound"] == mod.ERROR_BOUND_MM
    assert kw["budget"] == 3 and kw["seed"] == 0
    assert res.policy["tuning_seed"] == 1000 and res.policy["reported_seed"] == 0
    assert set(res.gains) == {"Kp", "Ki", "Kd"}
    # every round kept its budget of distinct candidates (a range extension starts a round)
    rounds = {e["round"] for e in res.log}
    assert len(res.log) <= 3 * len(rounds)
    # the chosen gains are the best robust candidate of the log (or none was robust)
    ok = [e for e in res.log if e["feasible"] is True]
    if ok:
        assert res.robust_ok and res.cost == pytest.approx(min(e["value"] for e in ok))
    else:
        assert not res.robust_ok and res.cost == math.inf


def test_tune_refuses_unknown_names_and_keywords(mod):
    with pytest.raises(ConfigError, match="no controller"):
        mod.EXPERIMENT.tune("mpc", 1.5, 0)
    with pytest.raises(ConfigError, match="unknown keywords"):
        mod.EXPERIMENT.tune("pid", 1.5, 0, map_fn=map)
    with pytest.raises(ConfigError, match="fade-in"):
        mod.EXPERIMENT.tune("pid", 1.0, 0)


def test_gain_spaces_name_the_law_parameters(mod):
    from optctl.laws.synchronous import SYNC_CASCADE_PARAMS

    s_sync, x_sync = mod.gain_space("sync-cascade")
    s_nos, x_nos = mod.gain_space("cascade-nosync")
    assert set(s_sync) == set(s_nos) | {"beta_m2_s"} and set(s_sync) <= set(SYNC_CASCADE_PARAMS)
    assert "beta_m2_s" not in s_nos and x_sync["beta_m2_s"] == 0.2  # the paper's beta as the start
    for s, x in ((s_sync, x_sync), (s_nos, x_nos), mod.gain_space("pid")):
        for k, r in s.items():
            assert r.lo < x[k] < r.hi, k
    # cascade-nosync ignores any beta it is given (beta = 0 in the law)
    p = mod.EXPERIMENT.params_of("cascade-nosync", {**x_sync, "beta_m2_s": 5.0})
    assert p[SYNC_CASCADE_PARAMS.index("beta_m2_s")] == 0.0
    assert mod.EXPERIMENT.params_of("sync-cascade", x_sync)[SYNC_CASCADE_PARAMS.index("beta_m2_s")] == 0.2


def test_policy_metrics_of_a_saved_record_equal_the_result_metrics(mod):
    res = mod.EXPERIMENT.tune("cascade-nosync", 1.5, 0, tune_budget=2)
    rec = json.loads(json.dumps(res.to_dict()))  # what the gains file / cache holds
    assert mod.policy_metrics(rec) == res.metrics()
    assert {"robust_ok", "roughness", "roughness_budget", "tune_nominal_metric",
            "tune_loop_gain_x2_metric"} <= set(res.metrics()) or not res.robust_ok


def test_tuned_gains_are_cached_by_rig_content(mod, monkeypatch, tmp_path):
    import optctl.tuning as tuning
    monkeypatch.setattr(tuning, "tuning_cache_path",
                        lambda e, c, r, p: tmp_path / f"{c}__{r[:16]}__{p[:8]}.json")
    n = {"tune": 0}
    real = mod.SyncCascadeExperiment.tune

    def counting(self, *a, **kw):
        n["tune"] += 1
        return real(self, *a, **kw)

    monkeypatch.setattr(mod.SyncCascadeExperiment, "tune", counting)
    rig = None  # the built-in rig (compiled code warm); tune_budget bypasses the package file
    first = mod.EXPERIMENT.resolve_gains(rig, tune_budget=2, tune_s=1.5)
    assert {k: v.source for k, v in first.items()} == {k: "tuned" for k in mod.TUNED} and n["tune"] == 3
    again = mod.EXPERIMENT.resolve_gains(rig, tune_budget=2, tune_s=1.5)
    assert {k: v.source for k, v in again.items()} == {k: "cache" for k in mod.TUNED} and n["tune"] == 3
    for k in mod.TUNED:
        assert again[k].gains == first[k].gains
        assert mod.policy_metrics(again[k].tuning) == mod.policy_metrics(first[k].tuning)
    # the reported seed does not retune (one tuning per rig)
    mod.EXPERIMENT.resolve_gains(rig, tune_budget=2, tune_s=1.5, seed=7)
    assert n["tune"] == 3


def test_package_file_is_the_policy_record(mod, saved):
    assert "optctl.tuning_policy.tune" in saved["procedure"]
    assert saved["tune_s"] == mod.TUNE_S and saved["reported_seed"] == 0
    assert saved["variant_run_s"] == mod.VARIANT_RUN_FACTOR * mod.TUNE_S == 20.0
    names = [v.name for v in tp.HYDRAULIC_SET.variants]
    for name in mod.TUNED:
        r = saved[name]
        pol = r["policy"]
        assert pol["tuning_seed"] == 1000 and pol["reported_seed"] == 0
        assert [v["name"] for v in pol["uncertainty_set"]["variants"]] == names
        assert pol["roughness_budget"] == tp.ROUGHNESS_BUDGET
        assert pol["bounded_error"]["error_bound"] == mod.ERROR_BOUND_MM
        assert set(r["gains"]) == set(mod.gain_space(name)[0])
        assert r["robust_ok"] is True, (name, r["procedure"])
        assert len(r["log"]) > 30  # a real search, every candidate logged
        ok = [e for e in r["log"] if e["feasible"] is True]
        best = min(ok, key=lambda e: e["cost"])
        assert r["cost"] == pytest.approx(best["cost"]) and r["gains"] == pytest.approx(best["gains"])
        assert r["roughness"] <= tp.ROUGHNESS_BUDGET
        assert set(r["variants"]) == set(names)
        for v, run in r["variants"].items():
            assert not run["diverged"] and run["error"] <= mod.ERROR_BOUND_MM, (name, v)
            if v != "nominal":  # the robustness runs are the long ones
                assert run["run_s"] == 20.0, (name, v)
    assert 0 < saved["sync-cascade"]["gains"]["beta_m2_s"]


@pytest.mark.parametrize("name", ["pid", "sync-cascade", "cascade-nosync"])
def test_package_gains_reproduce_their_tuning_cost(mod, saved, name):
    """The nominal tuning run of the saved gains, rerun now, gives the saved cost."""
    r = mod._evaluate(saved[name]["gains"], tp.NOMINAL, 1000, name=name, duration_s=mod.TUNE_S)
    assert r["metric"] == pytest.approx(saved[name]["cost"], rel=1e-9)
    assert r["roughness"] == pytest.approx(saved[name]["roughness"], rel=1e-9)


def test_variant_peak_is_the_metrics_peak(mod, saved):
    """The lean variant path of the policy's evaluate gives metrics()' max_task_mm (same
    stride) of the same run on the same variant plant."""
    from optctl.rig import Rig

    ex, g, v = mod.EXPERIMENT, saved["pid"]["gains"], tp.HYDRAULIC_SET["loop_gain_x2"]
    r = mod._evaluate(g, v, 1000, name="pid", duration_s=1.5, variant_s=3.0)
    assert r["run_s"] == 3.0
    plant = v.cached_hydraulic_plant(Rig.builtin("zju6dof"), mismatch=True, mismatch_seed=mod.MISMATCH_SEED,
                                     payload_com_m=tuple(mod.PAYLOAD_COM_M))
    tr, X, jref = ex.simulate_one("pid", ex.params_of("pid", g), 3.0, 1000, plant=plant)
    m = ex.metrics("pid", tr, X, jref, stride=mod.TUNE_STRIDE).metrics
    assert r["metric"] == r["error"] == pytest.approx(m["max_task_mm"], rel=1e-12)
    assert r["sat_fraction"] == pytest.approx(m["sat_fraction"])
