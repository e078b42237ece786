r"""Force allocation for redundantly actuated parallel manipulators.

A platform with :math:`n` actuators and :math:`k` task DOF (the HPM-2AR shaking
table of seed 002(b): :math:`n = 8`, :math:`k = 6`) obeys

.. math::

    M(q)\,\ddot q + C\,\dot q + G = J(q)^T f, \qquad
    \dot l = J(q)\,\dot q,

with :math:`J \in \mathbb{R}^{n\times k}` the actuator (leg) Jacobian and
:math:`f \in \mathbb{R}^n` the actuator forces.  Any wrench :math:`F = J^T f`
is produced by a :math:`(n-k)`-dimensional family of force vectors (seed 002,
section III, restated in ``shared/docs/seed-equations.md`` 002(b)):

.. math::

    f = (J^T)^{+} F + \bigl[I - (J^T)^{+} J^T\bigr]\lambda
      = (J^T)^{+} F + E\,\xi, \qquad
    E = \operatorname{null}(J^T) \in \mathbb{R}^{n\times(n-k)},\quad
    F_r = E^T f .

:math:`F_r` is the *internal* (redundant-DOF) force: it squeezes the platform
without moving it.  This module provides

* :func:`track_null_basis` / :class:`NullSpaceTracker` / :func:`null_basis_function`:
  an orthonormal basis :math:`E` of :math:`\operatorname{null}(J^T)` that is
  *continuous* along a trajectory.  An SVD basis of a repeated (zero) singular
  value is arbitrary up to an orthogonal transform and can flip and rotate
  between samples, which would wreck an integral loop on :math:`E^T f`.  Given an
  anchor basis :math:`E_a` (the previous sample, or a fixed reference),

  .. math::

      E = \underset{E^T E = I,\; J^T E = 0}{\arg\min}\ \lVert E - E_a \rVert_F
        = M\,(M^T M)^{-1/2}, \qquad M = P_N E_a,\quad
        P_N = I - J (J^T J)^{-1} J^T,

  the polar (Löwdin) factor of the projected anchor.  Tracking the previous sample
  is, as the period goes to zero, parallel transport of the basis
  (:math:`E^T \dot E = 0`): continuous with :math:`\lVert E_k - E_{k-1}\rVert =
  O(\Delta t)` but not necessarily periodic along a periodic motion (holonomy).
  Projecting a *fixed* reference instead (``mode="reference"``) is a pure function
  of :math:`J` (periodic), valid while :math:`\sigma_{\min}(N^T E_{\rm ref})` stays
  away from zero.  Measured on the HPM-2AR-like layout of ``optctl.bench.alloc``:
  a 1 s closed loop (±0.2 m in x/y, ±0.08 rad roll/yaw) rotates the tracked basis
  by 5.6e-4 per loop (linear growth), while the reference alignment stays above
  0.98 over the whole ±0.28 m / ±0.18 m / ±0.1 rad workspace -- so for an integral
  loop on :math:`E^T f` (seed 002(b)) prefer ``mode="reference"`` with the
  home-pose basis; use ``"track"`` when the null space turns far from any fixed
  reference.
* :func:`pinv_allocation` / :func:`analytic_allocation_function`: the closed-form
  (weighted) minimum-norm allocation

  .. math::

      f = \lambda + W_2^{-1} J\,(J^T W_2^{-1} J)^{-1} (F - J^T \lambda),
      \qquad W_2 = W^T W,

  which for :math:`W = I` is exactly :math:`(J^T)^+ F + [I - (J^T)^+ J^T]\lambda`.
* :class:`QPAllocator`: the bounded allocation

  .. math::

      \min_f\ \tfrac12 \lVert W (f - f_{\rm ref})\rVert^2
              + \rho\, \lVert E^T f - F_{r,\rm ref}\rVert^2
      \quad\text{s.t.}\quad J^T f = F,\quad
      \underline f \le f \le \overline f,\quad
      \lvert f - f_{\rm prev}\rvert \le \Delta f_{\max},

  built once (fixed sparsity) and updated each step, solved by a selectable
  backend (``"daqp"`` native, the default -- fastest measured here, see
  ``optctl bench alloc``; ``"quadprog"`` native; ``"osqp"`` native with one
  ``osqp.OSQP`` set up once, updated and warm-started; ``"qpsolvers:<name>"`` for
  any solver installed for qpsolvers).  When :math:`E` is not given the penalty
  uses the basis-free projector, :math:`\lVert E^T f\rVert^2 = f^T P_N f`.
  An infeasible demand (or any solver failure) returns the bounded saturated
  least-squares allocation

  .. math::

      \min_{\underline f \le f \le \overline f}\ \tfrac12 \lVert S (J^T f - F)\rVert^2
      + \tfrac{\varepsilon}{2}\bigl(\lVert W(f - f_{\rm ref})\rVert^2
      + 2\rho\,\lVert E^T f - F_{r,\rm ref}\rVert^2\bigr)

  solved by a bounded-iteration primal active-set method (:func:`box_qp`) with
  ``Status.FALLBACK``; solver failures are data, never exceptions.  A failed
  actuator (:meth:`QPAllocator.set_failed` or the ``healthy`` mask) has its bounds
  set to zero; the remaining :math:`n-1` columns of :math:`J^T` must keep rank
  :math:`k` for the wrench to stay reachable (reported as ``controllable``).
* :func:`null_space_qp` / :func:`null_space_qp_function`: the same QP solved
  exactly by closed-form enumeration in the null space (numpy backend ``"enum"``;
  a code-generable ``casadi.Function`` for laws).
* :func:`force_bounds`: actuator force limits from supply/return pressure and
  piston areas (single-rod and symmetric cylinders).

All forces are in N, moments in N·m, pressures in Pa, areas in m².

Examples
--------
The shaking-table use (seed 002(b)): bounds from supply pressure, a basis for the
internal-force loop, and the bounded allocator with a rate limit and a failure::

    f_min, f_max = force_bounds(28e6, 0.0, np.full(8, 0.0013))      # ±36.4 kN
    trk = NullSpaceTracker.from_jacobian(J_home, mode="reference")
    E_state = trk.initial_state()
    alloc = QPAllocator(8, f_min, f_max, rho=0.1, df_max_N=4e3)     # backend "daqp"
    ...
    E, E_state, info = trk.step(E_state, J)            # continuous 8x2 basis
    res = alloc.solve(J, F, E=E, f_prev_N=f_prev)      # AllocationResult
    f_prev = res.f_N                                   # res.status: Status.OK / FALLBACK
    alloc.set_failed(5)                                # actuator 6 lost: f_6 = 0

Inside a ``casadi.Function`` law use :func:`null_basis_function` (keeps
:math:`E_{k-1}` in the law state), :func:`analytic_allocation_function` and, for the
bounded QP, :func:`null_space_qp_function`: because only :math:`m = n - k = 2`
directions are free, the QP is solved exactly by enumerating its 137 candidate
points in closed form (no iterations, fixed cost, compiles to C through
``optctl.codegen``), with a direction-preserving fallback (:math:`J^T f = \alpha F`,
largest reachable :math:`\alpha`) when the demand is infeasible.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError, SolverError
from optctl.protocol import Status, StepInfo

__all__ = [
    "force_bounds",
    "null_space_projector",
    "reference_null_basis",
    "track_null_basis",
    "NullSpaceTracker",
    "null_basis_function",
    "pinv_allocation",
    "analytic_allocation_function",
    "internal_force",
    "box_qp",
    "null_space_qp",
    "null_space_qp_function",
    "AllocationResult",
    "QPAllocator",
    "available_backends",
    "DEFAULT_BACKEND",
]

#: Default QP backend, chosen by measurement (``optctl bench alloc --tight``: 8x6,
#: 2000 changing, saturating wrenches along a trajectory, seed 0, 2 shared cores):
#: backend call alone, median -- daqp 10 us, quadprog 27 us, osqp native 50 us,
#: qpsolvers:daqp 20 us, qpsolvers:quadprog 37 us, qpsolvers:osqp 650 us, enum
#: (numpy) 100 us; the closed-form pinv 8 us; :func:`null_space_qp_function` compiled
#: to C 36 us. :meth:`QPAllocator.solve` adds ~45 us of numpy bookkeeping (plus the
#: 8x6 SVD rank test of every call, 43 us measured with the 2 cores busy).
DEFAULT_BACKEND = "daqp"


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


# ------------------------------------------------------------------ null-space basis
def _rank(sv: np.ndarray, tol: float = 1e-9) -> int:
    """Numerical rank from descending singular values: count of ``s_i > tol * s_1``."""
    if sv.size == 0 or not sv[0] > 0:
        return 0
    return int(np.count_nonzero(sv > tol * sv[0]))


#: Scale applied before the one-sum finiteness test of :meth:`QPAllocator.solve`:
#: a finite input up to 1.8e308 times this stays finite when summed (no overflow),
#: while NaN and inf still propagate.
_SUM_SCALE = 2.0**-64


def _check_J(J: np.ndarray) -> np.ndarray:
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] <= J.shape[1]:
        raise ConfigError(f"J must be n x k with n > k (redundant actuation), got shape {J.shape}")
    return J


def null_space_projector(J: np.ndarray) -> np.ndarray:
    r"""Orthogonal projector onto :math:`\operatorname{null}(J^T)`.

    .. math:: P_N = I - J\,(J^T J)^{-1} J^T = I - (J^T)^+ J^T = E E^T

    for any orthonormal basis :math:`E` of the null space (so a penalty
    :math:`\lVert E^T f\rVert^2 = f^T P_N f` needs no basis at all).
    """
    J = _check_J(J)
    Q, _ = np.linalg.qr(J)
    return np.eye(J.shape[0]) - Q @ Q.T


def _canonical_signs(E: np.ndarray) -> np.ndarray:
    """Flip columns so that each column's largest-magnitude entry is positive."""
    idx = np.argmax(np.abs(E), axis=0)
    s = np.sign(E[idx, np.arange(E.shape[1])])
    s[s == 0] = 1.0
    return E * s


