"""Seeds 003 and 004 experiments on their CI durations: rankings and recorded tuning.

Both run on the realistic planar plant (``[imperfections]``: gear compliance,
calibration error, ripple, Stribeck friction, quantisation, drive lag, one-sample
delay) and are tuned by :mod:`optctl.tuning_policy` (robust over the planar
uncertainty set, one roughness budget); the tests use a small tuning budget so the
file stays quick. The full-length numbers are in the experiment docstrings.

003: AJ-S lowers T-RSME and S-RSME against Slotine-Li tracking, the S reduction
exceeding the T reduction (the paper's shape), and beats Slotine-Li + integral.
004: the path-frame contour law (cc-se2-path) tracks better than APD and
coordinates better than the unit-consistent joint-sync law (cc-se1-jpinv); the
paper-literal cc-se1 (J^T S e_a with R = 30) diverges; APD's maximum per-axis error
lies in the paper's [0.5, 2] mm range.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from optctl.experiments.seed003_ajs_line import AJSLineExperiment, coordinate_search, trapezoid_line
from optctl.experiments.seed004_cc_circle import CCCircleExperiment, circle_reference
from optctl.runner import Progress, registry


EXP003 = AJSLineExperiment(tune_budget=6)
EXP004 = CCCircleExperiment(tune_budget=6)


@pytest.fixture(scope="module")
def res003():
    return EXP003.run(EXP003.ci_duration_s, 0, Progress(False))


@pytest.fixture(scope="module")
def res004():
    return EXP004.run(EXP004.ci_duration_s, 0, Progress(False))


def test_registered():
    reg = registry()
    assert "seed003-ajs-line" in reg and "seed004-cc-circle" in reg


def test_references():
    t, p, v, a, th = trapezoid_line((0.22, 0.19), (0.35, 0.29), 0.2, 5.0, 0.002, 500)
    assert np.linalg.norm(p[-1] - [0.35, 0.29]) < 1e-12
    assert np.max(np.linalg.norm(v, axis=1)) == pytest.approx(0.2)
    np.testing.assert_allclose(np.diff(p, axis=0) / 0.002, 0.5 * (v[1:] + v[:-1]), atol=2e-4)  # exact except at corners
    ref = circle_reference(0.002, 500)
    np.testing.assert_allclose(ref[0, 0:2], [0.29, 0.31], atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(ref[:, 0:2] - [0.29, 0.25], axis=1), 0.06, atol=1e-12)
    assert np.max(np.linalg.norm(ref[:, 2:4], axis=1)) == pytest.approx(0.5)
    # theta is the direction of the desired velocity
    k = 200
    np.testing.assert_allclose(ref[k, 2:4] / np.linalg.norm(ref[k, 2:4]), [np.cos(ref[k, 6]), np.sin(ref[k, 6])], atol=1e-12)


def test_coordinate_search_finds_minimum_and_restores_feasibility():
    calls = []

    def cost(g):
        calls.append(g)
        if g["a"] > 50:  # infeasible region contains the start
            return np.inf
        return (np.log(g["a"] / 3.0)) ** 2 + (np.log(g["b"] / 0.2)) ** 2

    best, c, hist = coordinate_search(cost, {"a": 100.0, "b": 1.0}, ["a", "b"], max_evals=200)
    assert len(hist) == len(calls)
    assert best["a"] == pytest.approx(3.0, rel=0.2) and best["b"] == pytest.approx(0.2, rel=0.2)


def test_seed003_ranking_matches_paper(res003):
    a, aj, ti = res003.run("ajs-paper"), res003.run("ajs"), res003.run("tracking-i")
    for r in res003.runs:
        assert not r.diverged, r.name
        for k in ("t_rsme_mrad", "s_rsme_mrad", "t_rsme_link_mrad", "s_rsme_link_mrad", "max_task_mm"):
            assert np.isfinite(r.metrics[k]) and r.metrics[k] > 0
    red = res003.extra["reduction_percent"]
    assert red["form"] == "ajs-paper"
    # paper: -19.1 % T-RSME, -34.2 % S-RSME, S reduced more than T (AJ-S in the paper's form)
    assert red["t_rsme"] > 19.1 and red["s_rsme"] > 34.2
    assert red["s_rsme"] > red["t_rsme"]
    # the projection form synchronises too (its T reduction is small: module docstring)
    assert red["ajs"]["s_rsme"] > 34.2 and red["ajs"]["t_rsme"] > 0
    # what AJ-S adds beyond an integral: both forms beat Slotine-Li + integral
    for r in (a, aj):
        assert r.metrics["t_rsme_mrad"] < ti.metrics["t_rsme_mrad"]
        assert r.metrics["s_rsme_mrad"] < ti.metrics["s_rsme_mrad"]
    assert set(res003.extra["paper_gain_runs"]) == set(EXP003.controllers)


def test_tuning_is_recorded_and_equal(res003, res004):
    for res, exp in ((res003, EXP003), (res004, EXP004)):
        ex = res.extra
        assert ex["tuning_seed"] != res.seed and ex["tuning_policy"] == "optctl.tuning_policy.tune"
        assert [v["name"] for v in ex["uncertainty"]["variants"]][0] == "nominal"
        for n in exp.controllers:
            tun = ex["tuning"][n]
            assert tun["evaluations"] >= 3  # distinct candidates (budget 6)
            assert all(np.isfinite(float(v)) and float(v) > 0 for v in tun["gains"].values())
            assert tun["policy"]["policy"]["roughness_budget"] == ex["roughness_budget"]
        json.dumps(ex, default=float)  # serialisable into settings.json
    # every law the papers ran is tuned to meet the policy, except the literal cc-se1
    for res, names in ((res003, EXP003.controllers), (res004, ("cc-se2", "cc-se2-path", "apd"))):
        for n in names:
            assert res.extra["tuning"][n]["feasible"], n
            assert res.run(n).metrics["roughness"] <= 1.05 * res.extra["roughness_budget"], n


def test_seed004_ranking_as_simulated(res004):
    lit1, se1, se2, path, apd = (res004.run(n) for n in ("cc-se1", "cc-se1-jpinv", "cc-se2", "cc-se2-path", "apd"))
    assert not (se1.diverged or path.diverged or apd.diverged)
    # the paper-literal s_e1 = J^T S e_a with the paper's R = 30 diverges (units, law docstring)
    assert res004.extra["paper_gain_runs"]["cc-se1"]["rmse_task_mm"] > 20.0
    # the path-frame contour law tracks better than APD, and coordinates better than cc-se1-jpinv
    assert path.metrics["rmse_task_mm"] < apd.metrics["rmse_task_mm"]
    assert path.metrics["rmse_contour_mm"] < se1.metrics["rmse_contour_mm"]
    # APD at the paper's order of error (004 Fig. 4: about +-1 mm / +-0.8 mm)
    e = apd.series["e_task_m"]
    assert 0.5 <= 1e3 * np.max(np.abs(e)) <= 2.0


def test_allocation_comparison_recorded(res004):
    al = res004.extra["allocation"]
    assert al["nominal_limits"]["max_diff_Nm"] < 1e-6  # limits inactive: QP = pseudo-inverse
    tight = al["tight_limits"]
    assert tight["peak_qp_Nm"] <= tight["tau_max_Nm"] + 1e-9
    assert tight["max_residual_qp_N"] < tight["max_residual_clipped_pinv_N"]


def test_plots_written(res003, res004, tmp_path):
    for exp, res in ((EXP003, res003), (EXP004, res004)):
        paths = exp.plot(res, tmp_path)
        assert paths and all(p.exists() and p.stat().st_size > 1000 for p in paths)
    res003.save(tmp_path / "r3")
    m = json.loads((tmp_path / "r3" / "metrics.json").read_text())
    assert set(m["controllers"]) == {"ajs", "ajs-paper", "tracking", "tracking-i"}
