"""Robustness of :class:`optctl.allocation.QPAllocator` (issue #14, defect 6).

A singular or rank-deficient Jacobian (with or without the internal-force penalty
``rho``) and a huge *finite* demand are numerical trouble, not errors: every backend
returns bounded, finite forces with a degraded status, never an exception, and a
finite demand is never reported as non-finite.  Geometry: the HPM-2AR-like table of
``optctl.bench.alloc`` at its home pose, ±36.4 kN bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from optctl.allocation import QPAllocator, available_backends, force_bounds
from optctl.bench.alloc import leg_jacobian, shaking_table_geometry
from optctl.protocol import Status

BACKENDS = available_backends()
F_MIN, F_MAX = force_bounds(28e6, 0.0, np.full(8, 0.0013))
SCALE = float(F_MAX[0])


@pytest.fixture(scope="module")
def J_home():
    return leg_jacobian(np.zeros(6), *shaking_table_geometry(perturb_m=0.005, seed=3))


def _bounded(res) -> bool:
    f = res.f_N
    return bool(np.isfinite(f).all() and np.all(f >= F_MIN - 1e-9) and np.all(f <= F_MAX + 1e-9))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("rho", [0.0, 0.1])
def test_singular_jacobian_is_fallback_not_exception(backend, rho):
    alloc = QPAllocator(8, F_MIN, F_MAX, rho=rho, backend=backend)
    res = alloc.solve(np.zeros((8, 6)), np.full(6, 1e3))
    assert res.status == Status.FALLBACK and not res.controllable
    assert _bounded(res)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("rho", [0.0, 0.1])
def test_rank_deficient_jacobian_is_reported_and_still_allocates(backend, rho, J_home):
    J = J_home.copy()
    J[:, 5] = J[:, 4]  # two task directions the legs cannot tell apart: rank 5
    f_true = 0.3 * SCALE * np.random.default_rng(2).uniform(-1, 1, 8)
    F = J.T @ f_true  # reachable although J is rank-deficient
    alloc = QPAllocator(8, F_MIN, F_MAX, rho=rho, backend=backend)
    res = alloc.solve(J, F)
    assert res.status == Status.FALLBACK and not res.controllable
    assert _bounded(res)
    # the saturated least-squares fallback still meets the reachable demand
    assert res.residual_N < 1e-3 * SCALE


@pytest.mark.parametrize("backend", BACKENDS)
def test_huge_finite_demand_is_saturated_not_nonfinite(backend, J_home):
    alloc = QPAllocator(8, F_MIN, F_MAX, rho=0.1, backend=backend)
    d = np.array([1.0, -0.5, 0.2, 0.0, 0.3, -0.1])
    res = alloc.solve(J_home, 1e308 * d)
    assert res.status == Status.FALLBACK and res.controllable
    assert _bounded(res) and np.isfinite(res.residual_N)
    # the same direction at a merely infeasible size saturates the same way
    ref = alloc.solve(J_home, 1e9 * d)
    assert ref.status == Status.FALLBACK
    np.testing.assert_allclose(res.f_N, ref.f_N, atol=1e-6 * SCALE)
    # one huge component alone, and the largest finite double
    res1 = alloc.solve(J_home, np.array([np.finfo(float).max, 0, 0, 0, 0, 0]))
    assert res1.status == Status.FALLBACK and _bounded(res1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_nonfinite_demand_still_held(backend, J_home):
    alloc = QPAllocator(8, F_MIN, F_MAX, rho=0.1, backend=backend)
    for bad in (np.nan, np.inf):
        res = alloc.solve(J_home, np.array([bad, 0, 0, 0, 0, 0.0]))
        assert res.status == Status.E_NONFINITE and np.array_equal(res.f_N, np.zeros(8))


def test_sane_demand_unchanged_ok(J_home):
    """The rank test does not degrade a regular Jacobian: OK, exact wrench."""
    f = 0.2 * SCALE * np.random.default_rng(5).uniform(-1, 1, 8)
    for rho in (0.0, 0.1):
        res = QPAllocator(8, F_MIN, F_MAX, rho=rho).solve(J_home, J_home.T @ f)
        assert res.status == Status.OK and res.controllable and res.residual_N < 1e-6
