r"""One QP backend layer, shared by the force allocator and the MPC solvers.

Two entry points, both in the form of ``qpsolvers``

.. math::

    \min_x\ \tfrac12 x^T P x + q^T x \quad\text{s.t.}\quad
    G x \le h,\quad A x = b,\quad lb \le x \le ub ,

* :func:`solve_qp` -- stateless: one call, one problem, any solver
  (``"daqp"``, ``"quadprog"`` and ``"osqp"`` called natively, ``"enum"`` the exact
  closed-form enumeration :func:`optctl.allocation.closed_form.null_space_qp`, any other
  :data:`qpsolvers.available_solvers` name -- or ``"qpsolvers:<name>"`` to force the
  ``qpsolvers`` route -- through :func:`qpsolvers.solve_problem`);
* :class:`OSQPWorkspace` -- stateful: one ``osqp.OSQP`` set up once with a fixed
  sparsity pattern, then only its numbers updated and warm-started (the MPC QP of
  :class:`optctl.mpc.qp.MPCQP`, the RTI step of :class:`optctl.mpc.nonlinear.HydraulicNMPC`
  and the ``"osqp"`` backend of :class:`optctl.allocation.QPAllocator`).

Both return a :class:`QPResult`. A *numerical* failure (infeasible, iteration limit,
a solver that raises) is data: ``status`` says what happened, ``x`` is ``None`` when
the solver produced nothing. Only a *usage* error (inconsistent shapes, an unknown or
uninstalled solver name) raises :class:`~optctl.exceptions.ConfigError`, before any
work.

The adapters :class:`QPAllocator` holds per solver (warm-start state such as DAQP's
active-set hint and the OSQP workspace) are the ``*Backend`` classes at the end of
this module; they call :func:`solve_qp` / :class:`OSQPWorkspace` and nothing else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from optctl.allocation.closed_form import null_space_qp
from optctl.exceptions import ConfigError, SolverError

__all__ = [
    "QPResult",
    "QP_STATUSES",
    "solve_qp",
    "OSQPWorkspace",
    "available_solvers",
    "available_backends",
]

#: Every value :attr:`QPResult.status` takes.
QP_STATUSES = ("solved", "inaccurate", "max_iter", "infeasible", "error")

_NATIVE = ("daqp", "quadprog", "osqp", "enum")

#: one-shot OSQP of :func:`solve_qp`: accurate and polished (the allocator checks
#: ``A x = b`` to 1e-7 of the scaled problem); a bounded number of iterations
_OSQP_ONE_SHOT = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 4000}


@dataclass(frozen=True, slots=True)
class QPResult:
    """Outcome of one QP solve (data, never an exception).

    Attributes
    ----------
    x : numpy.ndarray or None
        Primal solution; for ``"max_iter"`` / ``"inaccurate"`` the solver's last
        iterate; ``None`` when the solver produced none.
    status : str
        One of :data:`QP_STATUSES`: ``"solved"``, ``"inaccurate"`` (solved to a
        relaxed tolerance), ``"max_iter"``, ``"infeasible"``, ``"error"``.
    iterations : int
        Solver iterations (``-1`` when the solver does not report them).
    y : numpy.ndarray or None
        Dual solution where the solver reports it in its own row order (OSQP:
        the rows of the workspace's constraint matrix), else ``None``.
    obj : float
        ``1/2 x'Px + q'x`` as reported by the solver (NaN without a solution).
    rho : float
        OSQP's ADMM step size after the solve (NaN for other solvers).
    solver : str
        The solver that ran (``"daqp"``, ``"osqp"``, ``"qpsolvers:proxqp"``, ...).
    message : str
        The solver's own status text, for diagnostics; when the solver raised, it
        starts with ``"<solver> raised"`` (``status = "error"``, ``x = None``).
    """

    x: np.ndarray | None
    status: str
    iterations: int = -1
    y: np.ndarray | None = None
    obj: float = float("nan")
    rho: float = float("nan")
    solver: str = ""
    message: str = ""

    @property
    def found(self) -> bool:
        """``status`` is ``"solved"`` or ``"inaccurate"`` and ``x`` exists."""
        return self.status in ("solved", "inaccurate") and self.x is not None


def available_solvers() -> list[str]:
    """Solver names :func:`solve_qp` accepts on this installation."""
    out = ["enum"]
    for mod in ("daqp", "quadprog", "osqp"):
        try:
            __import__(mod)
            out.append(mod)
        except ImportError:
            pass
    try:
        import qpsolvers

        out += [f"qpsolvers:{s}" for s in qpsolvers.available_solvers]
        out += [s for s in qpsolvers.available_solvers if s not in out]
    except ImportError:
        pass
    return out


def available_backends() -> list[str]:
    """Backend names :class:`~optctl.allocation.QPAllocator` accepts on this installation:
    :func:`available_solvers` without qpsolvers' bare names (the allocator takes them as
    ``"qpsolvers:<name>"`` only)."""
    return [s for s in available_solvers() if s in ("enum", "daqp", "quadprog", "osqp") or s.startswith("qpsolvers:")]


# ----------------------------------------------------------------------- solve_qp
def _vec(v, n: int | None, name: str) -> np.ndarray | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float).reshape(-1)
    if n is not None and a.size != n:
        raise ConfigError(f"solve_qp: {name} must have length {n}, got {a.size}")
    return a


def _mat(M, n: int, name: str):
    if M is None:
        return None
    if sp.issparse(M):
        if M.ndim != 2 or M.shape[1] != n:
            raise ConfigError(f"solve_qp: {name} must have {n} columns, got shape {M.shape}")
        return M
    a = np.asarray(M, dtype=float)
    if a.ndim == 1:
        a = a.reshape(1, -1)
    if a.ndim != 2 or a.shape[1] != n:
        raise ConfigError(f"solve_qp: {name} must have {n} columns, got shape {a.shape}")
    return a


def _dense(M):
    return M.toarray() if sp.issparse(M) else M


def solve_qp(
    P,
    q,
    G=None,
    h=None,
    A=None,
    b=None,
    lb=None,
    ub=None,
    *,
    solver: str = "daqp",
    initvals: np.ndarray | None = None,
    active_set: np.ndarray | None = None,
    **settings,
) -> QPResult:
    r"""Solve ``min 1/2 x'Px + q'x  s.t.  Gx <= h, Ax = b, lb <= x <= ub`` once.

    Parameters
    ----------
    P : array_like or scipy.sparse matrix
        ``n x n`` symmetric positive (semi-)definite cost matrix (the full matrix,
        not a triangle).
    q : array_like
        Linear cost (``n``).
    G, h : optional
        Inequalities ``G x <= h`` (``m_i x n``, ``m_i``).
    A, b : optional
        Equalities ``A x = b`` (``m_e x n``, ``m_e``).
    lb, ub : array_like, optional
        Bounds (``n``, may hold ``+-inf``); a component with ``lb == ub`` is fixed
        (an equality; DAQP: an immutable one).
    solver : str
        ``"daqp"`` (default), ``"quadprog"``, ``"osqp"`` (native, one-shot, polished),
        ``"enum"`` (closed-form enumeration: equalities and bounds only, needs
        ``n - m_e`` in {1, 2} and ``P`` positive definite), any
        :data:`qpsolvers.available_solvers` name, or ``"qpsolvers:<name>"`` to go
        through :func:`qpsolvers.solve_problem` even for a natively called solver.
    initvals : array_like, optional
        Primal warm start, for solvers that use one (OSQP, the ``qpsolvers``
        route); ignored by the active-set solvers.
    active_set : array_like of int, optional
        DAQP only: initial working set of the *bounds* (``+1`` upper, ``-1`` lower,
        ``0`` free, length ``n``). Hinting more active bounds than free directions is
        refused by DAQP (then a cold retry runs, iterations summed).
    **settings
        Passed to the solver (``iter_limit``/``primal_tol`` for DAQP, OSQP settings,
        ``qpsolvers`` keyword options, ``tol`` for ``"enum"``).

    Returns
    -------
    QPResult
        ``status`` ``"solved"`` with ``x`` on success; a numerical failure is a
        status (``"infeasible"``, ``"max_iter"``, ``"error"`` with the solver's
        message), never an exception.

    Raises
    ------
    ConfigError
        Inconsistent shapes, an unknown or uninstalled solver, or ``G`` given to
        ``"enum"``.
    """
    q = _vec(q, None, "q")
    n = q.size
    P = _mat(P, n, "P")
    if P is None or P.shape != (n, n):
        raise ConfigError(f"solve_qp: P must be {n}x{n}, got {None if P is None else P.shape}")
    G = _mat(G, n, "G")
    A = _mat(A, n, "A")
    h = _vec(h, None if G is None else G.shape[0], "h")
    b = _vec(b, None if A is None else A.shape[0], "b")
    if (G is None) != (h is None) or (A is None) != (b is None):
        raise ConfigError("solve_qp: G and h (and A and b) must be given together")
    lb = _vec(lb, n, "lb")
    ub = _vec(ub, n, "ub")
    x0 = _vec(initvals, n, "initvals")
    name = str(solver)
    if name.startswith("qpsolvers:"):
        return _via_qpsolvers(name.split(":", 1)[1], P, q, G, h, A, b, lb, ub, x0, settings)
    if name == "daqp":
        return _solve_daqp(P, q, G, h, A, b, lb, ub, active_set, settings)
    if name == "quadprog":
        return _solve_quadprog(P, q, G, h, A, b, lb, ub, settings)
    if name == "osqp":
        return _solve_osqp_once(P, q, G, h, A, b, lb, ub, x0, settings)
    if name == "enum":
        return _solve_enum(P, q, G, A, b, lb, ub, settings)
    return _via_qpsolvers(name, P, q, G, h, A, b, lb, ub, x0, settings)


def _import(mod: str):
    try:
        return __import__(mod)
    except ImportError as exc:
        raise ConfigError(f"QP solver {mod!r} is not installed ({exc}); available: {available_solvers()}") from exc


def _solve_daqp(P, q, G, h, A, b, lb, ub, active_set, settings) -> QPResult:
    daqp = _import("daqp")
    n = q.size
    has_box = lb is not None or ub is not None
    ms = n if has_box else 0
    me = 0 if A is None else A.shape[0]
    mi = 0 if G is None else G.shape[0]
    m = ms + me + mi
    bu = np.empty(m)
    bl = np.empty(m)
    sense = np.zeros(m, dtype=np.int32)
    fixed = None
    if has_box:
        lo = np.full(n, -np.inf) if lb is None else lb
        hi = np.full(n, np.inf) if ub is None else ub
        bu[:n] = np.minimum(hi, 1e30)
        bl[:n] = np.maximum(lo, -1e30)
        fixed = lo >= hi
    if me:
        bu[ms : ms + me] = b
        bl[ms : ms + me] = b
        sense[ms : ms + me] = 5  # ACTIVE | IMMUTABLE: equality
    if mi:
        bu[ms + me :] = np.minimum(h, 1e30)
        bl[ms + me :] = -1e30
    rows = [_dense(M) for M in (A, G) if M is not None]
    Am = np.vstack(rows) if rows else np.zeros((0, n))
    kw = {"primal_tol": 1e-9, "iter_limit": 200}
    kw.update(settings)
    warm = False
    if has_box and active_set is not None:
        act = np.asarray(active_set).reshape(n)
        # never hint more active bounds than free directions (DAQP would report an
        # over-determined initial working set)
        if int(np.count_nonzero(act)) + int(fixed.sum()) <= n - me:
            sense[:n][act > 0] = 1  # ACTIVE, upper
            sense[:n][act < 0] = 3  # ACTIVE | LOWER
            warm = bool(np.any(act))
    if has_box:
        sense[:n][fixed] = 5
    Pd = np.ascontiguousarray(_dense(P), dtype=float)
    try:
        x, obj, flag, info = daqp.solve(Pd, q, Am, bu, bl, sense, **kw)
        it = int(info.get("iterations", 0)) if isinstance(info, dict) else -1
        if warm and flag not in (1, 2):  # a bad hint must not cost a failure: retry cold
            sense[:n][~fixed] = 0
            x, obj, flag, info = daqp.solve(Pd, q, Am, bu, bl, sense, **kw)
            it += int(info.get("iterations", 0)) if isinstance(info, dict) else 0
    except Exception as exc:  # noqa: BLE001 - a solver failure is data
        return QPResult(None, "error", -1, solver="daqp", message=f"daqp raised {exc!r}")
    status = {1: "solved", 2: "solved", -1: "infeasible", -4: "max_iter"}.get(int(flag), "error")
    xs = np.asarray(x, dtype=float) if status != "error" else None
    return QPResult(xs, status, it, obj=float(obj) if status == "solved" else float("nan"), solver="daqp",
                    message=f"daqp exitflag {flag}")


def _solve_quadprog(P, q, G, h, A, b, lb, ub, settings) -> QPResult:
    quadprog = _import("quadprog")
    n = q.size
    In = np.eye(n)
    cols, rhs = [], []
    meq = 0
    if A is not None:
        cols.append(_dense(A).T)
        rhs.append(b)
        meq += A.shape[0]
    free = np.ones(n, dtype=bool)
    if lb is not None and ub is not None:
        fixed = lb >= ub
        free = ~fixed
        cols.append(In[:, fixed])
        rhs.append(lb[fixed])
        meq += int(fixed.sum())
    if lb is not None:
        sel = free & np.isfinite(lb)
        cols.append(In[:, sel])
        rhs.append(lb[sel])
    if ub is not None:
        sel = free & np.isfinite(ub)
        cols.append(-In[:, sel])
        rhs.append(-ub[sel])
    if G is not None:
        sel = np.isfinite(h)
        cols.append(-_dense(G)[sel].T)
        rhs.append(-h[sel])
    C = np.hstack(cols) if cols else np.zeros((n, 0))
    c = np.concatenate(rhs) if rhs else np.zeros(0)
    try:
        x, obj, _, iters, _, _ = quadprog.solve_qp(np.asarray(_dense(P), float), -q, C, c, meq, **settings)
    except ValueError as exc:  # "constraints are inconsistent, no solution" / "not positive definite"
        st = "infeasible" if "inconsistent" in str(exc) else "error"
        return QPResult(None, st, -1, solver="quadprog", message=f"quadprog: {exc}")
    except Exception as exc:  # noqa: BLE001
        return QPResult(None, "error", -1, solver="quadprog", message=f"quadprog raised {exc!r}")
    return QPResult(np.asarray(x, dtype=float), "solved", int(iters[0]), obj=float(obj), solver="quadprog",
                    message="quadprog ok")


def _solve_osqp_once(P, q, G, h, A, b, lb, ub, x0, settings) -> QPResult:
    _import("osqp")
    n = q.size
    blocks, lo, hi = [], [], []
    if A is not None:
        blocks.append(sp.csc_matrix(A))
        lo.append(b)
        hi.append(b)
    if G is not None:
        blocks.append(sp.csc_matrix(G))
        lo.append(np.full(G.shape[0], -np.inf))
        hi.append(h)
    if lb is not None or ub is not None:
        blocks.append(sp.identity(n, format="csc"))
        lo.append(np.full(n, -np.inf) if lb is None else lb)
        hi.append(np.full(n, np.inf) if ub is None else ub)
    Am = sp.vstack(blocks, format="csc") if blocks else sp.csc_matrix((0, n))
    l = np.concatenate(lo) if lo else np.zeros(0)
    u = np.concatenate(hi) if hi else np.zeros(0)
    kw = dict(_OSQP_ONE_SHOT)
    kw.update(settings)
    try:
        ws = OSQPWorkspace(sp.triu(sp.csc_matrix(P), format="csc"), q, Am, l, u, **kw)
    except SolverError as exc:
        return QPResult(None, "error", -1, solver="osqp", message=str(exc))
    return ws.solve(x0=x0)


def _solve_enum(P, q, G, A, b, lb, ub, settings) -> QPResult:
    n = q.size
    if G is not None or A is None or lb is None or ub is None:
        raise ConfigError("solve_qp(solver='enum') takes equalities A x = b and bounds lb, ub only (no G, h)")
    try:
        x, nc = null_space_qp(np.asarray(_dense(P), float), q, np.asarray(_dense(A), float).T, b, lb, ub, **settings)
    except np.linalg.LinAlgError as exc:
        return QPResult(None, "error", -1, solver="enum", message=f"enum: {exc}")
    if x is None:
        return QPResult(None, "infeasible", int(nc), solver="enum", message="enum: no feasible candidate (infeasible)")
    return QPResult(x.reshape(n), "solved", int(nc), obj=float(0.5 * x @ (P @ x) + q @ x), solver="enum",
                    message="enum ok")


def _via_qpsolvers(name, P, q, G, h, A, b, lb, ub, x0, settings) -> QPResult:
    try:
        import qpsolvers
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise ConfigError(f"QP solver {name!r} needs qpsolvers ({exc})") from exc
    if name not in qpsolvers.available_solvers:
        raise ConfigError(f"QP solver {name!r} is not installed; available: {available_solvers()}")
    label = f"qpsolvers:{name}"
    if name in qpsolvers.sparse_solvers:
        conv = sp.csc_matrix
    else:
        conv = _dense
    prob = qpsolvers.Problem(conv(P), q, None if G is None else conv(G), h, None if A is None else conv(A), b, lb, ub)
    try:
        sol = qpsolvers.solve_problem(prob, solver=name, initvals=x0, **settings)
    except Exception as exc:  # noqa: BLE001 - a solver failure is data
        return QPResult(None, "error", -1, solver=label, message=f"{label} raised {exc!r}")
    it = -1
    ex = sol.extras or {}
    for key in ("iter", "iterations", "iter_count"):
        if key in ex:
            try:
                it = int(np.asarray(ex[key]).ravel()[0])
            except (TypeError, ValueError, IndexError):
                pass
    if "info" in ex and hasattr(ex["info"], "iter"):
        it = int(ex["info"].iter)
    if not sol.found or sol.x is None:
        return QPResult(None, "infeasible", it, solver=label, message=f"{label} found={sol.found}")
    x = np.asarray(sol.x, dtype=float)
    obj = float(0.5 * x @ (P @ x) + q @ x)
    return QPResult(x, "solved", it, obj=obj, solver=label, message=f"{label} found=True")


# ------------------------------------------------------------------ OSQP workspace
class OSQPWorkspace:
    r"""One ``osqp.OSQP`` set up once with a fixed sparsity pattern, then updated.

    ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u``. Each step overwrites only the
    numbers (:meth:`update`: ``q, l, u`` and the non-zeros ``Px``/``Ax`` in the CSC
    order of the matrices given here), so the KKT factorisation structure is kept.

    Parameters
    ----------
    P_upper : scipy.sparse.csc_matrix
        Upper triangle of ``P`` with every entry that may ever be non-zero stored
        (explicit zeros kept: the pattern never changes).
    q, l, u : array_like
        Initial vectors.
    A : scipy.sparse.csc_matrix
        Constraint matrix (fixed pattern, explicit zeros kept).
    **settings
        OSQP settings (``verbose`` defaults to ``False``).

    Raises
    ------
    SolverError
        OSQP cannot be imported or refuses the set-up (e.g. a non-convex ``P``).
    """

    def __init__(self, P_upper, q, A, l, u, **settings) -> None:
        try:
            import osqp
        except ImportError as exc:
            raise SolverError(f"OSQP cannot be imported: {exc}") from exc
        self._osqp = osqp
        S = osqp.SolverStatus
        self._status = {
            int(S.OSQP_SOLVED): "solved",
            int(S.OSQP_SOLVED_INACCURATE): "inaccurate",
            int(S.OSQP_MAX_ITER_REACHED): "max_iter",
            int(S.OSQP_PRIMAL_INFEASIBLE): "infeasible",
            int(S.OSQP_PRIMAL_INFEASIBLE_INACCURATE): "infeasible",
        }
        kw = {"verbose": False}
        kw.update(settings)
        self.settings = kw
        self.n = int(P_upper.shape[0])
        self.m = int(A.shape[0])
        try:
            s = osqp.OSQP()
            s.setup(P_upper, np.asarray(q, float), A, np.asarray(l, float), np.asarray(u, float), **kw)
        except Exception as exc:  # noqa: BLE001
            raise SolverError(f"OSQP set-up failed: {exc}") from exc
        self._s = s

    @property
    def rho(self) -> float:
        """Current ADMM step size."""
        return float(self._s._solver.get_settings().rho)

    def update(self, *, q=None, l=None, u=None, Px=None, Ax=None) -> None:
        """Overwrite vectors and/or matrix values (same pattern and CSC order)."""
        kw = {k: v for k, v in (("q", q), ("l", l), ("u", u), ("Px", Px), ("Ax", Ax)) if v is not None}
        if kw:
            self._s.update(**kw)

    def warm_start(self, x=None, y=None) -> None:
        """Set the primal and/or dual starting point (zeros = cold)."""
        kw = {k: v for k, v in (("x", x), ("y", y)) if v is not None}
        if kw:
            self._s.warm_start(**kw)

    def solve(self, x0=None, y0=None, rho: float | None = None) -> QPResult:
        """Solve with the current data.

        Parameters
        ----------
        x0, y0 : array_like, optional
            Primal/dual warm start; omitted ones keep OSQP's previous iterate.
        rho : float, optional
            ADMM step size imposed before the solve (a finite value; ``None`` keeps
            the current one), so a replay does not depend on the workspace's history.

        Returns
        -------
        QPResult
            ``y`` is the dual of the rows of ``A``; ``rho`` the step size after the
            solve; ``message`` OSQP's status text. An exception inside OSQP gives
            ``status = "error"``.
        """
        try:
            if rho is not None and math.isfinite(rho) and self.rho != rho:
                self._s.update_settings(rho=float(rho))
            self.warm_start(x0, y0)
            r = self._s.solve(raise_error=False)
        except Exception as exc:  # noqa: BLE001 - a solver failure is data
            return QPResult(None, "error", -1, solver="osqp", message=f"osqp raised {exc!r}")
        status = self._status.get(int(r.info.status_val), "error")
        x = None if r.x is None else np.array(r.x, dtype=float)
        y = None if r.y is None else np.array(r.y, dtype=float)
        obj = float(r.info.obj_val) if status != "infeasible" else float("nan")
        return QPResult(x, status, int(r.info.iter), y, obj, self.rho, "osqp", str(r.info.status))


# ------------------------------------------------------- the allocator's adapters
@dataclass
class _QPData:
    """Scaled QP: min 1/2 x'Px + q'x  s.t. A x = b, lb <= x <= ub  (x = f / scale)."""

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    x0: np.ndarray | None = None
    active_prev: np.ndarray | None = None


@dataclass
class _BackendOut:
    x: np.ndarray | None
    ok: bool
    iterations: int = 0
    message: str = ""


def _out(r: QPResult) -> _BackendOut:
    return _BackendOut(r.x if r.found else None, r.found, max(r.iterations, 0), r.message)


class _Backend:
    """A :class:`QPAllocator` backend: its warm-start memory around :func:`solve_qp`."""

    name = "?"

    def __init__(self, n: int, k: int, **settings) -> None:
        self.n, self.k = n, k
        self.settings = dict(settings)

    def solve(self, d: _QPData) -> _BackendOut:
        return _out(solve_qp(d.P, d.q, None, None, d.A, d.b, d.lb, d.ub, solver=self.name,
                             initvals=d.x0, **self.settings))


class _DaqpBackend(_Backend):
    """DAQP dual active set; warm-started from the previous active bounds."""

    name = "daqp"

    def __init__(self, n: int, k: int, warm_start: bool = True, **settings) -> None:
        _import("daqp")
        super().__init__(n, k, **settings)
        self.warm_start = warm_start

    def solve(self, d: _QPData) -> _BackendOut:
        act = d.active_prev if self.warm_start else None
        return _out(solve_qp(d.P, d.q, None, None, d.A, d.b, d.lb, d.ub, solver="daqp", active_set=act,
                             **self.settings))


class _QuadprogBackend(_Backend):
    """quadprog (Goldfarb–Idnani dual active set)."""

    name = "quadprog"

    def __init__(self, n: int, k: int) -> None:
        _import("quadprog")
        super().__init__(n, k)


class _EnumBackend(_Backend):
    """Exact closed-form enumeration (:func:`~optctl.allocation.closed_form.null_space_qp`)."""

    name = "enum"

    def __init__(self, n: int, k: int, tol: float = 1e-9) -> None:
        super().__init__(n, k, tol=tol)


class _QpsolversBackend(_Backend):
    """Any solver installed for ``qpsolvers`` (``solve_problem`` per call)."""

    #: qpsolvers' defaults are loose for first-order solvers; the allocator checks
    #: ``J^T f = F`` to ``eq_tol``, so it asks for an accurate (polished) answer
    _DEFAULTS = {
        "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 4000},
        "proxqp": {"eps_abs": 1e-10},
    }

    def __init__(self, n: int, k: int, solver: str, **settings) -> None:
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise ConfigError(
                f"qpsolvers backend {solver!r} is not installed; available: {qpsolvers.available_solvers}"
            )
        kw = dict(self._DEFAULTS.get(solver, {}))
        kw.update(settings)
        super().__init__(n, k, **kw)
        self.solver = solver
        self.name = f"qpsolvers:{solver}"


class _OsqpBackend(_Backend):
    """Native OSQP: one :class:`OSQPWorkspace` set up with the dense pattern, then updated.

    ``A = [J^T; I]`` (``k + n`` rows) and the upper triangle of ``P`` are stored with
    every entry structurally non-zero (explicit zeros kept), so the sparsity never
    changes and each step is ``update(q, l, u, Px, Ax)`` + ``solve`` from the
    previous primal/dual iterate (OSQP warm start).
    """

    name = "osqp"

    def __init__(self, n: int, k: int, warm_start: bool = True, **settings) -> None:
        _import("osqp")
        super().__init__(n, k)
        self.settings = dict(
            eps_abs=1e-8,
            eps_rel=1e-8,
            eps_prim_inf=1e-7,
            polishing=True,
            max_iter=1000,  # bounds the time of an infeasible demand (detected late)
            warm_starting=warm_start,
        )
        self.settings.update(settings)
        c, r = np.tril_indices(n)  # column-major order of the upper triangle
        self._Pr, self._Pc = r, c
        self._prob: OSQPWorkspace | None = None
        self.last_iterations = 0

    def _csc_P(self, P: np.ndarray):
        n = self.n
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        return sp.csc_matrix((P[self._Pr, self._Pc], self._Pr, indptr), shape=(n, n))

    def _Ax(self, A: np.ndarray) -> np.ndarray:
        return np.column_stack([A.T, np.ones(self.n)]).ravel()

    def _csc_A(self, A: np.ndarray):
        n, k = self.n, self.k
        rows = np.tile(np.concatenate([np.arange(k), [0]]), n).reshape(n, k + 1)
        rows[:, k] = k + np.arange(n)
        indptr = np.arange(0, (k + 1) * n + 1, k + 1)
        return sp.csc_matrix((self._Ax(A), rows.ravel(), indptr), shape=(k + n, n))

    def solve(self, d: _QPData) -> _BackendOut:
        l = np.concatenate([d.b, d.lb])
        u = np.concatenate([d.b, d.ub])
        try:
            if self._prob is None:
                self._prob = OSQPWorkspace(self._csc_P(d.P), d.q, self._csc_A(d.A), l, u, **self.settings)
            else:
                self._prob.update(q=d.q, l=l, u=u, Px=d.P[self._Pr, self._Pc], Ax=self._Ax(d.A))
        except Exception as exc:  # noqa: BLE001 - a solver failure is data
            self._prob = None  # set up again next time
            return _BackendOut(None, False, 0, f"osqp raised {exc!r}")
        r = self._prob.solve()
        if r.status == "error" and r.message.startswith("osqp raised"):
            self._prob = None
        self.last_iterations = max(r.iterations, 0)
        return _BackendOut(r.x if r.found else None, r.found, self.last_iterations, f"osqp {r.message}")

    def cold(self) -> None:
        """Forget the warm start (next solve starts from zero iterates)."""
        if self._prob is not None:
            self._prob.warm_start(x=np.zeros(self.n), y=np.zeros(self.n + self.k))


def _make_backend(name: str, n: int, k: int, settings: dict) -> _Backend:
    try:
        if name == "daqp":
            return _DaqpBackend(n, k, **settings)
        if name == "quadprog":
            return _QuadprogBackend(n, k, **settings)
        if name == "osqp":
            return _OsqpBackend(n, k, **settings)
        if name == "enum":
            return _EnumBackend(n, k, **settings)
        if name.startswith("qpsolvers:"):
            return _QpsolversBackend(n, k, name.split(":", 1)[1], **settings)
    except ConfigError as exc:
        if "is not installed" in str(exc) and not name.startswith("qpsolvers:"):
            raise SolverError(f"QP backend {name!r} cannot be imported: {exc}") from exc
        raise
    except ImportError as exc:
        raise SolverError(f"QP backend {name!r} cannot be imported: {exc}") from exc
    raise ConfigError(f"unknown QP backend {name!r}; choose from {available_backends()}")
