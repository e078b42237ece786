r"""The bounded, internal-force-aware QP allocator and the actuator force bounds.

:class:`QPAllocator` solves, once per control step,

.. math::

    \min_f\ \tfrac12 \lVert W (f - f_{\rm ref})\rVert^2
            + \rho\, \lVert E^T f - F_{r,\rm ref}\rVert^2
    \quad\text{s.t.}\quad J^T f = F,\quad
    \underline f \le f \le \overline f,\quad
    \lvert f - f_{\rm prev}\rvert \le \Delta f_{\max},

through a backend of :mod:`optctl.allocation.backends` and falls back to the saturated
least-squares allocation (:func:`~optctl.allocation.closed_form.box_qp`) on any
failure; :func:`force_bounds` gives the box from supply/return pressure and piston
areas. The package docstring (:mod:`optctl.allocation`) has the full derivation.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from optctl.allocation.backends import _make_backend, _QPData
from optctl.allocation.closed_form import _weights_matrix, box_qp
from optctl.allocation.nullspace import _rank
from optctl.exceptions import ConfigError
from optctl.protocol import Status

__all__ = ["force_bounds", "AllocationResult", "QPAllocator", "DEFAULT_BACKEND"]

#: Default QP backend, chosen by measurement (``optctl bench alloc --tight``: 8x6,
#: 2000 changing, saturating wrenches along a trajectory, seed 0, 2 shared cores):
#: backend call alone, median -- daqp 10 us, quadprog 27 us, osqp native 50 us,
#: qpsolvers:daqp 20 us, qpsolvers:quadprog 37 us, qpsolvers:osqp 650 us, enum
#: (numpy) 100 us; the closed-form pinv 8 us; :func:`null_space_qp_function` compiled
#: to C 36 us. :meth:`QPAllocator.solve` adds ~45 us of numpy bookkeeping (plus the
#: 8x6 SVD rank test of every call, 43 us measured with the 2 cores busy).
DEFAULT_BACKEND = "daqp"

#: Scale applied before the one-sum finiteness test of :meth:`QPAllocator.solve`:
#: a finite input up to 1.8e308 times this stays finite when summed (no overflow),
#: while NaN and inf still propagate.
_SUM_SCALE = 2.0**-64


# --------------------------------------------------------------------------- bounds
def force_bounds(
    p_supply_Pa: float | np.ndarray,
    p_return_Pa: float | np.ndarray,
    A1_m2: float | np.ndarray,
    A2_m2: float | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    r"""Static force limits of a valve-controlled cylinder.

    With chamber pressures limited to :math:`p_r \le p_{1,2} \le p_s` and the force
    :math:`f = p_1 A_1 - p_2 A_2` (positive = extension),

    .. math::

        \overline f = p_s A_1 - p_r A_2, \qquad \underline f = p_r A_1 - p_s A_2 .

    A symmetric cylinder (:math:`A_1 = A_2 = A`, ``A2_m2=None``) gives
    :math:`\pm (p_s - p_r) A`; seed 002(b): 28 MPa x 0.0013 m² = ±36.4 kN.

    Parameters
    ----------
    p_supply_Pa, p_return_Pa : float or array_like
        Supply and return (tank) pressure [Pa]; broadcast per actuator.
    A1_m2 : float or array_like
        Piston-side (cap) area [m²].
    A2_m2 : float or array_like, optional
        Rod-side (annulus) area [m²]; ``None`` for a symmetric cylinder (= ``A1_m2``).

    Returns
    -------
    f_min_N, f_max_N : numpy.ndarray
        Lower and upper force bound [N] (1-D, broadcast shape).
    """
    ps = np.asarray(p_supply_Pa, dtype=float)
    pr = np.asarray(p_return_Pa, dtype=float)
    A1 = np.asarray(A1_m2, dtype=float)
    A2 = A1 if A2_m2 is None else np.asarray(A2_m2, dtype=float)
    if np.any(~np.isfinite(ps)) or np.any(~np.isfinite(pr)) or np.any(ps <= pr):
        raise ConfigError(f"force_bounds: need finite p_supply_Pa > p_return_Pa, got {ps}, {pr}")
    if np.any(~(A1 > 0)) or np.any(~(A2 > 0)):
        raise ConfigError(f"force_bounds: areas must be > 0 [m^2], got A1={A1}, A2={A2}")
    f_max = np.atleast_1d(ps * A1 - pr * A2).astype(float)  # [N]
    f_min = np.atleast_1d(pr * A1 - ps * A2).astype(float)  # [N]
    return f_min, f_max


@dataclass(slots=True)
class AllocationResult:
    """Outcome of one :meth:`QPAllocator.solve` (data, never an exception).

    Attributes
    ----------
    f_N : numpy.ndarray
        Actuator forces [N]; always finite and within the bounds, except when
        ``status`` is negative (then a hold value: ``f_prev`` clipped, or zeros).
    status : int
        ``Status.OK`` (QP solved), ``Status.FALLBACK`` (infeasible demand, solver
        failure or lost controllability: saturated least squares),
        ``Status.E_NONFINITE`` (non-finite input: hold).
    backend : str
        Backend that produced ``f_N`` (``"box_qp"`` for the fallback).
    iterations : int
        Solver iterations (QP backend, or fallback active-set iterations).
    residual_N : float
        :math:`\\lVert J^T f - F\\rVert_\\infty` [N, N·m].
    internal_N : numpy.ndarray
        :math:`E^T f` [N] if ``E`` was given, else empty.
    active : numpy.ndarray
        Per actuator: -1 at lower bound, +1 at upper bound, 0 free (tol 1e-9 scale).
    controllable : bool
        ``J^T`` restricted to the healthy actuators has full rank ``k`` (SVD rank
        test, :math:`\\sigma_k > 10^{-9}\\sigma_1`, every call).  A singular or
        rank-deficient ``J`` is allocated by the fallback (``Status.FALLBACK``).
    solve_time_s : float
        Wall time of the backend call(s) [s].
    message : str
        Backend status text for diagnostics.
    """

    f_N: np.ndarray
    status: int
    backend: str
    iterations: int
    residual_N: float
    internal_N: np.ndarray
    active: np.ndarray
    controllable: bool
    solve_time_s: float
    message: str = ""


class QPAllocator:
    r"""Bounded, internal-force-aware force allocation, built once, updated per step.

    .. math::

        \min_f\ \tfrac12 \lVert W (f - f_{\rm ref})\rVert^2
                + \rho\,\lVert E^T f - F_{r,\rm ref}\rVert^2
        \ \text{s.t.}\ J^T f = F,\ \
        \max(\underline f, f_{\rm prev} - \Delta f) \le f \le
        \min(\overline f, f_{\rm prev} + \Delta f)

    (the rate box is clipped into the force box, so it can never make the problem
    infeasible by itself; a failed actuator has ``lb = ub = 0`` regardless of the
    rate limit).  Internally the QP is solved in ``x = f / scale`` with ``scale =
    max |bound|`` for conditioning.

    Parameters
    ----------
    n, k : int
        Number of actuators and task DOF (8, 6 for the shaking table).
    f_min_N, f_max_N : float or array_like
        Force bounds [N] (see :func:`force_bounds`); broadcast to ``n``.
    weights : array_like, optional
        ``W`` (length-``n`` diagonal or ``n x n``), default ``I``.
    rho : float
        Internal-force penalty (dimensionless, relative to ``W``); default 0.
    df_max_N : float or array_like, optional
        Rate limit per step [N] (applies when ``f_prev`` is passed).
    backend : str
        ``"daqp"`` (default), ``"quadprog"``, ``"osqp"``, ``"enum"`` (exact
        closed-form enumeration, :func:`null_space_qp`) or ``"qpsolvers:<name>"``.
    wrench_weights : array_like, optional
        ``S`` diagonal (length ``k``) of the fallback least-squares residual,
        default ones (N and N·m weighted equally).
    fallback_reg : float
        :math:`\varepsilon` of the fallback (makes its minimiser unique), default 1e-6.
    eq_tol : float
        A backend solution with scaled :math:`\lVert J^T x - b\rVert_\infty` above
        this (or out of the box by more) is rejected and the fallback used.
    backend_settings : dict, optional
        Passed to the backend (e.g. OSQP ``eps_abs``, DAQP ``iter_limit``).

    Notes
    -----
    :meth:`solve` never raises on numerical trouble: it returns an
    :class:`AllocationResult` with a status.  A singular or rank-deficient ``J``
    (any ``rho``) gives ``Status.FALLBACK`` with ``controllable = False``; a finite
    demand the box cannot reach (up to ``F = 1e308``) gives ``Status.FALLBACK`` (the
    saturated least-squares force); only a non-finite input gives
    ``Status.E_NONFINITE`` (hold).  Mutable *configuration* (failed
    actuators, bounds) is set by :meth:`set_failed` / :meth:`set_bounds`; the
    per-step memory (``f_prev``) is passed in explicitly.  The only hidden state
    is the OSQP workspace (warm start) and DAQP's warm-start active set hint.
    """

    def __init__(
        self,
        n: int,
        f_min_N: float | np.ndarray,
        f_max_N: float | np.ndarray,
        *,
        k: int = 6,
        weights: np.ndarray | None = None,
        rho: float = 0.0,
        df_max_N: float | np.ndarray | None = None,
        backend: str = DEFAULT_BACKEND,
        wrench_weights: np.ndarray | None = None,
        fallback_reg: float = 1e-6,
        eq_tol: float = 1e-7,
        backend_settings: dict | None = None,
    ) -> None:
        if not (int(n) > int(k) >= 1):
            raise ConfigError(f"QPAllocator: need n > k >= 1, got n={n}, k={k}")
        self.n, self.k = int(n), int(k)
        self.W = _weights_matrix(weights, self.n)
        self._W2 = self.W.T @ self.W
        if not (np.isfinite(rho) and rho >= 0):
            raise ConfigError(f"rho must be finite and >= 0, got {rho}")
        self.rho = float(rho)
        self._W2_rho = self._W2 + 2 * self.rho * np.eye(self.n)
        self.df_max_N = None if df_max_N is None else np.broadcast_to(np.asarray(df_max_N, float), (self.n,)).copy()
        if self.df_max_N is not None and np.any(~(self.df_max_N >= 0)):
            raise ConfigError("df_max_N must be >= 0")
        self.S = np.ones(self.k) if wrench_weights is None else np.asarray(wrench_weights, float).reshape(self.k)
        if np.any(~(self.S > 0)):
            raise ConfigError("wrench_weights must be > 0")
        self.fallback_reg = float(fallback_reg)
        self.eq_tol = float(eq_tol)
        self.healthy = np.ones(self.n, dtype=bool)
        self.set_bounds(f_min_N, f_max_N)
        self.backend_name = backend
        self._backend = _make_backend(backend, self.n, self.k, dict(backend_settings or {}))
        self._active_prev: np.ndarray | None = None
        self._empty = np.zeros(0)
        self._no_active = np.zeros(self.n, np.int8)
        self._no_active.flags.writeable = False
        self._empty.flags.writeable = False

    # --------------------------------------------------------------- configuration
    def set_bounds(self, f_min_N: float | np.ndarray, f_max_N: float | np.ndarray) -> None:
        """Replace the force bounds [N] (e.g. after a supply-pressure change)."""
        lo = np.broadcast_to(np.asarray(f_min_N, float), (self.n,)).copy()
        hi = np.broadcast_to(np.asarray(f_max_N, float), (self.n,)).copy()
        if np.any(~np.isfinite(lo)) or np.any(~np.isfinite(hi)) or np.any(lo > hi):
            raise ConfigError(f"bounds must be finite with f_min <= f_max, got {lo}, {hi}")
        self.f_min_N, self.f_max_N = lo, hi
        self.scale_N = float(max(np.abs(lo).max(), np.abs(hi).max(), 1.0))

    def set_failed(self, i: int, failed: bool = True) -> None:
        """Mark actuator ``i`` failed (force 0) or, with ``failed=False``, healthy again."""
        if not 0 <= int(i) < self.n:
            raise ConfigError(f"actuator index {i} out of range 0..{self.n - 1}")
        self.healthy[int(i)] = not failed
        self._active_prev = None

    def controllable(self, J: np.ndarray, healthy: np.ndarray | None = None, tol: float = 1e-9) -> bool:
        """``J^T`` restricted to the healthy actuators has rank ``k``."""
        h = self.healthy if healthy is None else np.asarray(healthy, bool)
        Jh = np.asarray(J, float)[h]
        if Jh.shape[0] < self.k or not np.isfinite(Jh).all():
            return False
        try:
            s = np.linalg.svd(Jh, compute_uv=False)
        except np.linalg.LinAlgError:
            return False
        return _rank(s, tol) == self.k

    # ---------------------------------------------------------------- the problem
    def box(self, f_prev_N: np.ndarray | None = None, healthy: np.ndarray | None = None):
        """Effective bounds [N] after rate limit and failures: ``(lb, ub)``."""
        if self.df_max_N is not None and f_prev_N is not None:
            fp = np.asarray(f_prev_N, float).reshape(self.n)
            lo, hi = self.f_min_N, self.f_max_N
            lb = np.minimum(np.maximum(fp - self.df_max_N, lo), hi)
            ub = np.minimum(np.maximum(fp + self.df_max_N, lo), hi)
        else:
            lb, ub = self.f_min_N.copy(), self.f_max_N.copy()
        h = self.healthy if healthy is None else np.asarray(healthy, bool).reshape(self.n)
        if not h.all():
            lb[~h] = 0.0
            ub[~h] = 0.0
        return lb, ub

    @staticmethod
    def _svd(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Thin SVD ``(U, s)`` of ``J``; a (rare) LAPACK non-convergence gives ``s = 0``."""
        try:
            U, sv, _ = np.linalg.svd(J, full_matrices=False)
        except np.linalg.LinAlgError:
            return np.zeros_like(J), np.zeros(J.shape[1])
        return U, sv

    def _objective(self, J, E, f_ref, Fr_ref, svd=None):
        """Scaled P, q of 1/2||W(x - x_ref)||^2 + rho||E^T x - Fr_ref/s||^2."""
        s = self.scale_N
        if f_ref is None:
            q = np.zeros(self.n)
        else:
            q = self._W2 @ (np.asarray(f_ref, float).reshape(self.n) / (-s))
        if self.rho > 0:
            if E is None:
                if Fr_ref is not None:
                    raise ConfigError("Fr_ref needs the basis E")
                # 2 rho P_N with P_N = I - U_r U_r^T (basis-free ||E^T x||^2), U_r the
                # left singular vectors of the numerical rank r of J: the projector onto
                # null(J^T) also for a singular / rank-deficient J (never raises)
                U, sv = self._svd(J) if svd is None else svd
                Ur = U[:, : _rank(sv)]
                P = self._W2_rho - (2 * self.rho) * (Ur @ Ur.T)
            else:
                E = np.asarray(E, float).reshape(self.n, -1)
                P = self._W2 + (2 * self.rho) * (E @ E.T)
                if Fr_ref is not None:
                    q -= (2 * self.rho / s) * (E @ np.asarray(Fr_ref, float).reshape(E.shape[1]))
            P = 0.5 * (P + P.T)
        else:
            P = self._W2
        return P, q

    def build(
        self,
        J: np.ndarray,
        F: np.ndarray,
        *,
        E: np.ndarray | None = None,
        f_ref_N: np.ndarray | None = None,
        Fr_ref_N: np.ndarray | None = None,
        f_prev_N: np.ndarray | None = None,
        healthy: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """The QP in physical units: ``P, q, A, b, lb, ub`` (``f`` in N), for reuse
        by other solvers (e.g. an MPC stacking allocation into its own QP)."""
        J = np.asarray(J, float)
        P, q = self._objective(J, E, f_ref_N, Fr_ref_N)
        s = self.scale_N
        lb, ub = self.box(f_prev_N, healthy)
        return {"P": P / s**2, "q": q / s, "A": J.T.copy(), "b": np.asarray(F, float).reshape(self.k), "lb": lb, "ub": ub}

    # ---------------------------------------------------------------------- solve
    def solve(
        self,
        J: np.ndarray,
        F: np.ndarray,
        *,
        E: np.ndarray | None = None,
        f_ref_N: np.ndarray | None = None,
        Fr_ref_N: np.ndarray | None = None,
        f_prev_N: np.ndarray | None = None,
        healthy: np.ndarray | None = None,
    ) -> AllocationResult:
        """Allocate wrench ``F`` [N, N·m] at Jacobian ``J`` (``n x k``).

        Parameters
        ----------
        J : numpy.ndarray
            ``n x k`` actuator Jacobian at the current pose.
        F : numpy.ndarray
            Demanded wrench (``k``).
        E : numpy.ndarray, optional
            ``n x m`` null-space basis (from :class:`NullSpaceTracker`); default:
            the basis-free projector :math:`P_N`.
        f_ref_N : numpy.ndarray, optional
            Preferred forces (default 0 = minimum norm).
        Fr_ref_N : numpy.ndarray, optional
            Desired internal force :math:`F_{r,\\rm ref}` (needs ``E``; default 0).
        f_prev_N : numpy.ndarray, optional
            Previous forces, for the rate limit and as the warm start.
        healthy : numpy.ndarray of bool, optional
            Per-call actuator mask (overrides :meth:`set_failed` for this call).

        Returns
        -------
        AllocationResult
        """
        t0 = time.perf_counter()
        n, k, s = self.n, self.k, self.scale_N
        h = self.healthy if healthy is None else np.asarray(healthy, bool).reshape(n)
        J = np.asarray(J, float)
        F = np.asarray(F, float).reshape(-1)
        if J.shape != (n, k) or F.shape != (k,):
            raise ConfigError(f"solve: J must be {n}x{k} and F length {k}, got {J.shape}, {F.shape}")
        # one sum per input: NaN/inf propagate, so this is a cheap finiteness test; the
        # entries are scaled first so that a large *finite* input cannot overflow the sum
        total = float((J * _SUM_SCALE).sum()) + float((F * _SUM_SCALE).sum())
        for a in (E, f_ref_N, Fr_ref_N, f_prev_N):
            if a is not None:
                total += float((np.asarray(a, float) * _SUM_SCALE).sum())
        if not math.isfinite(total):
            lb, ub = self.box(None, h)
            ok_prev = f_prev_N is not None and np.isfinite(f_prev_N).all()
            hold = np.clip(f_prev_N, lb, ub) if ok_prev else np.zeros(n)
            return self._result(hold, Status.E_NONFINITE, "hold", 0, J, F, None, h, t0, "non-finite input", None, False, False)
        # rank of J: a singular / rank-deficient Jacobian cannot reach every wrench;
        # it is reported (controllable = False) and allocated by the fallback
        svd = self._svd(J)
        ctrl = _rank(svd[1]) == k and (h.all() or self.controllable(J, h))
        P, q = self._objective(J, E, f_ref_N, Fr_ref_N, svd)
        lb_N, ub_N = self.box(f_prev_N, h)
        lb, ub = lb_N / s, ub_N / s
        b = F / s
        # |J^T x|_j <= sum_i |J_ij| max(|lb_i|, |ub_i|): a demand beyond this bound (plus
        # the acceptance slack) is infeasible for every backend, so none is asked
        Jabs = np.abs(J)
        reach = Jabs.T @ (np.maximum(np.abs(lb), np.abs(ub)) + self.eq_tol) + self.eq_tol
        reachable = bool(np.all(np.abs(b) <= reach))
        x0 = None if f_prev_N is None else np.minimum(np.maximum(np.asarray(f_prev_N, float) / s, lb), ub)
        msg = ""
        if ctrl and reachable:
            out = self._backend.solve(_QPData(P, q, J.T, b, lb, ub, x0, self._active_prev))
            msg = out.message
            x = out.x
            if out.ok and x is not None and math.isfinite(float(x.sum())):
                eq_err = float(np.abs(J.T @ x - b).max())
                box_err = max(float((lb - x).max()), float((x - ub).max()), 0.0)
                if eq_err <= self.eq_tol and box_err <= self.eq_tol:
                    np.maximum(x, lb, out=x)
                    np.minimum(x, ub, out=x)
                    act = self._active(x, lb, ub)
                    self._active_prev = act
                    return self._result(x * s, Status.OK, self._backend.name, out.iterations, J, F, E, h, t0, msg, act)
                msg += f"; rejected (eq {eq_err:.1e}, box {box_err:.1e})"
        elif not ctrl:
            msg = "J (healthy actuators) does not span the task space (rank < k)"
        else:
            msg = "demand beyond the reachable wrench bound (infeasible)"
        # ---- fallback: saturated least squares within the box (bounded iterations).
        # A demand far beyond reach (|b| > 1e12 (1 + max reach)) is shrunk along its
        # direction first, so no product in the solve can overflow: that far out the
        # minimiser is set by the direction of b (the linear term of the residual),
        # the quadratic term of J^T x being <= 1e-12 of it.
        cap = 1e12 * (1.0 + float(reach.max()))
        bmax = float(np.abs(b).max())
        bf = b * (cap / bmax) if bmax > cap else b
        JS = J * self.S**2
        H = JS @ J.T + self.fallback_reg * P
        g = -(JS @ bf) + self.fallback_reg * q
        x, it, conv = box_qp(H, g, lb, ub, x0)
        if not math.isfinite(float(x.sum())):  # cannot happen on finite data; never return NaN
            x = np.minimum(np.maximum(np.zeros(n) if x0 is None else x0, lb), ub)
            conv = False
        act = self._active(x, lb, ub)
        self._active_prev = None
        msg += f"; fallback box_qp {'converged' if conv else 'iteration limit'} in {it}"
        return self._result(x * s, Status.FALLBACK, "box_qp", it, J, F, E, h, t0, msg, act, ctrl)

    @staticmethod
    def _active(x, lb, ub, tol=1e-9):
        a = (x >= ub - tol).astype(np.int8) - (x <= lb + tol).astype(np.int8)
        a[lb >= ub] = 0
        return a

    def _result(self, f, status, backend, it, J, F, E, h, t0, msg, act, ctrl=True, finite=True):
        res = float(np.abs(J.T @ f - F).max()) if finite else float("nan")
        return AllocationResult(
            f_N=f,
            status=int(status),
            backend=backend,
            iterations=int(it),
            residual_N=res,
            internal_N=self._empty if E is None else np.asarray(E, float).reshape(self.n, -1).T @ f,
            active=self._no_active if act is None else act,
            controllable=bool(ctrl) and finite,
            solve_time_s=time.perf_counter() - t0,
            message=msg,
        )
