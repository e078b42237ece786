"""Experiments on a user's rig (issue 13 item 3): kind check, rig-relative references,
per-rig tuning cached by content hash, every fitting experiment runs on the test rigs.

The run tests use short durations and ``tune_budget=1`` (one evaluation per search, a
documented keyword of every experiment's ``run``) with ``retune=True`` so the
procedure itself always runs; the full-length runs (seed-001 ranking on lab6 etc.)
are reported in issue 13, they are too slow for CI. The cache tests use a private
cache folder.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from optctl.exceptions import ConfigError, ExperimentError
from optctl.rig import Rig
from optctl.runner import Progress

RIGS = Path(__file__).parent / "rigs"


@pytest.fixture(scope="module")
def lab6() -> Rig:
    return Rig.from_toml(RIGS / "lab6.toml")


@pytest.fixture(scope="module")
def lab8() -> Rig:
    return Rig.from_toml(RIGS / "lab8.toml")


def _exp(module: str):
    import importlib

    return importlib.import_module(f"optctl.experiments.{module}").EXPERIMENT


SIX = ("seed001_dob_cascade", "seed001_fast", "pid_sine", "seed000_sync_cascade", "compare_analytic_mpc")
EIGHT = ("seed002b_shaking_table", "seed002b_actuator_loss")


def _finite_not_diverged(res, allow_nan: tuple[str, ...] = ()) -> None:
    assert res.runs
    for r in res.runs:
        assert not r.diverged, (r.name, r.message)
        for k, v in r.metrics.items():
            if k in allow_nan and isinstance(v, float) and math.isnan(v):
                continue
            assert np.isfinite(v), (r.name, k, v)


# -- kind -------------------------------------------------------------------------------

@pytest.mark.parametrize("module", SIX)
def test_six_leg_experiment_refuses_an_eight_leg_rig(module, lab8):
    exp = _exp(module)
    assert exp.rig_legs == 6
    with pytest.raises(ExperimentError, match=r"6-leg rigs.*'lab8'.*8 legs"):
        exp.run(1.2, 0, Progress(False), rig=lab8)


@pytest.mark.parametrize("module", EIGHT)
def test_eight_leg_experiment_refuses_a_six_leg_rig(module, lab6):
    exp = _exp(module)
    assert exp.rig_legs == 8
    with pytest.raises(ExperimentError, match=r"8-leg rigs.*'lab6'.*6 legs"):
        exp.run(1.2, 0, Progress(False), rig=lab6)


# -- references --------------------------------------------------------------------------

def _today_heave(amplitude_m, omega_rad_s, T, dt=0.002, ramp=1.0):
    """The seed-001 / pid-sine reference as the code before issue 13 built it."""
    from optctl.models.stewart import load_platform
    from optctl.sim.reference import SineAxis, joint_reference, sine_pose_trajectory

    d = load_platform("zju6dof")
    t = np.arange(int(round(T / dt))) * dt
    X, Xd, Xdd = sine_pose_trajectory(d.X0, [SineAxis(2, amplitude_m, omega_rad_s / (2 * np.pi))], t, ramp_s=ramp)
    return t, X, joint_reference(d, X, Xd, Xdd)


def test_builtin_rig_reproduces_todays_references_exactly():
    from optctl.experiments._rig import reference_scale, scale_axes
    from optctl.experiments.compare_analytic_mpc import SCENARIOS
    from optctl.experiments.seed000_sync_cascade import AXES
    from optctl.experiments._seed002b_common import HEAVE

    rig = Rig.builtin("zju6dof")
    assert rig.is_builtin
    sc = reference_scale(rig, "zju6dof")
    assert sc.translation == 1.0 and sc.rotation == 1.0
    for module, A, w in (("seed001_dob_cascade", 0.050, np.pi / 8), ("seed001_fast", 0.050, 1.2 * np.pi)):
        got = _exp(module).reference(rig.platform(), rig.dt_s, 3.0, sc)
        for a, b in zip(got, _today_heave(A, w, 3.0)):
            assert np.array_equal(a, b)
    got = _exp("pid_sine").reference(rig.platform(), rig.dt_s, 3.0, sc)
    for a, b in zip(got, _today_heave(0.050, 2 * np.pi * 0.5, 3.0)):
        assert np.array_equal(a, b)
    axes = _exp("seed000_sync_cascade").axes_for(rig)
    assert [(a.axis, a.A, a.f, a.phase) for a in axes] == [(a.axis, a.A, a.f, a.phase) for a in AXES]
    cmp_ = _exp("compare_analytic_mpc")
    cmp_.use_rig(rig)
    try:
        assert cmp_.scenarios() is SCENARIOS
        for s in SCENARIOS:
            got = cmp_.reference(s, 1.0)
            cmp_.use_rig(None)
            want = cmp_.reference(s, 1.0)
            cmp_.use_rig(rig)
            for a, b in zip(got, want):
                assert np.array_equal(a, b)
    finally:
        cmp_.use_rig(None)
    table = Rig.builtin("shaking_table")
    st = reference_scale(table, "shaking_table")
    assert st.identity and scale_axes([HEAVE], st)[0] is HEAVE


def test_user_rig_gets_a_feasible_scaled_reference(lab6, lab8):
    from optctl.experiments._rig import reference_scale, rig_measures

    sc = reference_scale(lab6, "zju6dof")
    # lab6: 175 mm stroke margin at neutral vs 250 mm -> 0.7 of zju6dof's amplitudes
    assert sc.translation == pytest.approx(0.175 / 0.25, rel=1e-3)
    d = lab6.platform()
    p = d.params
    for module in ("seed001_fast", "pid_sine"):  # the fastest heaves
        t, X, jref = _exp(module).reference(d, lab6.dt_s, 4.0, sc)
        q, qd = jref[:, :6], jref[:, 6:12]
        assert q.min() > p.q_min_m and q.max() < p.q_min_m + p.stroke_m
        _, v_full, _ = rig_measures(d)
        assert np.abs(qd).max() < v_full
    axes = _exp("seed000_sync_cascade").axes_for(lab6)
    assert axes[2].A == pytest.approx(0.050 * sc.translation) and axes[3].A == pytest.approx(0.030 * sc.rotation)
    s8 = reference_scale(lab8, "shaking_table")
    assert 0 < s8.translation < 1.0  # 250 mm margin (vs 350 mm), 21 MPa


def test_rig_without_room_for_a_reference_is_refused(lab6):
    from optctl.experiments._rig import reference_scale

    # neutral pose beyond the end of the stroke: no margin
    top = lab6.with_(geometry__q_min_m=0.80)  # neutral 1.189 m > 0.80 + 0.35 m
    with pytest.raises((ExperimentError, ConfigError), match="stroke"):
        reference_scale(top, "zju6dof")


# -- tuning cache ------------------------------------------------------------------------

def test_tuning_is_cached_by_rig_hash_and_retune_forces_it(lab6, tmp_path, monkeypatch):
    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path))
    exp = _exp("pid_sine")
    r1 = exp.run(1.2, 0, Progress(False), rig=lab6, tune_budget=1)
    _finite_not_diverged(r1)
    rec1 = r1.extra["tuning"]["pid"]
    assert rec1["source"] == "tuned" and rec1["note"] == "no cache entry: tuned"
    assert r1.extra["rig"] == {"name": "lab6", "source": str(RIGS / "lab6.toml"), "content_hash": lab6.content_hash,
                               "is_builtin": False}
    path = Path(rec1["cache_file"])
    assert path.parent == tmp_path / "tuning"
    assert path.name.startswith(f"pid-sine__pid__{lab6.content_hash[:16]}__") and path.suffix == ".json"
    saved = json.loads(path.read_text())
    assert saved["rig_hash"] == lab6.content_hash and saved["gains"] == rec1["gains"]
    # second run: the cache, same gains and numbers
    r2 = exp.run(1.2, 0, Progress(False), rig=lab6, tune_budget=1)
    assert r2.extra["tuning"]["pid"]["source"] == "cache"
    assert r2.extra["tuning"]["pid"]["gains"] == rec1["gains"]
    assert r2.metrics_dict() == r1.metrics_dict()
    # retune: the procedure runs again and the entry is rewritten
    path.write_text(json.dumps({**saved, "tuning": {"marker": 1}}))
    r3 = exp.run(1.2, 0, Progress(False), rig=lab6, tune_budget=1, retune=True)
    assert r3.extra["tuning"]["pid"]["source"] == "tuned" and r3.extra["tuning"]["pid"]["note"] == "retune requested"
    assert "marker" not in json.loads(path.read_text())["tuning"]
    # an invalid entry (non-finite gain) is never used: re-tuned and overwritten
    bad = json.loads(path.read_text())
    bad["gains"]["Kp"] = "nan"
    path.write_text(json.dumps(bad))
    r4 = exp.run(1.2, 0, Progress(False), rig=lab6, tune_budget=1)
    assert r4.extra["tuning"]["pid"]["source"] == "tuned"
    assert "invalid" in r4.extra["tuning"]["pid"]["note"] and "Kp" in r4.extra["tuning"]["pid"]["note"]
    assert json.loads(path.read_text())["gains"] == rec1["gains"]
    # another procedure (budget) is another entry; another rig another hash
    r5 = exp.run(1.2, 0, Progress(False), rig=lab6, tune_budget=2)
    assert r5.extra["tuning"]["pid"]["cache_file"] != rec1["cache_file"]


def test_tuned_gains_verifies_entries(tmp_path, monkeypatch):
    from optctl.tuning import TuningResult, tuned_gains

    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path))

    class R:
        name, content_hash = "r", "ab" * 32

    calls = []

    def tune():
        calls.append(1)
        return TuningResult({"k": 2.0}, 1.0, [{"gains": {"k": 2.0}, "cost": 1.0}], "p")

    a = tuned_gains("e", "c", R(), {"x": 1}, tune, expected=["k"])
    b = tuned_gains("e", "c", R(), {"x": 1}, tune, expected=["k"])
    assert (a.source, b.source, len(calls)) == ("tuned", "cache", 1)
    c = tuned_gains("e", "c", R(), {"x": 2}, tune, expected=["k"])  # another procedure hash
    assert c.source == "tuned" and c.path != a.path
    a.path.write_text("{not json")
    d = tuned_gains("e", "c", R(), {"x": 1}, tune, expected=["k"])
    assert d.source == "tuned" and "unreadable" in d.note
    # the law gained a gain: the old entry is invalid, a new search (returning both) replaces it
    e = tuned_gains("e", "c", R(), {"x": 1}, lambda: {"gains": {"k": 2.0, "k2": 3.0}}, expected=["k", "k2"])
    assert e.source == "tuned" and "expected" in e.note and e.gains == {"k": 2.0, "k2": 3.0}
    with pytest.raises(ConfigError, match="unusable.*not the expected"):
        tuned_gains("e", "c3", R(), {}, tune, expected=["k", "k2"])
    with pytest.raises(ConfigError, match="unusable"):
        tuned_gains("e", "c2", R(), {}, lambda: {"gains": {"k": float("inf")}}, expected=["k"])


def test_evaluation_budget_stops_the_search():
    from optctl.tuning import coordinate_search, grid_then_coordinate

    seen = []
    r = grid_then_coordinate(lambda g: (g["a"] - 3) ** 2 + g["b"] ** 2, {"a": (1.0, 2.0, 4.0)}, {"a": 1.0, "b": 1.0},
                             stages=(((0.5, 2.0), 3),), max_evaluations=4, on_evaluation=lambda k, b: seen.append((k, b)))
    assert r.evaluations == 4 and "budget after 4 evaluations" in r.procedure
    assert [k for k, _ in seen] == [1, 2, 3, 4] and all(b == 4 for _, b in seen)
    full = coordinate_search(lambda g: (g["a"] - 3.5) ** 2, {"a": 1.0}, factors=(0.5, 2.0), sweeps=5)
    assert "budget" not in full.procedure and full.gains["a"] == 4.0


# -- every fitting experiment runs on the test rigs -----------------------------------------

def test_seed001_runs_tuned_on_lab6(lab6):
    res = _exp("seed001_dob_cascade").run(1.2, 0, Progress(False), rig=lab6, retune=True, tune_budget=1)
    _finite_not_diverged(res)
    assert {r.name for r in res.runs} >= {"cascade-dob", "p-ff", "pid"}
    assert all(v["source"] == "tuned" for v in res.extra["tuning"].values())
    assert res.extra["rig"]["content_hash"] == lab6.content_hash
    assert res.extra["reference"]["amplitude_m"] == pytest.approx(0.035, rel=1e-3)


def test_seed000_runs_on_lab6(lab6):
    # (pid-sine runs on lab6 in the cache test above)
    res = _exp("seed000_sync_cascade").run(1.2, 0, Progress(False), rig=lab6, retune=True, tune_budget=1)
    _finite_not_diverged(res)
    src = res.extra["gain_sources"]
    assert src["pid"]["source"] == "tuned" and src["sync-cascade"]["source"] == "tuned"
    assert res.extra["rig"]["name"] == "lab6"


def test_compare_analytic_mpc_runs_on_lab6(lab6):
    res = _exp("compare_analytic_mpc").run(1.2, 0, Progress(False), rig=lab6, retune=True, tune_budget=1,
                                          scenarios=("heave",), controllers=("cascade-dob", "mpc-linear"),
                                          extras=False)
    _finite_not_diverged(res, allow_nan=("qp_iters_median",))
    assert [r.name for r in res.runs] == ["heave/cascade-dob", "heave/mpc-linear"]
    assert res.extra["mpc"]["m_bar_kg"] != pytest.approx(0) and res.extra["rig"]["name"] == "lab6"
    # the module-level experiment is back on the built-in rig (other tests use it)
    assert _exp("compare_analytic_mpc").design()["platform"].X0[2] == pytest.approx(1.540)


def test_seed002b_runs_on_lab8(lab8):
    res = _exp("seed002b_shaking_table").run(1.2, 0, Progress(False), rig=lab8, retune=True, tune_budget=1,
                                             controllers=("position-only", "internal-force-pi"), robustness=False)
    _finite_not_diverged(res)
    assert [r.name for r in res.runs] == ["position-only", "internal-force-pi"]
    assert res.extra["tuning"]["internal-force-pi"]["source"] == "tuned"
    assert res.extra["rig"]["name"] == "lab8"


def test_linear_mpc_builder_is_the_codegen_and_experiment_recipe(lab6):
    from optctl.codegen.mpc_osqp import platform_mpc_kwargs
    from optctl.mpc import LinearMPC, linear_mpc_for_rig

    mdl, kw = platform_mpc_kwargs(20, 1)
    assert np.array_equal(kw["Q"], 1e6 * mdl["C"].T @ mdl["C"] + np.diag([0.0, 1e2, 1e-10]))
    assert list(kw["x_lb"]) == [-0.22, -np.inf, -2e4] and kw["du_ub"] == 2e6
    d = linear_mpc_for_rig(lab6, N=10)
    assert d.A.shape == (18, 18) and d.kwargs["N"] == 10 and d.kwargs["dt_s"] == lab6.dt_s
    mpc = d.build("linear")
    assert isinstance(mpc, LinearMPC)
    one = linear_mpc_for_rig(lab6, leg=2, N=10)
    assert one.A.shape == (3, 3) and one.legs == (2,)
    with pytest.raises(ConfigError, match="leg must be in 0..5"):
        linear_mpc_for_rig(lab6, leg=6)
    with pytest.raises(ConfigError, match="unknown MPC variant"):
        d.build("quadratic")
