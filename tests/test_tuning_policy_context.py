"""Where :func:`optctl.tuning_policy.tune` runs its jobs (issue 16): without ``map_fn``
it uses the innermost :func:`~optctl.tuning_policy.parallel` block's map (builtin
:func:`map` outside), and under :func:`~optctl.tuning_policy.capture_evaluate` it hands
out its ``evaluate`` instead of searching. The evaluation is an analytic stand-in for
a closed loop (a quadratic bowl in log gains, "diverging" above a gain product), so the
tests take milliseconds.
"""

from __future__ import annotations

import math

import pytest

from optctl import tuning_policy as tp
from optctl.exceptions import ConfigError

SPACE = {"Kp": (1.0, 100.0), "Kd": (0.01, 1.0)}
SET = tp.HYDRAULIC_SET.subset(["nominal", "bulk_modulus_x0.6"])


def evaluate(g, variant, seed):
    soft = variant.bulk_modulus_scale
    if g["Kp"] * g["Kd"] > 20.0 * soft:  # the soft plant "diverges" earlier
        return {"metric": math.inf, "error": math.inf, "diverged": True, "roughness": 0.0}
    m = math.log(g["Kp"] / 30.0) ** 2 + math.log(g["Kd"] / 0.2) ** 2 + 1e-3 * (seed % 7)
    return {"metric": m, "error": 5.0 * m, "diverged": False, "roughness": 0.001 * g["Kd"]}


class CountingMap:
    def __init__(self):
        self.jobs = 0
        self.calls = 0

    def __call__(self, f, jobs):
        jobs = list(jobs)
        self.calls += 1
        self.jobs += len(jobs)
        return [f(j) for j in reversed(jobs)][::-1]  # evaluated out of order, returned in order


def _tune(**kw):
    return tp.tune(evaluate, SPACE, uncertainty=SET, budget=12, seed=3, error_bound=10.0,
                   extend_edges=False, **kw)


def test_tune_uses_the_active_map_and_gives_the_serial_result():
    serial = _tune()
    m = CountingMap()
    with tp.parallel(m):
        assert tp.active_map() is m
        routed = _tune()
    assert tp.active_map() is map
    assert m.jobs == routed.simulations > 0 and m.calls >= 2
    assert routed.gains == serial.gains and routed.cost == serial.cost
    assert [e["gains"] for e in routed.log] == [e["gains"] for e in serial.log]


def test_explicit_map_fn_wins_and_blocks_nest():
    outer, inner, given = CountingMap(), CountingMap(), CountingMap()
    with tp.parallel(outer):
        with tp.parallel(inner):
            _tune()
            _tune(map_fn=given)
        assert tp.active_map() is outer
    assert inner.jobs > 0 and given.jobs > 0 and outer.jobs == 0


def test_assess_uses_the_active_map():
    m = CountingMap()
    with tp.parallel(m):
        a = tp.assess(evaluate, {"Kp": 30.0, "Kd": 0.2}, SET, seed=0, error_bound=10.0)
    assert m.jobs == len(SET.variants) and a.robust_ok


def test_capture_hands_out_evaluate_after_validation_and_runs_nothing():
    m = CountingMap()
    with tp.parallel(m), tp.capture_evaluate():
        with pytest.raises(tp.EvaluateCaptured) as ei:
            _tune()
        with pytest.raises(ConfigError, match="budget"):  # validation still comes first
            tp.tune(evaluate, SPACE, uncertainty=SET, budget=1, seed=3, error_bound=10.0)
    assert m.jobs == 0
    cap = ei.value
    assert cap.evaluate is evaluate and cap.call["budget"] == 12 and cap.call["seed"] == 3
    assert cap.call["uncertainty"] is SET and cap.call["space"] == SPACE
    assert _tune().simulations > 0  # outside the block: a real search again


def test_parallel_rejects_a_non_callable():
    with pytest.raises(ConfigError, match="callable"):
        with tp.parallel(3):
            pass


def test_current_tune_names_the_search_in_progress():
    seen = []

    def spy(f, jobs):
        jobs = list(jobs)
        cur = tp.current_tune()
        seen.append(cur is not None and all(j[0] is cur[0] for j in jobs) and cur[1]["budget"] == 12)
        return [f(j) for j in jobs]

    assert tp.current_tune() is None
    _tune(map_fn=spy)
    assert seen and all(seen) and tp.current_tune() is None