def track_null_basis(
    E_anchor: np.ndarray, J: np.ndarray, rank_tol: float = 1e-9
) -> tuple[np.ndarray, float, bool]:
    r"""Closest orthonormal basis of :math:`\operatorname{null}(J^T)` to an anchor.

    .. math::

        E = N\,\operatorname{polar}(N^T E_a) = M (M^T M)^{-1/2},\quad M = N N^T E_a,

    with :math:`N` any orthonormal null-space basis (from the full SVD of :math:`J`).
    The pure step map ``(E_prev, J) -> E`` of :class:`NullSpaceTracker`.

    Parameters
    ----------
    E_anchor : numpy.ndarray
        ``n x m`` orthonormal anchor (previous basis or fixed reference), ``m = n - k``.
    J : numpy.ndarray
        ``n x k`` actuator Jacobian.
    rank_tol : float
        ``J`` is rank-deficient when :math:`\sigma_k/\sigma_1 <` ``rank_tol``.

    Returns
    -------
    E : numpy.ndarray
        ``n x m`` basis, :math:`E^T E = I`, :math:`J^T E = 0`.
    alignment : float
        :math:`\sigma_{\min}(N^T E_a) \in [0, 1]`: cosine of the largest principal
        angle between anchor and new null space (1 = unchanged; near 0 the closest
        basis is ill-defined and continuity is lost).
    full_rank : bool
        ``False`` if ``J`` is rank-deficient (the null space is larger than ``m``;
        ``E`` is then one ``m``-dimensional subspace of it).
    """
    J = _check_J(J)
    n, k = J.shape
    E_anchor = np.asarray(E_anchor, dtype=float)
    if E_anchor.shape != (n, n - k):
        raise ConfigError(f"anchor basis must be {n}x{n - k}, got {E_anchor.shape}")
    U, s, _ = np.linalg.svd(J, full_matrices=True)
    N = U[:, k:]
    C = N.T @ E_anchor
    A, sig, Bt = np.linalg.svd(C)
    E = N @ (A @ Bt)
    full_rank = bool(s[-1] > rank_tol * max(s[0], 1e-300))
    return E, float(sig.min()), full_rank


