"""Seeds 003 and 004 experiments on their CI durations: rankings and recorded tuning.

003 (AJ-S vs Slotine-Li): the paper's ranking holds in simulation (AJ-S lower T-RSME
and S-RSME) and is asserted.

004 (cross-coupled vs APD): the simulation DISAGREES with the paper. With every
controller tuned by the same coordinate search under the same torque-chatter budget,
APD tracks better than both cross-coupled laws. Physical reason (see the report and
``experiments/seed004_cc_circle.py``): the error here is dominated by loop delay
(velocity differencing and filtering, 200 Hz drive, ZOH), not by model mismatch
(the same errors appear with an exact model); the cross-coupled law's Slotine-Li-type
reference velocity ties its damping to its stiffness (``K_d + M_e P``), which feeds
more encoder noise per unit of stiffness, and its integral of the synchronisation
error is taken in the fixed frame while the path normal rotates at 8.3 rad/s, turning
accumulated normal error into tangential lag. The test asserts what is true: APD
lowest on the tracking and contour RMS, and ``cc-se2`` tracking better than ``cc-se1``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from optctl.experiments.seed003_ajs_line import EXPERIMENT as EXP003
from optctl.experiments.seed003_ajs_line import coordinate_search, trapezoid_line
from optctl.experiments.seed004_cc_circle import EXPERIMENT as EXP004
from optctl.experiments.seed004_cc_circle import circle_reference
from optctl.runner import Progress, registry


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
    a, t = res003.run("ajs"), res003.run("tracking")
    assert not a.diverged and not t.diverged
    for k in ("t_rsme_mrad", "s_rsme_mrad", "max_task_mm"):
        assert np.isfinite(a.metrics[k]) and a.metrics[k] > 0
    # paper: -19.1 % T-RSME, -34.2 % S-RSME
    assert a.metrics["t_rsme_mrad"] < 0.9 * t.metrics["t_rsme_mrad"]
    assert a.metrics["s_rsme_mrad"] < 0.9 * t.metrics["s_rsme_mrad"]
    red = res003.extra["reduction_percent"]
    assert red["t_rsme"] > 10 and red["s_rsme"] > 10


def test_tuning_is_recorded_and_equal(res003, res004):
    for res, names in ((res003, ("ajs", "tracking")), (res004, ("cc-se1", "cc-se2", "apd"))):
        ex = res.extra
        assert ex["tuning_seed"] != res.seed
        for n in names:
            tun = ex["tuning"][n]
            assert tun["evaluations"] == len(tun["history"]) > 5
            assert tun["feasible"], (n, "no gain set met the chatter budget")
            assert all(np.isfinite(float(v)) and float(v) > 0 for v in tun["gains"].values())
        json.dumps(ex, default=float)  # serialisable into settings.json
    # the reported runs stay near the common chatter budget they were tuned under
    for res in (res003, res004):
        for r in res.runs:
            assert r.metrics["chatter_Nm"] < 1.5 * res.extra["chatter_budget_Nm"]


def test_seed004_ranking_as_simulated(res004):
    se1, se2, apd = res004.run("cc-se1"), res004.run("cc-se2"), res004.run("apd")
    assert not (se1.diverged or se2.diverged or apd.diverged)
    # disagreement with the paper (explained in the module docstring): APD best
    for cc in (se1, se2):
        assert apd.metrics["rmse_task_mm"] < cc.metrics["rmse_task_mm"]
        assert apd.metrics["rmse_contour_mm"] < cc.metrics["rmse_contour_mm"]
    # between the cross-coupled versions, the contour-error version tracks better
    assert se2.metrics["rmse_task_mm"] < se1.metrics["rmse_task_mm"]
    assert se2.metrics["max_task_mm"] < se1.metrics["max_task_mm"]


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
    assert set(m["controllers"]) == {"ajs", "tracking"}
