r"""Cross-coupled (synchronising) linear MPC: the MPC counterpart of seed 000.

Pi, Wang & Gu, *Synchronous cascade control of the 6-DOF hydraulic platform*
(JCSUT 2011, seed 000) ask for equal *relative* progress of the legs,
:math:`q_1/q_{1d} = \dots = q_n/q_{nd}`; the first-order expansion gives the
synchronisation error between each leg and its two cyclic neighbours
(``shared/docs/seed-equations.md`` section 000 **[R]**):

.. math::

    \varepsilon = T e, \qquad e = q - q_d, \qquad
    T = \mathcal L\,\mathrm{diag}(a), \quad a_i = 1/q_{id},

with :math:`\mathcal L` the Laplacian of the n-cycle (``T[i,i] = 2 a_i``,
``T[i,i±1] = -a_{i±1}``; :func:`optctl.laws.synchronous.sync_matrices`). The
analytic law feeds :math:`\beta T^\top \int\varepsilon` into a sliding surface; the MPC
counterpart prices :math:`\varepsilon` directly in the stage cost,

.. math::

    \ell_k = \tfrac12 (x_k-\bar x_k)^\top Q (x_k-\bar x_k)
           + \tfrac12 \varepsilon_k^\top W \varepsilon_k
           + \tfrac12 (u_k-\bar u_k)^\top R (u_k-\bar u_k),
    \qquad \varepsilon_k = T_k\,C (x_k - \bar x_k),

i.e. :math:`Q_k = Q + C^\top T_k^\top W T_k C` (the target satisfies
:math:`C\bar x_k = r_k`, so :math:`C(x_k - \bar x_k) = e_k`). With ``T_update =
"reference"`` the :math:`a_i` follow the previewed desired lengths along the horizon
(``Px`` values change every step: one KKT refactorisation per step); with
``"nominal"`` ``T`` is fixed at the nominal lengths ``q0`` (constant QP matrices; the
:math:`a_i` vary by ``stroke/q0`` ≈ 3 % on the seed-001 reference).

The reference ``r`` is in the units of the model positions (e.g. piston displacement
or length change); desired leg *lengths* are ``q_d = r + q0``.
"""

from __future__ import annotations

import numpy as np

from optctl.exceptions import ConfigError
from optctl.laws.synchronous import sync_matrices
from optctl.mpc.linear import LinearMPC

__all__ = ["CrossCoupledMPC"]


class CrossCoupledMPC(LinearMPC):
    r"""Linear MPC with the seed-000 synchronisation error in the stage cost.

    Parameters
    ----------
    A, B, **kwargs
        As :class:`optctl.mpc.linear.LinearMPC`; ``C`` (the leg-position selector,
        n x nx) is required.
    W_sync : float or array_like
        Weight on :math:`\varepsilon` (scalar or n x n) [per unit of eps squared].
    q0_m : float or array_like
        Leg length at ``r = 0`` [m] (so ``q_d = r + q0``); seed-000 platform neutral
        lengths.
    T_update : {"reference", "nominal"}
        Recompute :math:`T_k` from the previewed reference, or keep it at ``q0``.
    """

    def __init__(self, A, B, *, W_sync, q0_m, T_update: str = "reference", name: str = "mpc-crosscoupled",
                 **kwargs) -> None:
        if kwargs.get("C") is None:
            raise ConfigError(f"{name}: the leg-position selector C is required")
        if T_update not in ("reference", "nominal"):
            raise ConfigError(f"{name}: T_update must be 'reference' or 'nominal', got {T_update!r}")
        C = np.atleast_2d(np.asarray(kwargs["C"], float))
        n = C.shape[0]
        self.n_legs = n
        self.W = np.asarray(W_sync, float) * np.eye(n) if np.ndim(W_sync) == 0 else np.asarray(W_sync, float)
        self.q0 = np.broadcast_to(np.asarray(q0_m, float), (n,)).copy()
        if np.any(self.q0 <= 0):
            raise ConfigError(f"{name}: q0_m must be positive leg lengths")
        self.T_update = T_update
        self._C = C
        T0 = self.T_matrix(np.zeros(n))
        S0 = C.T @ T0.T @ self.W @ T0 @ C  # sync weight at the nominal lengths
        if kwargs.get("P") is None:  # terminal weight: DARE with the synchronising stage cost
            import scipy.linalg as sla

            Qn = np.asarray(kwargs["Q"], float) + S0
            try:
                kwargs["P"] = sla.solve_discrete_are(np.asarray(A, float), np.asarray(B, float), Qn,
                                                     np.asarray(kwargs["R"], float)) - S0
            except (np.linalg.LinAlgError, ValueError):
                kwargs["P"] = np.asarray(kwargs["Q"], float)
        super().__init__(A, B, name=name, **kwargs)
        self._Q_nominal = self.Qx + S0
        self._P_nominal = self.Pn + S0
        if T_update == "nominal":
            self.qp.set_weights(self._scaled_Q(self._Q_nominal), self._sR(), self._sQ(self._P_nominal))

    def T_matrix(self, r: np.ndarray) -> np.ndarray:
        """Synchronisation matrix ``T = L diag(1/q_d)`` at reference ``r`` [1/m]."""
        qd = np.asarray(r, float) + self.q0
        z = np.zeros_like(qd)
        return sync_matrices(qd, z, z)[0]

    def sync_error(self, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        r""":math:`\varepsilon = T (q - q_d)` for positions ``q`` and reference ``r`` (model units)."""
        return self.T_matrix(r) @ (np.asarray(q, float) - np.asarray(r, float))

    def _Q_pattern(self) -> np.ndarray:
        C = self._C
        return (self.Qx != 0) | ((np.abs(C.T) @ np.ones((self.n_legs, self.n_legs)) @ np.abs(C)) != 0)

    def _stage_Q(self, refs: np.ndarray):
        if self.T_update == "nominal":
            return None
        C, W = self._C, self.W
        Qk = np.empty((self.N, self.Qx.shape[0], self.Qx.shape[0]))
        for k in range(self.N):
            T = self.T_matrix(refs[k])
            Qk[k] = self.Qx + C.T @ (T.T @ W @ T) @ C
        T = self.T_matrix(refs[self.N])
        return Qk, self.Pn + C.T @ (T.T @ W @ T) @ C