def reference_null_basis(J_ref: np.ndarray, patterns: np.ndarray | None = None) -> np.ndarray:
    r"""A reproducible null-space basis at a reference pose.

    With ``patterns`` (``n x m``, e.g. the "vertical squeeze" and "horizontal
    squeeze" force patterns of a shaking table), the closest orthonormal null-space
    basis to the (column-normalised, then orthonormalised) patterns; otherwise the
    SVD basis with each column's largest entry made positive.
    """
    J_ref = _check_J(J_ref)
    n, k = J_ref.shape
    if patterns is None:
        U, _, _ = np.linalg.svd(J_ref, full_matrices=True)
        return _canonical_signs(U[:, k:])
    Pm = np.asarray(patterns, dtype=float).reshape(n, n - k)
    Uq, _, Vt = np.linalg.svd(Pm, full_matrices=False)
    E, alignment, full_rank = track_null_basis(Uq @ Vt, J_ref)
    if alignment < 1e-6 or not full_rank:
        raise ConfigError(
            "reference_null_basis: the patterns do not span the null space of J_ref^T "
            f"(alignment {alignment:.2e}, full rank {full_rank})"
        )
    return E


class NullSpaceTracker:
    r"""Trajectory-continuous null-space basis with explicit state.

    ``state`` is the previous basis :math:`E_{k-1}` (``n x m``);
    :meth:`step` ``(E_prev, J) -> (E, E, info)`` follows the step protocol (returns
    the output and the new state, which are the same matrix, and never mutates its
    inputs).  The first sample projects :attr:`E_ref` (:meth:`initial_state`).

    Parameters
    ----------
    E_ref : numpy.ndarray
        ``n x m`` orthonormal reference basis (see :func:`reference_null_basis`).
    mode : {"track", "reference"}
        ``"track"``: anchor = previous basis (parallel transport; continuous, O(dt)
        steps). ``"reference"``: anchor = ``E_ref`` every sample (a pure function of
        ``J``; periodic along periodic motions).
    min_alignment : float
        Below this :math:`\sigma_{\min}(N^T E_a)` the step reports ``Status.FALLBACK``
        (basis re-anchored, continuity not guaranteed).

    Notes
    -----
    ``info.status``: ``OK``; ``FALLBACK`` (poor alignment); ``E_SOLVER`` (``J``
    rank-deficient: the previous basis is held); ``E_NONFINITE`` (non-finite ``J``:
    held). ``info.diag = [alignment]``.
    """

    diag_names = ("alignment",)

    def __init__(self, E_ref: np.ndarray, mode: str = "track", min_alignment: float = 0.5) -> None:
        E_ref = np.asarray(E_ref, dtype=float)
        if E_ref.ndim != 2 or E_ref.shape[0] <= E_ref.shape[1]:
            raise ConfigError(f"E_ref must be n x m with n > m, got {E_ref.shape}")
        if not np.allclose(E_ref.T @ E_ref, np.eye(E_ref.shape[1]), atol=1e-9):
            raise ConfigError("E_ref must have orthonormal columns (use reference_null_basis)")
        if mode not in ("track", "reference"):
            raise ConfigError(f"mode must be 'track' or 'reference', got {mode!r}")
        self.E_ref = E_ref.copy()
        self.mode = mode
        self.min_alignment = float(min_alignment)
        self.n, self.m = E_ref.shape

    @classmethod
    def from_jacobian(
        cls, J_ref: np.ndarray, patterns: np.ndarray | None = None, **kw
    ) -> "NullSpaceTracker":
        """Tracker whose reference basis is :func:`reference_null_basis` at ``J_ref``."""
        return cls(reference_null_basis(J_ref, patterns), **kw)

    def initial_state(self) -> np.ndarray:
        """The anchor of the first sample: a copy of :attr:`E_ref`."""
        return self.E_ref.copy()

    def step(self, E_prev: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray, StepInfo]:
        """One sample: ``(E, new_state, info)``."""
        E_prev = np.asarray(E_prev, dtype=float)
        J = np.asarray(J, dtype=float)
        if not np.all(np.isfinite(J)):
            return E_prev.copy(), E_prev.copy(), StepInfo(int(Status.E_NONFINITE), np.array([0.0]))
        anchor = E_prev if self.mode == "track" else self.E_ref
        E, alignment, full_rank = track_null_basis(anchor, J)
        if not full_rank:
            return E_prev.copy(), E_prev.copy(), StepInfo(int(Status.E_SOLVER), np.array([alignment]))
        st = Status.OK if alignment >= self.min_alignment else Status.FALLBACK
        return E, E.copy(), StepInfo(int(st), np.array([alignment]))


def _inv_sqrt_spd(S: ca.SX, m: int, iters: int = 12) -> ca.SX:
    """Symbolic inverse square root of a small SPD matrix with eigenvalues in (0, 1]."""
    if m == 1:
        return 1.0 / ca.sqrt(S)
    if m == 2:
        # sqrt(S) = (S + s I)/t, s = sqrt(det S), t = sqrt(tr S + 2 s)  (exact for 2x2 SPD)
        s = ca.sqrt(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])
        t = ca.sqrt(S[0, 0] + S[1, 1] + 2 * s)
        R = (S + s * ca.SX.eye(2)) / t
        det = R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0]
        return ca.vertcat(ca.horzcat(R[1, 1], -R[0, 1]), ca.horzcat(-R[1, 0], R[0, 0])) / det
    # coupled Newton-Schulz: Y -> S^{1/2}, Z -> S^{-1/2}; converges for eig(S) in (0, 2)
    Y, Z, I = S, ca.SX.eye(m), ca.SX.eye(m)
    for _ in range(iters):
        T = 0.5 * (3 * I - Z @ Y)
        Y, Z = Y @ T, T @ Z
    return Z


def null_basis_function(n: int, k: int, name: str = "null_basis_track") -> ca.Function:
    r"""The basis step as a ``casadi.Function`` ``(E_anchor, J) -> (E, alignment2)``.

    .. math::

        M = E_a - J (J^T J)^{-1} J^T E_a,\qquad E = M (M^T M)^{-1/2},
        \qquad \text{alignment2} = \det(M^T M) = \prod_i \sigma_i(N^T E_a)^2 .

    For use inside a ``CasadiLaw`` step (the internal-force PI loop of seed 002(b)
    keeps :math:`E_{k-1}` in its state).  The inverse square root is exact in closed
    form for :math:`m = n-k \le 2`; for :math:`m \ge 3` it is 12 coupled
    Newton–Schulz iterations (accurate while the null space turns by much less
    than 90° per sample).  Agrees with :func:`track_null_basis` to rounding.
    """
    if not (n > k >= 1):
        raise ConfigError(f"null_basis_function: need n > k >= 1, got n={n}, k={k}")
    m = n - k
    Ea = ca.SX.sym("E_anchor", n, m)
    J = ca.SX.sym("J", n, k)
    M = Ea - J @ ca.solve(J.T @ J, J.T @ Ea)
    S = M.T @ M
    E = M @ _inv_sqrt_spd(S, m)
    return ca.Function(name, [Ea, J], [E, ca.det(S)], ["E_anchor", "J"], ["E", "alignment2"])


