r"""Null-space bases of :math:`J^T` that stay continuous along a trajectory.

:func:`track_null_basis` / :class:`NullSpaceTracker` / :func:`null_basis_function`
give an orthonormal basis :math:`E` of :math:`\operatorname{null}(J^T)` closest to an
anchor basis (the previous sample, ``mode="track"``, or a fixed reference,
``mode="reference"``): :math:`E = M (M^T M)^{-1/2}`, :math:`M = P_N E_a` (see the
package docstring, :mod:`optctl.allocation`, for the derivation and the measured
behaviour of both modes); :func:`null_space_projector` is the basis-free projector
:math:`P_N = I - J (J^T J)^{-1} J^T`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.protocol import Status, StepInfo

__all__ = [
    "null_space_projector",
    "reference_null_basis",
    "track_null_basis",
    "NullSpaceTracker",
    "null_basis_function",
]


def _rank(sv: np.ndarray, tol: float = 1e-9) -> int:
    """Numerical rank from descending singular values: count of ``s_i > tol * s_1``."""
    if sv.size == 0 or not sv[0] > 0:
        return 0
    return int(np.count_nonzero(sv > tol * sv[0]))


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
