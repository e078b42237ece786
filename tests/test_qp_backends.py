"""The QP backend layer shared by allocation and MPC (:mod:`optctl.allocation.backends`).

One uniform call, ``solve_qp(P, q, G, h, A, b, lb, ub, solver=...) -> QPResult``:
every solver gives the same minimiser; a numerical failure is a status, never an
exception; usage errors raise ``ConfigError`` before any work. The allocator's
backends and the MPC QP (native OSQP workspace and the qpsolvers route) run through it.
"""

from __future__ import annotations

import numpy as np
import pytest

from optctl.allocation import (
    QP_STATUSES,
    OSQPWorkspace,
    QPAllocator,
    QPResult,
    available_solvers,
    force_bounds,
    solve_qp,
)
from optctl.exceptions import ConfigError
from optctl.models.alloc_geometry import leg_jacobian, shaking_table_geometry

SOLVERS = [s for s in ("daqp", "quadprog", "osqp", "qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:osqp",
                       "qpsolvers:proxqp") if s in available_solvers()]


def _problem(seed: int = 0, n: int = 8):
    """A strictly convex QP with equalities, inequalities and bounds, some active."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    P = M @ M.T + n * np.eye(n)
    q = 10 * rng.standard_normal(n)
    x_feas = rng.uniform(-0.3, 0.3, n)  # strictly inside every constraint
    A = rng.standard_normal((2, n))
    b = A @ x_feas
    G = rng.standard_normal((3, n))
    h = G @ x_feas + 0.05
    lb, ub = np.full(n, -0.5), np.full(n, 0.5)
    return P, q, G, h, A, b, lb, ub


def _kkt_ok(x, P, q, G, h, A, b, lb, ub, tol=1e-6):
    return (np.abs(A @ x - b).max() < tol and (G @ x - h).max() < tol
            and (lb - x).max() < tol and (x - ub).max() < tol)


def test_every_solver_gives_the_same_minimiser():
    P, q, G, h, A, b, lb, ub = _problem()
    ref = solve_qp(P, q, G, h, A, b, lb, ub, solver="quadprog")
    assert isinstance(ref, QPResult) and ref.status == "solved" and ref.found
    assert _kkt_ok(ref.x, P, q, G, h, A, b, lb, ub)
    n_active = int(np.sum(np.isclose(np.abs(ref.x), 0.5, atol=1e-9))) + int(np.sum(np.isclose(G @ ref.x, h)))
    assert n_active >= 1  # the comparison exercises active constraints
    assert len(SOLVERS) >= 4
    for s in SOLVERS:
        r = solve_qp(P, q, G, h, A, b, lb, ub, solver=s)
        assert r.status == "solved", (s, r.message)
        assert r.solver == (s if ":" in s else s)
        np.testing.assert_allclose(r.x, ref.x, atol=2e-6, err_msg=s)
        assert abs(r.obj - ref.obj) < 1e-5 * max(1.0, abs(ref.obj)), s


def test_enum_solver_equalities_and_bounds():
    P, q, _, _, A, b, lb, ub = _problem(3)
    A, b = A[:1], b[:1]
    Jt = np.vstack([A, np.random.default_rng(1).standard_normal((5, 8))])  # n - m_e = 2 free
    bb = np.concatenate([b, np.zeros(5)])
    ref = solve_qp(P, q, None, None, Jt, bb, lb, ub, solver="quadprog")
    r = solve_qp(P, q, None, None, Jt, bb, lb, ub, solver="enum")
    assert r.status == "solved"
    np.testing.assert_allclose(r.x, ref.x, atol=1e-9)
    with pytest.raises(ConfigError, match="no G"):
        solve_qp(P, q, np.ones((1, 8)), [1.0], Jt, bb, lb, ub, solver="enum")


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_problem_is_a_status_not_an_exception(solver):
    n = 4
    P, q = np.eye(n), np.zeros(n)
    A, b = np.ones((1, n)), np.array([10.0])  # sum x = 10 with |x| <= 1: infeasible
    r = solve_qp(P, q, None, None, A, b, -np.ones(n), np.ones(n), solver=solver)
    assert r.status in ("infeasible", "max_iter", "error"), (solver, r)
    assert r.status in QP_STATUSES and not r.found


def test_iteration_limit_and_solver_error_are_data():
    P, q, G, h, A, b, lb, ub = _problem(1)
    r = solve_qp(P, q, G, h, A, b, lb, ub, solver="osqp", max_iter=1, polishing=False)
    assert r.status == "max_iter" and r.iterations == 1 and r.x is not None and not r.found
    # a non-convex cost: quadprog refuses it, reported as data
    r = solve_qp(-np.eye(3), np.ones(3), None, None, None, None, -np.ones(3), np.ones(3), solver="quadprog")
    assert r.status == "error" and r.x is None and "quadprog" in r.message


def test_usage_errors_raise_config_error_before_work():
    P, q, G, h, A, b, lb, ub = _problem()
    with pytest.raises(ConfigError, match="not installed"):
        solve_qp(P, q, G, h, A, b, lb, ub, solver="no-such-solver")
    with pytest.raises(ConfigError, match="length 8"):
        solve_qp(P, q, G, h, A, b, lb[:3], ub)
    with pytest.raises(ConfigError, match="columns"):
        solve_qp(P, q, G[:, :3], h, A, b, lb, ub)
    with pytest.raises(ConfigError, match="together"):
        solve_qp(P, q, G, None, A, b, lb, ub)


def test_osqp_workspace_updates_and_imposes_rho(monkeypatch):
    import scipy.sparse as sp

    P, q, G, h, A, b, lb, ub = _problem(2)
    Am = sp.csc_matrix(np.vstack([A, G, np.eye(8)]))
    l = np.concatenate([b, np.full(3, -np.inf), lb])
    u = np.concatenate([b, h, ub])
    ws = OSQPWorkspace(sp.triu(sp.csc_matrix(P), format="csc"), q, Am, l, u, eps_abs=1e-9, eps_rel=1e-9,
                       polishing=True)
    r1 = ws.solve(rho=0.1)
    ref = solve_qp(P, q, G, h, A, b, lb, ub, solver="quadprog")
    assert r1.status == "solved" and r1.y is not None and r1.y.shape == (13,)
    np.testing.assert_allclose(r1.x, ref.x, atol=1e-6)
    # a new linear cost through update(): same pattern, new minimiser
    q2 = -q
    ws.update(q=q2)
    r2 = ws.solve(np.zeros(8), np.zeros(13), rho=0.1)
    np.testing.assert_allclose(r2.x, solve_qp(P, q2, G, h, A, b, lb, ub, solver="quadprog").x, atol=1e-6)
    # the same data and start give the same iterations (no hidden history)
    r3 = ws.solve(np.zeros(8), np.zeros(13), rho=0.1)
    assert r3.iterations == r2.iterations
    # an exception inside OSQP is data
    def boom(*a, **k):
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(ws._s, "solve", boom)
    bad = ws.solve(np.zeros(8), np.zeros(13))
    assert bad.status == "error" and bad.message.startswith("osqp raised") and bad.x is None


@pytest.mark.parametrize("backend", ["daqp", "quadprog", "osqp", "enum", "qpsolvers:daqp"])
def test_allocator_backend_solves_its_own_qp_through_solve_qp(backend):
    """QPAllocator's answer is solve_qp's answer on the QP it publishes (QPAllocator.build)."""
    geo = shaking_table_geometry()
    f_min, f_max = force_bounds(28e6, 0.0, np.full(8, 0.0013))
    settings = {"max_iter": 20000} if backend == "osqp" else None  # a tight problem for first-order OSQP
    alloc = QPAllocator(8, f_min, f_max, rho=0.1, backend=backend, backend_settings=settings)
    J = leg_jacobian(np.array([0.05, -0.02, 0.03, 0.01, 0.0, 0.02]), *geo)
    f = 36.3e3 * np.array([1, -1, 1, -1, 1, -1, 1, -1.0])  # reachable; the minimum norm is not
    F = J.T @ f
    res = alloc.solve(J, F)
    assert res.status == 0 and np.any(res.active != 0)
    d = alloc.build(J, F)
    r = solve_qp(d["P"], d["q"], None, None, d["A"], d["b"], d["lb"], d["ub"], solver="quadprog")
    assert r.status == "solved"
    np.testing.assert_allclose(res.f_N, r.x, atol=1e-6 * alloc.scale_N)


def test_mpc_qp_runs_on_the_shared_layer():
    """MPCQP's native route is an OSQPWorkspace, its comparison route solve_qp."""
    from optctl.mpc.qp import MPCQP

    nx, nu, N = 2, 1, 8
    A = np.array([[1.0, 0.01], [0.0, 1.0]])
    B = np.array([[0.0], [0.01]])
    sols = {}
    for backend in ("osqp", "daqp"):  # native workspace; qpsolvers route of solve_qp
        qp = MPCQP(nx, nu, N, backend=backend, settings={"eps_abs": 1e-9, "eps_rel": 1e-9} if backend == "osqp" else None)
        qp.set_model(A, B)
        qp.set_weights(np.diag([10.0, 0.1]), np.eye(1) * 1e-2, np.diag([10.0, 0.1]))
        qp.set_vectors(np.array([0.1, 0.0]), np.zeros((N + 1, nx)), np.zeros((N, nu)), np.zeros(nx),
                       np.full(nx, -1.0), np.full(nx, 1.0), np.full(nu, -2.0), np.full(nu, 2.0))
        res = qp.solve()
        assert res.status == "solved"
        sols[backend] = res
        if backend == "osqp":
            assert isinstance(qp._solver, OSQPWorkspace)
    np.testing.assert_allclose(sols["osqp"].z, sols["daqp"].z, atol=1e-5)
    assert sols["osqp"].iters > 0