# -------------------------------------------------------------------- analytic
def _weights_matrix(weights: np.ndarray | None, n: int) -> np.ndarray:
    if weights is None:
        return np.eye(n)
    W = np.asarray(weights, dtype=float)
    if W.ndim == 1:
        W = np.diag(W)
    if W.shape != (n, n) or not np.all(np.isfinite(W)):
        raise ConfigError(f"weights must be a length-{n} vector or {n}x{n} matrix")
    if np.linalg.matrix_rank(W) < n:
        raise ConfigError("weights W must be non-singular (W^T W positive definite)")
    return W


def pinv_allocation(
    J: np.ndarray,
    F: np.ndarray,
    lam: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    r"""Closed-form allocation (seed 002(b) particular + internal force).

    .. math::

        f = \lambda + W_2^{-1} J (J^T W_2^{-1} J)^{-1} (F - J^T \lambda),
        \qquad W_2 = W^T W,

    the minimiser of :math:`\lVert W (f - \lambda)\rVert^2` subject to
    :math:`J^T f = F`.  With :math:`W = I`:
    :math:`f = (J^T)^+ F + [I - (J^T)^+ J^T]\lambda`; with :math:`\lambda = 0` the
    minimum-norm force.  No bounds (see :class:`QPAllocator`).

    Parameters
    ----------
    J : numpy.ndarray
        ``n x k`` actuator Jacobian (full column rank).
    F : numpy.ndarray
        ``k`` task wrench [N, N·m].
    lam : numpy.ndarray, optional
        ``n`` preferred force / internal-force seed :math:`\lambda` [N] (default 0).
    weights : numpy.ndarray, optional
        ``W``: length-``n`` diagonal or ``n x n`` non-singular matrix (default ``I``).
    """
    J = _check_J(J)
    n = J.shape[0]
    F = np.asarray(F, dtype=float).reshape(J.shape[1])
    lam = np.zeros(n) if lam is None else np.asarray(lam, dtype=float).reshape(n)
    r = F - J.T @ lam
    if weights is None:
        return lam + J @ np.linalg.solve(J.T @ J, r)
    W = _weights_matrix(weights, n)
    W2inv_J = np.linalg.solve(W.T @ W, J)
    return lam + W2inv_J @ np.linalg.solve(J.T @ W2inv_J, r)


def analytic_allocation_function(n: int, k: int, name: str = "pinv_allocation") -> ca.Function:
    r""":func:`pinv_allocation` as ``casadi.Function`` ``(J, F, lam, w) -> f``.

    ``w`` is the length-``n`` diagonal of ``W`` (``ones`` = the plain
    pseudo-inverse); :math:`f = \lambda + W_2^{-1} J (J^T W_2^{-1} J)^{-1}(F - J^T\lambda)`.
    """
    J = ca.SX.sym("J", n, k)
    F = ca.SX.sym("F", k)
    lam = ca.SX.sym("lam", n)
    w = ca.SX.sym("w", n)
    WJ = ca.diag(1.0 / (w * w)) @ J
    f = lam + WJ @ ca.solve(J.T @ WJ, F - J.T @ lam)
    return ca.Function(name, [J, F, lam, w], [f], ["J", "F", "lam", "w"], ["f"])


def internal_force(E: np.ndarray, f: np.ndarray) -> np.ndarray:
    r"""Internal (redundant-DOF) force :math:`F_r = E^T f` [N]."""
    return np.asarray(E, dtype=float).T @ np.asarray(f, dtype=float)


# ------------------------------------------------------------------ box QP (fallback)
def box_qp(
    H: np.ndarray,
    g: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    x0: np.ndarray | None = None,
    max_iter: int | None = None,
) -> tuple[np.ndarray, int, bool]:
    r"""Exact primal active-set solver for a strictly convex box-constrained QP.

    .. math:: \min_x\ \tfrac12 x^T H x + g^T x \quad \text{s.t.}\ lb \le x \le ub

    Starts from ``clip(x0)`` (feasible), keeps a working set of variables fixed at a
    bound, solves the free subsystem exactly, steps to the first blocking bound, and
    releases the fixed variable with the most negative multiplier.  Each iteration
    is one small dense solve; at most ``max_iter`` (default ``4 n + 10``)
    iterations, so the time is bounded and the iterate is always feasible.

    Returns
    -------
    x : numpy.ndarray
        Feasible solution (optimal if ``converged``).
    iterations : int
    converged : bool
    """
    H = np.asarray(H, dtype=float)
    g = np.asarray(g, dtype=float)
    n = g.size
    lb = np.asarray(lb, dtype=float)
    ub = np.asarray(ub, dtype=float)
    max_iter = 4 * n + 10 if max_iter is None else max_iter
    x = np.clip(np.zeros(n) if x0 is None else np.asarray(x0, dtype=float), lb, ub)
    fixed_eq = lb >= ub
    # start with variables at a bound where the gradient pushes outward
    grad = H @ x + g
    at_lb = (x <= lb) & ((grad > 0) | fixed_eq)
    at_ub = (x >= ub) & ((grad < 0) | fixed_eq) & ~at_lb
    W_set = at_lb | at_ub
    for it in range(1, max_iter + 1):
        free = ~W_set
        # Newton step on free variables with fixed ones held
        xs = x.copy()
        if np.any(free):
            Hff = H[np.ix_(free, free)]
            rhs = -(g[free] + H[np.ix_(free, W_set)] @ x[W_set])
            try:
                xs[free] = np.linalg.solve(Hff, rhs)
            except np.linalg.LinAlgError:
                return x, it, False
        p = xs - x
        # ratio test on free variables
        alpha, block = 1.0, -1
        for i in np.flatnonzero(free):
            if p[i] < -1e-15 and xs[i] < lb[i]:
                a = (lb[i] - x[i]) / p[i]
                if a < alpha:
                    alpha, block = a, i
            elif p[i] > 1e-15 and xs[i] > ub[i]:
                a = (ub[i] - x[i]) / p[i]
                if a < alpha:
                    alpha, block = a, i
        x = np.clip(x + max(alpha, 0.0) * p, lb, ub)
        if block >= 0:
            W_set[block] = True
            x[block] = lb[block] if p[block] < 0 else ub[block]
            continue
        # full step: check multipliers of the working set
        grad = H @ x + g
        # at lb the multiplier is grad (>= 0 needed), at ub it is -grad
        mult = np.where(x <= lb, grad, -grad)
        mult[~W_set | fixed_eq] = np.inf
        j = int(np.argmin(mult))
        if mult[j] >= -1e-12 * (1.0 + np.abs(grad).max()):
            return x, it, True
        W_set[j] = False
    return x, max_iter, False


# ------------------------------------------------- exact null-space enumeration QP
_SUBSETS: dict[tuple[int, int], list[np.ndarray]] = {}


def _subsets(rows: int, m: int) -> list[np.ndarray]:
    """Index arrays of all row subsets of size 0..m (cached per shape)."""
    key = (rows, m)
    if key not in _SUBSETS:
        from itertools import combinations

        out = []
        for s in range(m + 1):
            idx = list(combinations(range(rows), s))
            out.append(np.array(idx, dtype=np.intp).reshape(len(idx), s))
        _SUBSETS[key] = out
    return _SUBSETS[key]


def null_space_qp(
    P: np.ndarray,
    q: np.ndarray,
    J: np.ndarray,
    b: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    E: np.ndarray | None = None,
    tol: float = 1e-9,
) -> tuple[np.ndarray | None, int]:
    r"""Exact allocation QP by enumeration in the :math:`(n-k)`-dimensional null space.

    .. math::

        \min_x \tfrac12 x^T P x + q^T x \ \text{s.t.}\ J^T x = b,\ lb \le x \le ub
        \quad\Longleftrightarrow\quad
        \min_\xi \tfrac12 \xi^T H \xi + g^T \xi \ \text{s.t.}\ A\xi \le c,

    with :math:`x = x_p + E\xi`, :math:`x_p = J (J^T J)^{-1} b`, :math:`H = E^T P E`,
    :math:`g = E^T (P x_p + q)`, :math:`A = [E; -E]`, :math:`c = [ub - x_p; x_p - lb]`.
    For :math:`m = n - k` small (2 for the 8-cylinder table) the optimum is the
    unconstrained minimiser, or the minimiser on the intersection of at most
    :math:`m` constraint hyperplanes; all :math:`\sum_{s\le m}\binom{2n}{s}`
    candidates (137 for n = 8, m = 2) are computed in closed form and the feasible
    one of least cost is returned. Exact (no iteration, no tolerance but the
    feasibility test ``tol``), fixed cost, no dependency. ``P`` must be positive
    definite on the null space.

    Returns
    -------
    x : numpy.ndarray or None
        The minimiser, or ``None`` if no candidate is feasible (infeasible problem).
    n_candidates : int
        Candidates evaluated.
    """
    n, k = J.shape
    m = n - k
    xp = J @ np.linalg.solve(J.T @ J, b)
    if E is None:
        E = np.linalg.svd(J)[0][:, k:]
    H = E.T @ P @ E
    g = E.T @ (P @ xp + q)
    A = np.vstack([E, -E])
    c = np.concatenate([ub - xp, xp - lb])
    if m == 2:
        Hinv = np.array([[H[1, 1], -H[0, 1]], [-H[1, 0], H[0, 0]]]) / (H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0])
    else:
        Hinv = np.linalg.inv(H)
    xi0 = -Hinv @ g
    cands = [xi0[None, :]]
    subsets = _subsets(2 * n, m)
    if m > 1:  # minimisers on one hyperplane a^T xi = c_j
        AH = A @ Hinv
        den = np.einsum("ij,ij->i", AH, A)
        ok = den > 1e-12
        t = (A @ xi0 - c) / np.where(ok, den, 1.0)
        cands.append((xi0 - t[:, None] * AH)[ok])
    for s in range(2, m):  # intersections of s < m hyperplanes: batched KKT
        S = subsets[s]
        As = A[S]  # (N, s, m)
        N_ = S.shape[0]
        K = np.zeros((N_, m + s, m + s))
        K[:, :m, :m] = H
        K[:, :m, m:] = np.transpose(As, (0, 2, 1))
        K[:, m:, :m] = As
        rhs = np.concatenate([np.broadcast_to(-g, (N_, m)), c[S]], axis=1)
        good = np.abs(np.linalg.det(K)) > 1e-12
        K[~good] = np.eye(m + s)
        sol = np.linalg.solve(K, rhs[..., None])[..., 0]
        cands.append(sol[good, :m])
    S = subsets[m]  # vertices: m hyperplanes
    if m == 2:  # Cramer's rule, vectorised
        a1, a2 = A[S[:, 0]], A[S[:, 1]]
        c1, c2 = c[S[:, 0]], c[S[:, 1]]
        det = a1[:, 0] * a2[:, 1] - a1[:, 1] * a2[:, 0]
        good = np.abs(det) > 1e-12
        dd = np.where(good, det, 1.0)
        verts = np.column_stack([(c1 * a2[:, 1] - c2 * a1[:, 1]) / dd, (a1[:, 0] * c2 - a2[:, 0] * c1) / dd])
    elif m == 1:
        a1 = A[S[:, 0], 0]
        good = np.abs(a1) > 1e-12
        verts = (c[S[:, 0]] / np.where(good, a1, 1.0))[:, None]
    else:
        As = A[S].copy()
        good = np.abs(np.linalg.det(As)) > 1e-12
        As[~good] = np.eye(m)
        verts = np.linalg.solve(As, c[S][..., None])[..., 0]
    cands.append(verts[good])
    X = np.vstack(cands)
    feas = np.all(X @ A.T <= c + tol, axis=1)
    if not feas.any():
        return None, X.shape[0]
    obj = 0.5 * np.sum((X @ H) * X, axis=1) + X @ g
    obj[~feas] = np.inf
    return xp + E @ X[int(np.argmin(obj))], X.shape[0]


