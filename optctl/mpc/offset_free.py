r"""Offset-free linear MPC: a disturbance estimate enters the prediction model.

The prediction model is augmented with a constant (integrating) disturbance,

.. math::

    x_{k+1} = A x_k + B u_k + E \hat d, \qquad \hat d_{k+1} = \hat d_k,

and the steady-state target absorbs it,

.. math::

    \begin{bmatrix} I - A & -B \\ C & 0 \end{bmatrix}
    \begin{bmatrix} \bar x \\ \bar u \end{bmatrix} =
    \begin{bmatrix} E\hat d \\ r \end{bmatrix},

so that whenever the closed loop settles with a converged estimate the tracked
outputs equal the reference despite the disturbance (Muske & Badgwell, *Disturbance
modeling for offset-free linear model predictive control*, J. Process Control 12
(2002), Sec. 3; Pannocchia & Rawlings, AIChE J. 49 (2003), Thm. 1 — the number of
disturbances equals the number of tracked outputs and the augmented pair is
detectable).

Two sources of :math:`\hat d`:

``estimator="measured"`` (default)
    The estimate is an input, ``y = [x_hat, d_hat]``: e.g. the seed-001 nonlinear
    disturbance observer (Pi & Wang, Mechatronics 2010, eqs. 18-25;
    :func:`optctl.estimators.dob.build_dob_law`), whose estimate of the lumped load
    :math:`F_d` enters the masked model through ``E`` (``m v' = F - F_d``). This is
    the MPC counterpart of the cascade + DOB law.

``estimator="internal"``
    Without an external observer, the controller estimates :math:`\hat d` itself from
    the one-step prediction error (a disturbance observer on the augmented model with
    full-state measurement):

    .. math::

        \hat d_{k} = \hat d_{k-1} + \ell\, E^{+}\big(x_k - A x_{k-1} - B u_{k-1}
        - E \hat d_{k-1}\big), \qquad 0 < \ell \le 1,

    whose error obeys :math:`e_{d,k} = (1 - \ell)\, e_{d,k-1}` for a constant
    disturbance and an exact model (:math:`E^{+} E = I`). ``y = x_hat``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.mpc.linear import LinearMPC, QPCasadiLaw, _casadi_law
from optctl.protocol import StepInfo

__all__ = ["OffsetFreeMPC"]


class OffsetFreeMPC(LinearMPC):
    r"""Linear MPC with a disturbance estimate in the prediction and the target.

    Parameters
    ----------
    A, B, **kwargs
        As :class:`optctl.mpc.linear.LinearMPC`; ``E`` (nx x nd) is required.
    estimator : {"measured", "internal"}
        Where :math:`\hat d` comes from (module docstring).
    ell : float
        Gain of the internal estimator, ``0 < ell <= 1`` (per sample).
    """

    def __init__(self, A, B, *, estimator: str = "measured", ell: float = 0.2,
                 name: str = "mpc-offset-free", **kwargs) -> None:
        if kwargs.get("E") is None:
            raise ConfigError(f"{name}: the disturbance matrix E is required")
        if estimator not in ("measured", "internal"):
            raise ConfigError(f"{name}: estimator must be 'measured' or 'internal', got {estimator!r}")
        if not 0 < ell <= 1:
            raise ConfigError(f"{name}: ell must be in (0, 1], got {ell}")
        super().__init__(A, B, name=name, **kwargs)
        self.estimator = estimator
        self.ell = float(ell)
        nxm = self._nx_model
        E = self.E
        if np.linalg.matrix_rank(E) < E.shape[1]:
            raise ConfigError(f"{name}: E must have full column rank")
        self._Epinv = np.linalg.pinv(E)
        self._nbase = self.nx
        if estimator == "internal":
            # extra state: previous measured x (nx), d_hat (nd), "has previous" flag
            self._sl_x = slice(self._nbase, self._nbase + nxm)
            self._sl_d = slice(self._nbase + nxm, self._nbase + nxm + self.nd)
            self._i_has = self._nbase + nxm + self.nd
            self.nx = self._nbase + nxm + self.nd + 1
            self.ny = nxm
            self.diag_names = tuple(self.diag_names) + tuple(f"d_hat{i}" for i in range(self.nd))

    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        if self.estimator == "measured":
            return super().initial_state(y0)
        base = super().initial_state(None)
        s = np.zeros(self.nx)
        s[: self._nbase] = base
        return s

    def estimate(self, state: np.ndarray, x_meas: np.ndarray) -> np.ndarray:
        """Disturbance estimate :math:`\\hat d_k` of the internal estimator."""
        if state[self._i_has] < 0.5 or not np.all(np.isfinite(x_meas)):
            return state[self._sl_d].copy()
        x_prev = state[self._sl_x]
        u_prev = state[self._sl["u_prev"]]
        d_prev = state[self._sl_d]
        A, B, E = self._model(np.r_[x_prev, d_prev]) if self.linearise is not None else (self.A, self.B, self.E)
        innov = x_meas - (A @ x_prev + B @ u_prev + E @ d_prev + self.c)
        return d_prev + self.ell * (self._Epinv @ innov)

    def step(self, state, y, ref, params=None):
        if self.estimator == "measured":
            return super().step(state, y, ref, params)
        state = np.asarray(state, float)
        x_meas = np.asarray(y, float).reshape(-1)
        d_hat = self.estimate(state, x_meas)
        u, base_next, info = super().step(state[: self._nbase], np.r_[x_meas, d_hat], ref, params)
        new = np.empty(self.nx)
        new[: self._nbase] = base_next
        ok = np.all(np.isfinite(x_meas))
        new[self._sl_x] = x_meas if ok else state[self._sl_x]
        new[self._sl_d] = d_hat
        new[self._i_has] = 1.0 if ok else state[self._i_has]
        return u, new, StepInfo(info.status, np.r_[info.diag, d_hat])

    def casadi_law(self, solver: str = "qrqp", solver_options: dict | None = None,
                   viol_tol: float = 1e-5, name: str | None = None) -> QPCasadiLaw:
        r"""This MPC as one ``casadi.Function`` law (:func:`optctl.mpc.linear._casadi_law`).

        ``"measured"``: the linear MPC's law with ``y = [x_hat, d_hat]``.
        ``"internal"``: the estimator of :meth:`estimate` is composed in front of
        that law in the same graph (``y = x_hat``; state = the base law's state,
        previous measurement, :math:`\hat d`, "has previous" flag; ``diag`` gains
        :math:`\hat d`), for the main and the fallback function alike, so the
        generated C runs the estimator and the QP in one step.
        """
        if self.estimator == "measured":
            return _casadi_law(self, solver, solver_options, viol_tol, name)
        if self.linearise is not None:
            raise ConfigError(f"{self.name}: the CasADi law form needs a time-invariant model")
        saved = (self.estimator, self.nx, self.ny)
        try:  # the base law: this MPC with the estimate as a measurement
            self.estimator, self.nx, self.ny = "measured", self._nbase, self._nx_model + self.nd
            base = _casadi_law(self, solver, solver_options, viol_tol, name)
        finally:
            self.estimator, self.nx, self.ny = saved
        nxm, nb = self._nx_model, self._nbase
        X = ca.MX.sym("x", self.nx)
        Y = ca.MX.sym("y", nxm)
        R = ca.MX.sym("r", self.nr)
        Pp = ca.MX.sym("p", 0)
        x_prev, d_prev, has = X[self._sl_x], X[self._sl_d], X[self._i_has]
        u_prev = X[self._sl["u_prev"]]
        finite = 1
        for i in range(nxm):
            finite = finite * (ca.fabs(Y[i]) < ca.inf)
        innov = Y - (ca.mtimes(ca.DM(self.A), x_prev) + ca.mtimes(ca.DM(self.B), u_prev)
                     + ca.mtimes(ca.DM(self.E), d_prev) + ca.DM(self.c))
        d_hat = ca.if_else(finite * (has > 0.5), d_prev + self.ell * ca.mtimes(ca.DM(self._Epinv), innov), d_prev)

        def compose(fb: ca.Function, tag: str) -> ca.Function:
            u, xb, st, dg = fb(X[:nb], ca.vertcat(Y, d_hat), R, Pp)
            x_next = ca.vertcat(xb, ca.if_else(finite, Y, x_prev), d_hat, ca.if_else(finite, 1, has))
            return ca.Function(f"{base.function.name()}{tag}", [X, Y, R, Pp], [u, x_next, st, ca.vertcat(dg, d_hat)],
                               ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

        law = QPCasadiLaw(base.name, compose(base.function, ""), self.dt_s, self.initial_state(), np.zeros(0),
                          init=lambda y0: self.initial_state(y0), fallback_function=compose(base.fallback_function, "_fb"),
                          u_names=self.u_names, diag_names=self.diag_names)
        # the graph split at the QP (optctl.codegen.mpc_law), estimator composed likewise
        ya = ca.vertcat(Y, d_hat)
        law.qp_pre = ca.Function(f"{base.qp_pre.name()}_of", [X, Y, R, Pp], base.qp_pre(X[:nb], ya, R, Pp),
                                 ["x", "y", "r", "p"], base.qp_pre.name_out())
        z = ca.MX.sym("z_qp", base.qp_P.shape[0])
        lam = ca.MX.sym("lam_qp", base.qp_A.shape[0])
        u, xb, st, dg = base.qp_post(X[:nb], ya, R, Pp, z, lam)
        x_next = ca.vertcat(xb, ca.if_else(finite, Y, x_prev), d_hat, ca.if_else(finite, 1, has))
        law.qp_post = ca.Function(f"{base.qp_post.name()}_of", [X, Y, R, Pp, z, lam],
                                  [u, x_next, st, ca.vertcat(dg, d_hat)])
        law.qp_P, law.qp_A = base.qp_P, base.qp_A
        return law