def _select_rows(S: np.ndarray, rows: int) -> list[ca.DM]:
    """Constant gather matrices G_p (N x rows): G_p @ A stacks row S[v, p] of A."""
    out = []
    for p_ in range(S.shape[1]):
        out.append(ca.DM(ca.Sparsity.triplet(S.shape[0], rows, list(range(S.shape[0])), list(S[:, p_])), 1.0))
    return out


def null_space_qp_function(n: int, k: int, name: str = "alloc_nullspace_qp") -> ca.Function:
    r"""The bounded allocation QP as one ``casadi.Function`` (exact, code-generable).

    ``(J, F, E, f_min, f_max, w, f_ref, rho) -> (f, status, alpha)``:

    .. math::

        \min_f \tfrac12 \lVert \operatorname{diag}(w)(f - f_{\rm ref})\rVert^2
        + \rho \lVert E^T f\rVert^2 \ \text{s.t.}\ J^T f = \alpha F,\
        f_{\min} \le f \le f_{\max},

    solved by the closed-form enumeration of :func:`null_space_qp` (interior point,
    one-hyperplane minimisers, vertices: 137 candidates for n = 8, k = 6), with
    :math:`\alpha = 1` and ``status = 0`` when feasible. Otherwise (``status = 4``,
    FALLBACK) it returns the *direction-preserving* saturation: the largest
    :math:`\alpha \in [0, 1)` for which :math:`\alpha F` is reachable (every vertex
    :math:`\xi_v(\alpha) = u_v - \alpha v_v` is feasible on an interval of
    :math:`\alpha` found in closed form) and the force at that vertex: the wrench
    direction is kept, its magnitude shrinks (``J^T f = alpha F``). If not even
    :math:`\alpha = 0` is reachable, ``alpha = 0`` and ``f`` is zero clipped into the
    bounds. ``E`` is any orthonormal ``n x m`` null-space basis (e.g. from
    :func:`null_basis_function` in the law state). The candidates are evaluated by
    mapped small functions (compact C); the fallback branch runs only when needed
    (short-circuit ``if_else``). Internally scaled by
    :math:`s = \max(|f_{\min}|, |f_{\max}|)`; feasibility tolerance :math:`10^{-9} s`.
    ``m = n - k`` must be 1 or 2. Ties between equal-cost candidates (duplicates of
    the same point) are averaged.
    """
    m = n - k
    if m not in (1, 2):
        raise ConfigError(f"null_space_qp_function: n - k must be 1 or 2, got {m}")
    R = 2 * n
    tol = 1e-9
    big = 1e300

    def inv_small(M):
        if m == 1:
            det = M[0, 0]
            dd = ca.if_else(ca.fabs(det) > 1e-12, det, 1.0)
            return ca.SX(1, 1) + 1.0 / dd, det
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        dd = ca.if_else(ca.fabs(det) > 1e-12, det, 1.0)
        return ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0])) / dd, det

    # --- shared symbols of the per-candidate functions
    A_ = ca.SX.sym("A", R, m)
    c_ = ca.SX.sym("c", R)
    c0_ = ca.SX.sym("c0", R)
    d_ = ca.SX.sym("d", R)
    H_ = ca.SX.sym("H", m, m)
    g_ = ca.SX.sym("g", m)

    # vertex: m hyperplanes a_p^T xi = c_p
    a_rows = [ca.SX.sym(f"a{p_}", m) for p_ in range(m)]
    cS, c0S, dS = ca.SX.sym("cS", m), ca.SX.sym("c0S", m), ca.SX.sym("dS", m)
    M = ca.horzcat(*a_rows).T
    Minv, det = inv_small(M)
    ok = ca.fabs(det) > 1e-12
    x = Minv @ cS
    feas = ca.logic_and(ok, ca.mmax(A_ @ x - c_) <= tol)
    obj = 0.5 * ca.dot(x, H_ @ x) + ca.dot(g_, x)
    u, v = Minv @ c0S, Minv @ dS
    r = A_ @ u - c0_  # constraint  r <= alpha * sv
    sv = A_ @ v - d_
    pos, neg = sv > 1e-12, sv < -1e-12
    ratio = r / (sv + (1 - pos - neg))  # sv where |sv| > eps, else r / 1 (unused)
    lo_a = ca.fmax(0.0, ca.mmax(ca.if_else(pos, ratio, -big)))
    hi_a = ca.fmin(1.0, ca.mmin(ca.if_else(neg, ratio, big)))
    bad = ca.mmax(ca.if_else(ca.logic_or(pos, neg), -big, r)) > tol
    valid = ca.logic_and(ca.logic_and(ok, ca.logic_not(bad)), lo_a <= hi_a + tol)
    vertex = ca.Function("vertex", [*a_rows, cS, A_, c_, H_, g_], [x, feas, obj])
    vertex_alpha = ca.Function(
        "vertex_alpha", [*a_rows, c0S, dS, A_, c0_, d_], [ca.if_else(valid, hi_a, -1.0), u - hi_a * v]
    )

    # one-hyperplane minimiser (m = 2 only; for m = 1 it is the vertex)
    a1, cj = ca.SX.sym("a", m), ca.SX.sym("cj")
    Hinv_, xi0_ = ca.SX.sym("Hinv", m, m), ca.SX.sym("xi0", m)
    Ha = Hinv_ @ a1
    den = ca.dot(a1, Ha)
    xe = xi0_ - Ha * (ca.dot(a1, xi0_) - cj) / ca.if_else(den > 1e-12, den, 1.0)
    fe = ca.logic_and(den > 1e-12, ca.mmax(A_ @ xe - c_) <= tol)
    edge = ca.Function("edge", [a1, cj, Hinv_, xi0_, A_, c_, H_, g_], [xe, fe, 0.5 * ca.dot(xe, H_ @ xe) + ca.dot(g_, xe)])

    # --- the graph (MX)
    J = ca.MX.sym("J", n, k)
    F = ca.MX.sym("F", k)
    E = ca.MX.sym("E", n, m)
    lo = ca.MX.sym("f_min", n)
    hi = ca.MX.sym("f_max", n)
    w = ca.MX.sym("w", n)
    fref = ca.MX.sym("f_ref", n)
    rho = ca.MX.sym("rho")
    ins = [J, F, E, lo, hi, w, fref, rho]
    s = ca.fmax(ca.fmax(ca.mmax(ca.fabs(lo)), ca.mmax(ca.fabs(hi))), 1.0)
    lb, ub, b, xref = lo / s, hi / s, F / s, fref / s
    w2 = w * w
    P = ca.diag(w2) + 2 * rho * (E @ E.T)
    q = -(w2 * xref)
    xp = J @ ca.solve(J.T @ J, b)
    H = E.T @ P @ E
    g = E.T @ (P @ xp + q)
    A = ca.vertcat(E, -E)
    c0 = ca.vertcat(ub, -lb)
    d = ca.vertcat(xp, -xp)
    c = c0 - d
    Hinv = ca.inv(H) if m == 2 else 1.0 / H
    xi0 = -(Hinv @ g)
    f0 = ca.mmax(A @ xi0 - c) <= tol
    o0 = 0.5 * ca.dot(xi0, H @ xi0) + ca.dot(g, xi0)

    S = _subsets(R, m)[m]
    Nv = S.shape[0]
    G = _select_rows(S, R)
    AS = [(Gp @ A).T for Gp in G]
    xv, fv, ov = vertex.map(Nv)(*AS, ca.horzcat(*[Gp @ c for Gp in G]).T, A, c, H, g)
    hv, xav = vertex_alpha.map(Nv)(
        *AS, ca.horzcat(*[Gp @ c0 for Gp in G]).T, ca.horzcat(*[Gp @ d for Gp in G]).T, A, c0, d
    )
    X, Fz, O = [xi0, xv], [f0, fv], [o0, ov]
    if m == 2:
        xe_, fe_, oe_ = edge.map(R)(A.T, c.T, Hinv, xi0, A, c, H, g)
        X.append(xe_)
        Fz.append(fe_)
        O.append(oe_)
    X, Fz, O = ca.horzcat(*X), ca.horzcat(*Fz), ca.horzcat(*O)
    masked = O + (1 - Fz) * big
    mn = ca.mmin(masked)
    found = mn < 0.5 * big
    onehot = masked <= mn
    xi = (X @ onehot.T) / ca.fmax(ca.sum2(onehot), 1)
    f_ok = s * (xp + E @ xi)
    best = ca.mmax(hv)
    oh = hv >= best
    xia = (xav @ oh.T) / ca.fmax(ca.sum2(oh), 1)
    alpha = ca.fmax(best, 0.0)
    f_fb = ca.if_else(best >= 0, s * (alpha * xp + E @ xia), ca.fmin(ca.fmax(ca.MX.zeros(n), lo), hi))
    out_fb = ca.vertcat(f_fb, alpha)
    out_ok = ca.vertcat(f_ok, 1.0)
    out = ca.if_else(found, out_ok, out_fb, True)  # short-circuit: the fallback runs only if needed
    f, alpha_out = out[:n], out[n]
    status = ca.if_else(found, float(Status.OK), float(Status.FALLBACK))
    return ca.Function(
        name, ins, [f, status, alpha_out],
        ["J", "F", "E", "f_min", "f_max", "w", "f_ref", "rho"], ["f", "status", "alpha"],
    )


# ------------------------------------------------------------------ QP allocator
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
        test, :math:`\sigma_k > 10^{-9}\sigma_1`, every call).  A singular or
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


class _Backend:
    name = "?"

    def solve(self, d: _QPData) -> _BackendOut:  # pragma: no cover - interface
        raise NotImplementedError


class _DaqpBackend(_Backend):
    """DAQP dual active-set, called directly (equalities via ``sense = 5``)."""

    name = "daqp"

    def __init__(self, n: int, k: int, warm_start: bool = True, **settings) -> None:
        import daqp  # noqa: F401

        self._daqp = daqp
        self.n, self.k = n, k
        self.warm_start = warm_start
        self.settings = {"primal_tol": 1e-9, "iter_limit": 200}
        self.settings.update(settings)
        self._sense = np.zeros(n + k, dtype=np.int32)
        self._bu = np.zeros(n + k)
        self._bl = np.zeros(n + k)

    def solve(self, d: _QPData) -> _BackendOut:
        n, k = self.n, self.k
        fixed = d.lb >= d.ub
        warm = False
        sense = self._sense
        sense[:] = 0
        if self.warm_start and d.active_prev is not None:
            act = d.active_prev
            # never hint more active bounds than free directions (DAQP would
            # report an over-determined initial working set)
            if int(np.count_nonzero(act)) + int(fixed.sum()) <= n - k:
                sense[:n][act > 0] = 1  # ACTIVE, upper
                sense[:n][act < 0] = 3  # ACTIVE | LOWER
                warm = bool(np.any(act))
        sense[:n][fixed] = 5  # ACTIVE | IMMUTABLE: equality
        sense[n:] = 5
        self._bu[:n], self._bu[n:] = d.ub, d.b
        self._bl[:n], self._bl[n:] = d.lb, d.b
        try:
            x, _, flag, info = self._daqp.solve(d.P, d.q, d.A, self._bu, self._bl, sense, **self.settings)
            it = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
            if warm and flag not in (1, 2):  # a bad hint must not cost a fallback: retry cold
                sense[:n][~fixed] = 0
                x, _, flag, info = self._daqp.solve(d.P, d.q, d.A, self._bu, self._bl, sense, **self.settings)
                it += int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        except Exception as exc:  # noqa: BLE001 - a solver failure is data
            return _BackendOut(None, False, 0, f"daqp raised {exc!r}")
        return _BackendOut(np.asarray(x, dtype=float), flag in (1, 2), it, f"daqp exitflag {flag}")


class _QuadprogBackend(_Backend):
    """quadprog (Goldfarb–Idnani dual active set), called directly."""

    name = "quadprog"

    def __init__(self, n: int, k: int) -> None:
        import quadprog

        self._qp = quadprog
        self.n, self.k = n, k

    def solve(self, d: _QPData) -> _BackendOut:
        n = self.n
        fixed = d.lb >= d.ub
        In = np.eye(n)
        free = ~fixed
        C = np.hstack([d.A.T, In[:, fixed], In[:, free], -In[:, free]])
        b = np.concatenate([d.b, d.lb[fixed], d.lb[free], -d.ub[free]])
        meq = d.A.shape[0] + int(fixed.sum())
        try:
            x, _, _, iters, _, _ = self._qp.solve_qp(d.P, -d.q, C, b, meq)
        except ValueError as exc:  # "constraints are inconsistent, no solution"
            return _BackendOut(None, False, 0, f"quadprog: {exc}")
        except Exception as exc:  # noqa: BLE001
            return _BackendOut(None, False, 0, f"quadprog raised {exc!r}")
        return _BackendOut(np.asarray(x, dtype=float), True, int(iters[0]), "quadprog ok")


class _OsqpBackend(_Backend):
    """Native OSQP: one ``osqp.OSQP`` set up with the dense pattern, then updated.

    ``A = [J^T; I]`` (``6 + n`` rows) and the upper triangle of ``P`` are stored with
    every entry structurally non-zero (explicit zeros kept), so the sparsity never
    changes and each step is ``update(q, l, u, Px, Ax)`` + ``solve`` from the
    previous primal/dual iterate (OSQP warm start).
    """

    name = "osqp"

    def __init__(self, n: int, k: int, warm_start: bool = True, **settings) -> None:
        import osqp
        import scipy.sparse as sp

        self._osqp = osqp
        self._sp = sp
        self.n, self.k = n, k
        self.settings = dict(
            verbose=False,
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
        self._prob = None
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._inacc = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        self.last_iterations = 0

    def _csc_P(self, P: np.ndarray):
        n = self.n
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        return self._sp.csc_matrix((P[self._Pr, self._Pc], self._Pr, indptr), shape=(n, n))

    def _Ax(self, A: np.ndarray) -> np.ndarray:
        return np.column_stack([A.T, np.ones(self.n)]).ravel()

    def _csc_A(self, A: np.ndarray):
        n, k = self.n, self.k
        rows = np.tile(np.concatenate([np.arange(k), [0]]), n).reshape(n, k + 1)
        rows[:, k] = k + np.arange(n)
        indptr = np.arange(0, (k + 1) * n + 1, k + 1)
        return self._sp.csc_matrix((self._Ax(A), rows.ravel(), indptr), shape=(k + n, n))

    def solve(self, d: _QPData) -> _BackendOut:
        l = np.concatenate([d.b, d.lb])
        u = np.concatenate([d.b, d.ub])
        try:
            if self._prob is None:
                self._prob = self._osqp.OSQP()
                self._prob.setup(self._csc_P(d.P), d.q, self._csc_A(d.A), l, u, **self.settings)
            else:
                self._prob.update(q=d.q, l=l, u=u, Px=d.P[self._Pr, self._Pc], Ax=self._Ax(d.A))
            res = self._prob.solve(raise_error=False)
        except Exception as exc:  # noqa: BLE001
            self._prob = None  # set up again next time
            return _BackendOut(None, False, 0, f"osqp raised {exc!r}")
        st = int(res.info.status_val)
        self.last_iterations = int(res.info.iter)
        ok = st in (self._solved, self._inacc) and res.x is not None
        return _BackendOut(np.asarray(res.x, dtype=float) if ok else None, ok, int(res.info.iter), f"osqp {res.info.status}")

    def cold(self) -> None:
        """Forget the warm start (next solve starts from zero iterates)."""
        if self._prob is not None:
            self._prob.warm_start(x=np.zeros(self.n), y=np.zeros(self.n + self.k))


class _QpsolversBackend(_Backend):
    """Any solver installed for ``qpsolvers`` (``solve_problem`` per call)."""

    def __init__(self, n: int, k: int, solver: str, **settings) -> None:
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise ConfigError(
                f"qpsolvers backend {solver!r} is not installed; available: {qpsolvers.available_solvers}"
            )
        import scipy.sparse as sp

        self._qps = qpsolvers
        self._csc = sp.csc_matrix if solver in qpsolvers.sparse_solvers else None
        self.solver = solver
        self.name = f"qpsolvers:{solver}"
        # qpsolvers' defaults are loose for first-order solvers; the allocator
        # checks J^T f = F to eq_tol, so ask for an accurate (polished) answer
        self.settings = dict(self._DEFAULTS.get(solver, {}))
        self.settings.update(settings)

    _DEFAULTS = {
        "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 4000},
        "proxqp": {"eps_abs": 1e-10},
    }

    def solve(self, d: _QPData) -> _BackendOut:
        P, A = (d.P, d.A) if self._csc is None else (self._csc(d.P), self._csc(d.A))
        prob = self._qps.Problem(P, d.q, None, None, A, d.b, d.lb, d.ub)
        try:
            sol = self._qps.solve_problem(prob, solver=self.solver, initvals=d.x0, **self.settings)
        except Exception as exc:  # noqa: BLE001
            return _BackendOut(None, False, 0, f"{self.name} raised {exc!r}")
        ok = bool(sol.found) and sol.x is not None
        return _BackendOut(np.asarray(sol.x, dtype=float) if ok else None, ok, 0, f"{self.name} found={sol.found}")


class _EnumBackend(_Backend):
    """:func:`null_space_qp`: exact closed-form enumeration, numpy only."""

    name = "enum"

    def __init__(self, n: int, k: int, tol: float = 1e-9) -> None:
        self.n, self.k, self.tol = n, k, tol

    def solve(self, d: _QPData) -> _BackendOut:
        try:
            x, nc = null_space_qp(d.P, d.q, d.A.T, d.b, d.lb, d.ub, tol=self.tol)
        except np.linalg.LinAlgError as exc:
            return _BackendOut(None, False, 0, f"enum: {exc}")
        if x is None:
            return _BackendOut(None, False, nc, "enum: no feasible candidate (infeasible)")
        return _BackendOut(x, True, nc, "enum ok")


def available_backends() -> list[str]:
    """Backend names :class:`QPAllocator` accepts on this installation."""
    out = ["enum"]
    for mod, name in (("daqp", "daqp"), ("quadprog", "quadprog"), ("osqp", "osqp")):
        try:
            __import__(mod)
            out.append(name)
        except ImportError:
            pass
    try:
        import qpsolvers

        out += [f"qpsolvers:{s}" for s in qpsolvers.available_solvers]
    except ImportError:
        pass
    return out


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
    except ImportError as exc:
        raise SolverError(f"QP backend {name!r} cannot be imported: {exc}") from exc
    raise ConfigError(f"unknown QP backend {name!r}; choose from {available_backends()}")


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
