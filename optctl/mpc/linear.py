r"""Linear MPC on the masked outer-loop model (force inner loop closed).

With the seed-001 force inner loop closed (feedback linearisation, Pi & Wang,
Mechatronics 2010, inner-loop law ``u = (v - f)/g``, ``v = dFpd/dt - ki (Fp - Fpd)``
giving :math:`\dot e_F = -k_i e_F`), each actuator seen by the outer loop is a mass
driven by a first-order force lag with time constant :math:`1/k_i`:

.. math::

    \dot q = v,\qquad m\,\dot v = F - F_d,\qquad \dot F = k_i (F^\star - F),

with state :math:`[q, v, F]`, input the desired force :math:`F^\star` (``Fpd`` in
seed 001) and the lumped load :math:`F_d` (seed 001, ``A1 P1 - A2 P2 = m x'' + Fd``) as
a disturbance. ``masked_actuator_model`` stacks ``n`` such legs and discretises them
exactly (zero-order hold); a caller that couples the legs through the platform
Jacobian and mass matrix linearised at the current pose passes its own discrete
``(A, B)`` (or a ``casadi.Function`` returning them from the measurement).

:class:`LinearMPC` solves the sparse QP of :mod:`optctl.mpc.qp` every step, with the
steady-state target of Muske & Badgwell (J. Process Control 2002, eq. 13; also
Pannocchia & Rawlings, AIChE J. 2003, eq. 8):

.. math::

    \begin{bmatrix} I - A & -B \\ C & 0 \end{bmatrix}
    \begin{bmatrix} \bar x_k \\ \bar u_k \end{bmatrix} =
    \begin{bmatrix} E\,d + c \\ r_k \end{bmatrix},

so that with ``Q = C' Q_y C`` the stage cost is the tracking error
:math:`\|C x_k - r_k\|^2_{Q_y}` plus the input deviation from the input that holds the
reference against the (measured) disturbance ``d``. Without constraints and with the
terminal weight equal to the DARE solution (or a long horizon) the first move is the
discrete LQR law :math:`u_0 = \bar u_0 - K (x_0 - \bar x_0)` (Rawlings, Mayne & Diehl,
*Model Predictive Control*, 2nd ed., Sec. 1.3.6), checked in ``tests/test_mpc.py``.

Step protocol
-------------
``y = [x_hat (nx), d (nd)]`` (state estimate and, if ``E`` is given, the measured
disturbance); ``ref`` = one output reference ``r`` (held over the horizon) or, with
``preview=True``, the ``N + 1`` future samples ``[r_0, ..., r_N]`` flattened;
``u`` = the first planned input. The controller state carries the previous primal and
dual plan (shifted for the warm start), the previously applied input (rate
constraint), OSQP's step size ``rho``, a plan-valid flag, the consecutive-fallback
counter and a step counter. On infeasibility or solver failure the step applies the
previous feasible plan shifted by one sample with LQR ancillary feedback around it,
or, without a plan, the clipped LQR law on the steady-state target (both status
``FALLBACK``); it never raises (see :meth:`LinearMPC._fallback`).

One law, two executions: :class:`LinearMPC` solves with native OSQP (or a qpsolvers
backend) from Python; ``LinearMPC.casadi_law()`` returns the *same* QP, targets,
warm start and fallback as one ``casadi.Function`` solved by a CasADi ``conic`` plugin
(``qrqp``), i.e. an :class:`optctl.protocol.CasadiLaw` that ``.compiled()`` runs as
generated C and the code-generation backend can emit.
"""

from __future__ import annotations

from typing import Sequence

import casadi as ca
import numpy as np
import scipy.linalg as sla
from scipy.sparse import diags as sp_diags

from optctl.exceptions import ConfigError
from optctl.mpc.qp import MPCQP, QPResult
from optctl.protocol import CasadiLaw, Controller, Status, StepInfo

__all__ = [
    "discretise",
    "masked_actuator_model",
    "force_limits",
    "LinearMPC",
    "QP_STATUS_CODE",
    "allocation_aware_model",
    "AllocationAwareMPC",
    "QPCasadiLaw",
    "joint_space_masked_model",
]

#: Numeric QP outcome written to ``diag[qp_status]``.
QP_STATUS_CODE = {"solved": 0, "inaccurate": 1, "max_iter": 2, "infeasible": -1}


def discretise(Ac: np.ndarray, Bc: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact zero-order-hold discretisation.

    .. math::

        \exp\!\Big(\begin{bmatrix} A_c & B_c \\ 0 & 0\end{bmatrix} T_s\Big)
        = \begin{bmatrix} A & B \\ 0 & I\end{bmatrix}
    """
    Ac = np.asarray(Ac, float)
    Bc = np.asarray(Bc, float)
    nx, nu = Bc.shape
    M = np.zeros((nx + nu, nx + nu))
    M[:nx, :nx] = Ac
    M[:nx, nx:] = Bc
    Md = sla.expm(M * dt_s)
    return Md[:nx, :nx], Md[:nx, nx:]


def masked_actuator_model(
    m_kg: float | Sequence[float], ki_per_s: float, dt_s: float, n: int = 1
) -> dict[str, np.ndarray]:
    r"""Discrete masked outer-loop model of ``n`` independent legs.

    Per leg, state ``[q, v, F]`` (m, m/s, N), input ``F_star`` (N), disturbance
    ``F_d`` (N):

    .. math::

        A_c = \begin{bmatrix} 0&1&0\\0&0&1/m\\0&0&-k_i\end{bmatrix},\quad
        B_c = \begin{bmatrix}0\\0\\k_i\end{bmatrix},\quad
        E_c = \begin{bmatrix}0\\-1/m\\0\end{bmatrix}.

    Parameters
    ----------
    m_kg : float or sequence of float
        Moving mass seen by each leg [kg].
    ki_per_s : float
        Inner force-loop gain [1/s] (seed 001: ``ki = 30``; seed 000: ``k = 20``).
    dt_s : float
        Sample period [s].
    n : int
        Number of legs (states ordered leg by leg: ``[q1, v1, F1, q2, ...]``).

    Returns
    -------
    dict
        ``A`` (3n, 3n), ``B`` (3n, n), ``E`` (3n, n) discrete (ZOH, disturbance held
        like the input), ``C`` (n, 3n) selecting the positions, and the continuous
        ``Ac, Bc, Ec``.
    """
    m = np.broadcast_to(np.asarray(m_kg, float), (n,))
    if np.any(m <= 0) or not ki_per_s > 0 or not dt_s > 0:
        raise ConfigError("masked_actuator_model needs m_kg > 0, ki_per_s > 0, dt_s > 0")
    Ac = np.zeros((3 * n, 3 * n))
    Bc = np.zeros((3 * n, n))
    Ec = np.zeros((3 * n, n))
    C = np.zeros((n, 3 * n))
    for i in range(n):
        j = 3 * i
        Ac[j, j + 1] = 1.0
        Ac[j + 1, j + 2] = 1.0 / m[i]
        Ac[j + 2, j + 2] = -ki_per_s
        Bc[j + 2, i] = ki_per_s
        Ec[j + 1, i] = -1.0 / m[i]
        C[i, j] = 1.0
    Ad, BEd = discretise(Ac, np.hstack([Bc, Ec]), dt_s)
    return {"A": Ad, "B": BEd[:, :n], "E": BEd[:, n:], "C": C, "Ac": Ac, "Bc": Bc, "Ec": Ec}


def force_limits(
    p_supply_Pa: float, p_return_Pa: float, A1_m2: float, A2_m2: float
) -> tuple[float, float]:
    r"""Net cylinder force range ``Fp = A1 P1 - A2 P2`` with ``Pr <= P1, P2 <= Ps``.

    .. math::

        F_{\min} = A_1 P_r - A_2 P_s,\qquad F_{\max} = A_1 P_s - A_2 P_r \quad [\mathrm{N}]
    """
    return (A1_m2 * p_return_Pa - A2_m2 * p_supply_Pa, A1_m2 * p_supply_Pa - A2_m2 * p_return_Pa)


def _vec(v, n: int, fill: float, name: str) -> np.ndarray:
    if v is None:
        return np.full(n, fill)
    a = np.broadcast_to(np.asarray(v, float), (n,)).copy()
    if np.any(np.isnan(a)):
        raise ConfigError(f"{name} contains NaN")
    return a


class LinearMPC(Controller):
    r"""Linear MPC with a sparse OSQP QP, fixed sparsity and explicit warm start.

    Solves, every step, the problem of :mod:`optctl.mpc.qp` for the model

    .. math::

        x_{k+1} = A x_k + B u_k + E d + c

    with the targets of the module docstring. Decision variables are scaled,
    :math:`\tilde x = S_x^{-1} x`, :math:`\tilde u = S_u^{-1} u`, so that forces in
    newtons and strokes in metres give a well-conditioned QP (``x_scale``, ``u_scale``).

    Parameters
    ----------
    A, B : array_like
        Discrete model (nx, nx), (nx, nu). Ignored (except for shapes/patterns) when
        ``linearise`` is given.
    dt_s : float
        Sample period [s].
    N : int
        Horizon (number of predicted steps).
    Q, R : array_like
        Stage weights on ``x - x_bar`` (nx, nx) and ``u - u_bar`` (nu, nu); ``R`` > 0.
    P : array_like, optional
        Terminal weight; default the DARE solution for ``(A, B, Q, R)`` (falls back to
        ``Q`` if the DARE has no stabilising solution).
    C : array_like, optional
        Reference output matrix (nr, nx); default ``I`` (the reference is a state).
    E : array_like, optional
        Disturbance input matrix (nx, nd); the disturbance ``d`` is read from
        ``y[nx:nx+nd]`` and held constant over the horizon.
    c : array_like, optional
        Constant affine term of the dynamics (nx,).
    x_lb, x_ub, u_lb, u_ub : array_like, optional
        State (applied to ``x_1..x_N``) and input bounds; ``+-inf`` where absent.
    du_lb, du_ub : array_like, optional
        Input-rate bounds [unit of u per second]; converted to per-sample bounds.
    soft_x : array_like of bool, optional
        State components whose bounds are softened by one slack per component over
        the horizon (``x_lb - s <= x_k <= x_ub + s``, ``s >= 0``); keeps the QP
        feasible when the measured state cannot be kept inside (Kerrigan & Maciejowski,
        CDC 2000, exact penalty). Default: hard bounds.
    soft_weight : (float, float)
        ``(quadratic, linear)`` slack penalty per unit of the state squared / per unit
        of the state (e.g. per m^2 and per m for a stroke bound).
    preview : bool
        ``ref`` holds ``N + 1`` future reference samples instead of one.
    linearise : casadi.Function, optional
        ``y -> (A, B)`` or ``y -> (A, B, E)`` evaluated every step (pose-dependent
        coupled model, e.g. :func:`joint_space_masked_model`); its output sparsity
        fixes the QP pattern.
    ny_extra : int
        Extra measured entries appended to ``y`` after ``[x_hat, d]`` and seen only by
        ``linearise`` (e.g. the platform pose from forward kinematics).
    x_scale, u_scale : array_like, optional
        Typical magnitudes of the states and inputs (QP scaling).
    backend : str
        ``"osqp"`` (native) or a qpsolvers solver name.
    settings : dict, optional
        Solver settings (see :data:`optctl.mpc.qp.DEFAULT_OSQP_SETTINGS`).
    warm_start : bool
        Warm-start from the shifted previous plan (``False``: cold start every step,
        for comparison).
    name : str
    """

    def __init__(
        self,
        A,
        B,
        *,
        dt_s: float,
        N: int,
        Q,
        R,
        P=None,
        C=None,
        E=None,
        c=None,
        x_lb=None,
        x_ub=None,
        u_lb=None,
        u_ub=None,
        du_lb=None,
        du_ub=None,
        soft_x=None,
        soft_weight=(1e4, 1e2),
        preview: bool = False,
        linearise: ca.Function | None = None,
        ny_extra: int = 0,
        x_scale=None,
        u_scale=None,
        backend: str = "osqp",
        settings: dict | None = None,
        warm_start: bool = True,
        name: str = "mpc-linear",
    ) -> None:
        A = np.atleast_2d(np.asarray(A, float))
        B = np.asarray(B, float)
        if B.ndim == 1:
            B = B[:, None]
        nx, nu = B.shape
        if A.shape != (nx, nx):
            raise ConfigError(f"{name}: A must be ({nx}, {nx}), got {A.shape}")
        if not dt_s > 0 or int(N) < 1:
            raise ConfigError(f"{name}: need dt_s > 0 and N >= 1, got dt_s={dt_s}, N={N}")
        self.name = name
        self.dt_s = float(dt_s)
        self.N = int(N)
        self.nu = nu
        self._nx_model = nx
        self.Qx = np.asarray(Q, float).reshape(nx, nx)
        self.Ru = np.asarray(R, float).reshape(nu, nu)
        if np.any(np.linalg.eigvalsh(0.5 * (self.Ru + self.Ru.T)) <= 0):
            raise ConfigError(f"{name}: R must be positive definite")
        self.Cr = np.eye(nx) if C is None else np.atleast_2d(np.asarray(C, float))
        self._C_is_state = C is None
        self.nr_stage = self.Cr.shape[0]
        self.E = np.zeros((nx, 0)) if E is None else np.asarray(E, float).reshape(nx, -1)
        self.nd = self.E.shape[1]
        self.c = np.zeros(nx) if c is None else np.asarray(c, float).reshape(nx)
        self.x_lb = _vec(x_lb, nx, -np.inf, "x_lb")
        self.x_ub = _vec(x_ub, nx, np.inf, "x_ub")
        self.u_lb = _vec(u_lb, nu, -np.inf, "u_lb")
        self.u_ub = _vec(u_ub, nu, np.inf, "u_ub")
        if np.any(self.u_lb > self.u_ub) or np.any(self.x_lb > self.x_ub):
            raise ConfigError(f"{name}: a lower bound exceeds its upper bound")
        self.du_lb = None if du_lb is None else _vec(du_lb, nu, -np.inf, "du_lb") * self.dt_s
        self.du_ub = None if du_ub is None else _vec(du_ub, nu, np.inf, "du_ub") * self.dt_s
        if self.du_lb is not None and self.du_ub is None:
            self.du_ub = np.full(nu, np.inf)
        if self.du_ub is not None and self.du_lb is None:
            self.du_lb = np.full(nu, -np.inf)
        self.preview = bool(preview)
        self.linearise = linearise
        self.warm = bool(warm_start)
        self.sx = _vec(x_scale, nx, 1.0, "x_scale")
        self.su = _vec(u_scale, nu, 1.0, "u_scale")
        if np.any(self.sx <= 0) or np.any(self.su <= 0):
            raise ConfigError(f"{name}: scales must be > 0")
        if linearise is not None:
            if linearise.n_in() != 1 or linearise.n_out() not in (2, 3):
                raise ConfigError(f"{name}: linearise must map y -> (A, B) or (A, B, E)")
            Apat = np.array(ca.DM(linearise.sparsity_out(0), 1)) != 0
            Bpat = np.array(ca.DM(linearise.sparsity_out(1), 1)) != 0
        else:
            Apat, Bpat = A != 0, B != 0
        self.A, self.B = A, B
        if not self._C_is_state:  # target map of the static model (pseudo-inverse, once)
            M = np.block([[np.eye(nx) - A, -B], [self.Cr, np.zeros((self.nr_stage, nu))]])
            self._Mpinv = np.linalg.pinv(M)
        if P is None:
            try:
                P = sla.solve_discrete_are(A, B, self.Qx, self.Ru)
            except (np.linalg.LinAlgError, ValueError):
                P = self.Qx
        self.Pn = np.asarray(P, float).reshape(nx, nx)
        Qpat = self._Q_pattern()
        has_xb = np.isfinite(self.x_lb) | np.isfinite(self.x_ub)  # rows only where bounded
        soft = None
        if soft_x is not None:
            soft = np.broadcast_to(np.asarray(soft_x, bool), (nx,)) & (
                np.isfinite(self.x_lb) | np.isfinite(self.x_ub)
            )
            soft = soft if np.any(soft) else None
        try:
            Pd = sla.solve_discrete_are(A, B, self.Qx, self.Ru)
            self.K = np.linalg.solve(self.Ru + B.T @ Pd @ B, B.T @ Pd @ A)
        except (np.linalg.LinAlgError, ValueError):
            self.K = np.zeros((nu, nx))
        self.qp = MPCQP(
            nx,
            nu,
            self.N,
            A_pattern=Apat,
            B_pattern=Bpat,
            Q_pattern=Qpat,
            P_pattern=Qpat | (self.Pn != 0),
            R_pattern=self.Ru != 0,
            x_bounded=has_xb,
            rate_bounded=self.du_lb is not None,
            soft=soft,
            backend=backend,
            settings=settings,
        )
        self._set_model(A, B)
        if soft is not None:
            ss = self.sx[soft]
            wq, wl = soft_weight
            self.qp.set_weights(
                self._scaled_Q(self.Qx), self._sR(), self._sQ(self.Pn), wq * ss**2, wl * ss
            )
        else:
            self.qp.set_weights(self._scaled_Q(self.Qx), self._sR(), self._sQ(self.Pn))
        self.ny = nx + self.nd + int(ny_extra)
        if linearise is not None and linearise.nnz_in(0) != self.ny:
            raise ConfigError(f"{name}: linearise takes {linearise.nnz_in(0)} inputs, y has {self.ny}")
        self.nr = self.nr_stage * (self.N + 1 if self.preview else 1)
        nz, m = self.qp.n, self.qp.m
        self._sl = {
            "z": slice(0, nz),
            "lam": slice(nz, nz + m),
            "u_prev": slice(nz + m, nz + m + nu),
            "rho": nz + m + nu,
            "valid": nz + m + nu + 1,
            "fails": nz + m + nu + 2,
            "k": nz + m + nu + 3,
        }
        self.nx = nz + m + nu + 4
        self.np_ = 0
        self.u_names = tuple(f"u{i}" for i in range(nu))
        self.diag_names = ("qp_iter", "qp_cost", "qp_status", "fallback_count", "qp_violation")

    # ------------------------------------------------------------------ hooks
    def _Q_pattern(self) -> np.ndarray:
        """Structural pattern of the stage weights (subclasses add coupling)."""
        return self.Qx != 0

    def _stage_Q(self, refs: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Time-varying ``(Q_k (N, nx, nx), P (nx, nx))`` in physical units, or ``None``."""
        return None

    # ------------------------------------------------------------------ scaling
    def _scaled_Q(self, Q):
        S = self.sx
        return Q * S[:, None] * S[None, :] if Q.ndim == 2 else Q * S[None, :, None] * S[None, None, :]

    def _sQ(self, Q):
        return self._scaled_Q(np.asarray(Q))

    def _sR(self):
        return self.Ru * self.su[:, None] * self.su[None, :]

    def _set_model(self, A, B) -> None:
        As = A / self.sx[:, None] * self.sx[None, :]
        Bs = B / self.sx[:, None] * self.su[None, :]
        self.qp.set_model(As, Bs)

    # ------------------------------------------------------------------ protocol
    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        r"""Empty plan; with a first measurement, the "previous input" (start of the rate
        limit) is the steady-state input :math:`\bar u` that holds the measured output
        against the measured disturbance (e.g. the force carrying the load)."""
        s = np.zeros(self._sl["k"] + 1)
        u0 = np.clip(np.zeros(self.nu), self.u_lb, self.u_ub)
        if y0 is not None:
            y0 = np.asarray(y0, float).reshape(-1)
            nx = self._nx_model
            if y0.size == self.ny and np.all(np.isfinite(y0)):
                x0, d0 = y0[:nx], y0[nx : nx + self.nd]
                A, B, E = self._model(y0)
                r0 = x0 if self._C_is_state else self.Cr @ x0
                us = self.targets(np.tile(r0, (self.N + 1, 1)), d0, A, B, E)[1][0]
                if np.all(np.isfinite(us)):
                    u0 = np.clip(us, self.u_lb, self.u_ub)
        s[self._sl["u_prev"]] = u0
        s[self._sl["rho"]] = self.qp._settings.get("rho", 0.1) if self.qp.backend == "osqp" else np.nan
        return s

    def default_params(self) -> np.ndarray:
        return np.zeros(0)

    def _ref_stages(self, ref: np.ndarray) -> np.ndarray:
        r = np.asarray(ref, float).reshape(-1)
        if self.preview:
            return r.reshape(self.N + 1, self.nr_stage)
        return np.broadcast_to(r.reshape(1, self.nr_stage), (self.N + 1, self.nr_stage))

    def targets(
        self, refs: np.ndarray, d: np.ndarray, A: np.ndarray, B: np.ndarray, E: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Steady-state targets ``(x_bar (N+1, nx), u_bar (N, nu))`` (module docstring)."""
        nx, nu = self._nx_model, self.nu
        w = (self.E if E is None else E) @ d + self.c
        if self._C_is_state:
            xs = np.array(refs, float)
            rhs = ((np.eye(nx) - A) @ xs.T).T - w
            us = np.linalg.lstsq(B, rhs.T, rcond=None)[0].T
            return xs, us[: self.N]
        if self.linearise is None:
            Mp = self._Mpinv
        else:
            M = np.block([[np.eye(nx) - A, -B], [self.Cr, np.zeros((self.nr_stage, nu))]])
            Mp = np.linalg.pinv(M)
        sol = (Mp[:, :nx] @ w)[None, :] + refs @ Mp[:, nx:].T
        return sol[:, :nx], sol[: self.N, nx:]

    def _model(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, E)`` at measurement ``y`` (constant unless ``linearise`` is given)."""
        if self.linearise is None:
            return self.A, self.B, self.E
        out = self.linearise(y)
        E = np.array(out[2], float).reshape(self._nx_model, -1) if len(out) == 3 else self.E
        return np.array(out[0], float), np.array(out[1], float), E

    def _u_box(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.u_lb.copy(), self.u_ub.copy()
        if self.du_lb is not None:
            lo = np.maximum(lo, u_prev + self.du_lb)
            hi = np.minimum(hi, u_prev + self.du_ub)
            bad = lo > hi  # previous input outside the box: move toward it at full rate
            lo[bad] = hi[bad] = np.clip(u_prev[bad], self.u_lb[bad], self.u_ub[bad])
        return lo, hi

    def step(self, state, y, ref, params=None):
        sl = self._sl
        state = np.asarray(state, float)
        y = np.asarray(y, float).reshape(-1)
        nx = self._nx_model
        z_prev = state[sl["z"]]
        lam_prev = state[sl["lam"]]
        u_prev = state[sl["u_prev"]]
        valid = state[sl["valid"]] > 0.5
        fails = state[sl["fails"]]
        new = state.copy()
        new[sl["k"]] += 1
        lo, hi = self._u_box(u_prev)
        if valid:
            z_sh, lam_sh = self.qp.shift(z_prev, lam_prev)
        else:
            z_sh, lam_sh = np.zeros(self.qp.n), np.zeros(self.qp.m)
        x_hat = y[:nx]
        d = y[nx : nx + self.nd]
        r = np.asarray(ref, float).reshape(-1)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(r))):
            return self._fallback(new, z_sh, lam_sh, valid, fails, lo, hi, u_prev, Status.E_NONFINITE, None, None)
        A, B, E = self._model(y)
        if self.linearise is not None:
            self._set_model(A, B)
        refs = self._ref_stages(r)
        xs, us = self.targets(refs, d, A, B, E)
        QP = self._stage_Q(refs)
        if QP is not None:
            self.qp.set_weights(self._scaled_Q(QP[0]), self._sR(), self._sQ(QP[1]))
        c = (E @ d + self.c) / self.sx
        self.qp.set_vectors(
            x_hat / self.sx,
            xs / self.sx,
            us / self.su,
            c,
            self.x_lb / self.sx,
            self.x_ub / self.sx,
            self.u_lb / self.su,
            self.u_ub / self.su,
            None if self.du_lb is None else self.du_lb / self.su,
            None if self.du_ub is None else self.du_ub / self.su,
            u_prev / self.su,
        )
        if self.warm:
            res = self.qp.solve(z_sh, lam_sh, state[sl["rho"]])
            if res.status != "solved" and self.qp.backend == "osqp":
                # the carried step size can drift to a value poor for this QP: retry once
                # from the same warm start with the default rho (iterations are summed)
                it0 = res.iters
                res = self.qp.solve(z_sh, lam_sh, None)
                res = QPResult(res.z, res.y, res.status, res.iters + it0, res.obj, res.rho)
        else:
            res = self.qp.solve(None, None, None)
        ok = res.status in ("solved", "inaccurate", "max_iter") and np.all(np.isfinite(res.z))
        if not ok:
            return self._fallback(
                new, z_sh, lam_sh, valid, fails, lo, hi, u_prev, Status.FALLBACK, res, (x_hat, xs[0], us[0])
            )
        u = np.clip(self.qp.u0(res.z) * self.su, lo, hi)
        new[sl["z"]] = res.z
        new[sl["lam"]] = res.y
        new[sl["u_prev"]] = u
        if np.isfinite(res.rho):
            new[sl["rho"]] = res.rho
        new[sl["valid"]] = 1.0
        new[sl["fails"]] = 0.0
        st = Status.OK if res.status == "solved" else Status.MAX_ITER
        return u, new, StepInfo(int(st), self._diag(res, 0.0, self.qp.violation(res.z)))

    def _diag(self, res: QPResult | None, fails: float, viol: float) -> np.ndarray:
        if res is None:
            return np.array([0.0, np.nan, -2.0, fails, np.nan])
        code = QP_STATUS_CODE.get(res.status, -2)
        return np.array([float(res.iters), res.obj, float(code), fails, viol])

    def _fallback(self, new, z_sh, lam_sh, valid, fails, lo, hi, u_prev, status, res, tgt):
        r"""Safe command when the QP gives no usable plan; never raises.

        With a previous plan, the plan shifted by one sample is tracked by the LQR
        ancillary feedback :math:`u = u^\text{plan}_1 - K (\hat x - x^\text{plan}_1)`
        (status ``FALLBACK``); the plan is kept (shifted) for at most ``N - 1``
        consecutive failures. Without a plan: :math:`u = \bar u_0 - K(\hat x - \bar x_0)`
        on the steady-state target. Both clipped to the input and rate limits. If
        the measurement itself is not finite, the previous input is held
        (``E_NONFINITE``); ``E_SOLVER`` only if even that is not finite.
        """
        sl = self._sl
        fails = fails + 1
        st = status
        if tgt is None:
            u = np.clip(u_prev, lo, hi)
        elif valid and fails < self.N:
            xn = self.qp.states(z_sh)[0] * self.sx
            un = self.qp.u0(z_sh) * self.su
            u = np.clip(un - self.K @ (tgt[0] - xn), lo, hi)
            new[sl["z"]] = z_sh
            new[sl["lam"]] = lam_sh
        else:
            x_hat, xs0, us0 = tgt
            u = np.clip(us0 - self.K @ (x_hat - xs0), lo, hi)
            new[sl["valid"]] = 0.0
        if not np.all(np.isfinite(u)):
            u = np.clip(np.zeros(self.nu), self.u_lb, self.u_ub)
            st = Status.E_SOLVER
        new[sl["u_prev"]] = u
        new[sl["fails"]] = fails
        return u, new, StepInfo(int(st), self._diag(res, fails, np.nan))

    # ------------------------------------------------------------------ helpers
    def plan(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted states (N+1, nx) and inputs (N, nu) stored in a controller state."""
        z = np.asarray(state, float)[self._sl["z"]]
        return self.qp.states(z) * self.sx, self.qp.inputs(z) * self.su

    def casadi_law(self, solver: str = "qrqp", solver_options: dict | None = None,
                   viol_tol: float = 1e-5, name: str | None = None):
        """This MPC as a :class:`optctl.protocol.CasadiLaw` (see :func:`_casadi_law`)."""
        return _casadi_law(self, solver, solver_options, viol_tol, name)

    def lqr_gain(self) -> np.ndarray:
        """Discrete LQR gain ``K`` of ``(A, B, Q, R)`` from the DARE (for checks)."""
        Pd = sla.solve_discrete_are(self.A, self.B, self.Qx, self.Ru)
        return np.linalg.solve(self.Ru + self.B.T @ Pd @ self.B, self.B.T @ Pd @ self.A)


def allocation_aware_model(
    M_kg: np.ndarray, J: np.ndarray, ki_per_s: float, dt_s: float, D: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    r"""Discrete task-space model with actuator forces as states: allocation inside the MPC.

    For a redundantly actuated platform (n actuators, k < n task DOF; seed 002(b)
    HPM-2AR shaking table, n = 8, k = 6) linearised at a pose,

    .. math::

        M \ddot X + D \dot X = J^\top f - w, \qquad \dot f = k_i (f^\star - f),

    with the inner force loops closed (first-order lag per actuator, as in
    :func:`masked_actuator_model`). State ``[X (k), Xdot (k), f (n)]``, input the
    desired actuator forces ``f_star (n)``, disturbance the wrench ``w (k)`` (gravity,
    payload). Returns ``A, B, E`` (ZOH), ``C`` (selects ``X``) and ``P_N``, the
    projector onto :math:`\mathrm{null}(J^\top)` (:func:`optctl.allocation.null_space_projector`):
    :math:`f^\top P_N f = \|E^\top f\|^2` is the squared internal force.
    """
    from optctl.allocation import null_space_projector

    J = np.asarray(J, float)
    n, k = J.shape
    M = np.asarray(M_kg, float)
    M = np.diag(np.broadcast_to(M, (k,))) if M.ndim <= 1 else M.reshape(k, k)
    Dm = np.zeros((k, k)) if D is None else np.asarray(D, float).reshape(k, k)
    Mi = np.linalg.inv(M)
    Ac = np.zeros((2 * k + n, 2 * k + n))
    Ac[:k, k : 2 * k] = np.eye(k)
    Ac[k : 2 * k, k : 2 * k] = -Mi @ Dm
    Ac[k : 2 * k, 2 * k :] = Mi @ J.T
    Ac[2 * k :, 2 * k :] = -ki_per_s * np.eye(n)
    Bc = np.zeros((2 * k + n, n))
    Bc[2 * k :, :] = ki_per_s * np.eye(n)
    Ec = np.zeros((2 * k + n, k))
    Ec[k : 2 * k, :] = -Mi
    Ad, BE = discretise(Ac, np.hstack([Bc, Ec]), dt_s)
    C = np.zeros((k, 2 * k + n))
    C[:, :k] = np.eye(k)
    return {"A": Ad, "B": BE[:, :n], "E": BE[:, n:], "C": C, "P_N": null_space_projector(J)}


class AllocationAwareMPC(LinearMPC):
    r"""Motion control and force allocation in one QP (issue 8, formulation 5).

    The actuator forces are states and their set-points the decision inputs of
    :func:`allocation_aware_model`; the stage weight on the state is

    .. math::

        Q = C^\top Q_X C + \mathrm{blkdiag}(0, Q_{\dot X}\,I, W_{int} P_N),

    so the internal force :math:`\|E^\top f\|^2 = f^\top P_N f` is priced in the cost
    while per-actuator force, rate and (through ``x_lb/x_ub``) task bounds are hard
    constraints: when one actuator saturates, the others take over the wrench — what
    a separate allocator does after the fact, here planned over the horizon.

    Parameters
    ----------
    M_kg, J, ki_per_s, D
        See :func:`allocation_aware_model` (mass matrix or diagonal, leg Jacobian
        ``n x k``, inner-loop gain, task damping).
    q_X, q_Xdot : float or array_like
        Task position [per unit^2] and velocity weights.
    W_internal : float
        Internal-force weight [1/N^2].
    r_force : float
        Weight on ``f_star - f_bar`` [1/N^2] (``f_bar``: minimum-norm target force).
    f_lb, f_ub : array_like
        Actuator force bounds [N] on ``f_star`` (hence on the lagged force states).
    df_max : float, optional
        Actuator force-rate bound [N/s].
    **kwargs
        Passed to :class:`LinearMPC` (``dt_s``, ``N``, ``preview``, scales, ...).
    """

    def __init__(self, M_kg, J, ki_per_s: float, *, dt_s: float, q_X, q_Xdot=0.0, W_internal: float,
                 r_force: float, f_lb, f_ub, df_max: float | None = None, D=None,
                 name: str = "mpc-allocation-aware", **kwargs) -> None:
        mdl = allocation_aware_model(M_kg, J, ki_per_s, dt_s, D)
        n, k = np.asarray(J).shape
        self.model = mdl
        Q = np.zeros((2 * k + n, 2 * k + n))
        Q[:k, :k] = np.diag(np.broadcast_to(np.asarray(q_X, float), (k,)))
        Q[k : 2 * k, k : 2 * k] = np.diag(np.broadcast_to(np.asarray(q_Xdot, float), (k,)))
        Q[2 * k :, 2 * k :] = W_internal * mdl["P_N"] + 1e-12 * np.eye(n)
        f_lb = np.broadcast_to(np.asarray(f_lb, float), (n,))
        f_ub = np.broadcast_to(np.asarray(f_ub, float), (n,))
        # force states follow f_star through the lag, so bounding f_star bounds them too
        # (f_{k+1} is a convex combination of f_k and f_star_k): no state rows needed
        x_lb = np.full(2 * k + n, -np.inf)
        x_ub = np.full(2 * k + n, np.inf)
        if "x_lb" in kwargs or "x_ub" in kwargs:  # task bounds from the caller, force bounds kept
            x_lb[: 2 * k] = np.broadcast_to(np.asarray(kwargs.pop("x_lb", -np.inf), float), (2 * k + n,))[: 2 * k]
            x_ub[: 2 * k] = np.broadcast_to(np.asarray(kwargs.pop("x_ub", np.inf), float), (2 * k + n,))[: 2 * k]
        du = None if df_max is None else float(df_max)
        super().__init__(
            mdl["A"], mdl["B"], dt_s=dt_s, Q=Q, R=r_force * np.eye(n), C=mdl["C"], E=mdl["E"],
            x_lb=x_lb, x_ub=x_ub, u_lb=f_lb, u_ub=f_ub,
            du_lb=None if du is None else -du, du_ub=du, name=name, **kwargs,
        )
        self.n_act, self.k_task = n, k

    def internal_force_norm(self, f: np.ndarray) -> float:
        r""":math:`\|E^\top f\| = \sqrt{f^\top P_N f}` [N]."""
        f = np.asarray(f, float)
        return float(np.sqrt(max(f @ self.model["P_N"] @ f, 0.0)))


def _casadi_law(mpc: LinearMPC, solver: str = "qrqp", solver_options: dict | None = None,
                viol_tol: float = 1e-5, name: str | None = None):
    r"""The step of a (time-invariant) :class:`LinearMPC` as one ``casadi.Function`` law.

    The same sparse QP (same scaling, targets, bounds, soft rows, shift warm start and
    LQR fallback) is assembled symbolically and solved by a CasADi ``conic`` plugin
    (default ``qrqp``, which CasADi code-generates), so the law is a
    :class:`optctl.protocol.CasadiLaw`: it runs in the CasADi VM, ``.compiled()`` runs
    it as generated C, and the code-generation backend can emit it. Acceptance of the
    QP solution is decided *inside* the graph: finite and
    :math:`\max(l - Az, Az - u) \le` ``viol_tol`` (scaled units), else the fallback of
    :meth:`LinearMPC._fallback` with status ``FALLBACK``. Non-finite inputs hold the
    previous input (``E_NONFINITE``). ``diag`` = ``[-1 (iterations unknown in the
    graph), cost (-1 when no QP solution was used), qp_ok (0 / -1), fallback_count,
    violation]``.
    """
    if mpc.linearise is not None or type(mpc)._stage_Q is not LinearMPC._stage_Q and mpc._stage_Q(
        mpc._ref_stages(np.zeros(mpc.nr))
    ) is not None:
        raise ConfigError(f"{mpc.name}: the CasADi law form needs a time-invariant model and weights")
    if getattr(mpc, "estimator", "measured") != "measured":
        raise ConfigError(f"{mpc.name}: the CasADi law form takes the disturbance estimate as a measurement")
    qp = mpc.qp
    qp._sync_mats()
    nx, nu, N, nd = mpc._nx_model, mpc.nu, mpc.N, mpc.nd
    n, m = qp.n, qp.m
    Pu = qp._P_csc
    Hs = (Pu + Pu.T - sp_diags(Pu.diagonal())).tocsc()
    H = ca.DM(Hs)
    A = ca.DM(qp._A_csc.tocsc())
    sl = mpc._sl
    ns = sl["k"] + 1
    X = ca.SX.sym("x", ns)
    Y = ca.SX.sym("y", mpc.ny)
    R = ca.SX.sym("r", mpc.nr)
    Pp = ca.SX.sym("p", 0)
    sx, su = ca.DM(mpc.sx), ca.DM(mpc.su)
    z_prev, lam_prev = X[sl["z"]], X[sl["lam"]]
    u_prev = X[sl["u_prev"]]
    valid, fails, kk = X[sl["valid"]], X[sl["fails"]], X[sl["k"]]

    def _finite(v):  # 1 if every element is finite (NaN fails the comparison)
        out = 1
        for e in ca.vertsplit(v):
            out = out * (ca.fabs(e) < ca.inf)
        return out

    def _sanitise(v):  # non-finite elements -> 0 so the QP stays well posed
        return ca.vertcat(*[ca.if_else(ca.fabs(e) < ca.inf, e, 0) for e in ca.vertsplit(v)])

    finite_in = _finite(ca.vertcat(Y, R))
    Ys, Rs_ = _sanitise(Y), _sanitise(R)
    x_hat, d = Ys[:nx], Ys[nx : nx + nd]
    refs = ca.reshape(Rs_, mpc.nr_stage, -1).T if mpc.preview else ca.repmat(Rs_.T, N + 1, 1)
    # targets (module docstring), linear in (E d + c, r_k)
    w = ca.mtimes(ca.DM(mpc.E), d) + ca.DM(mpc.c) if nd else ca.DM(mpc.c)
    if mpc._C_is_state:
        xs = [refs[k, :].T for k in range(N + 1)]
        Bp = ca.DM(np.linalg.pinv(mpc.B))
        IA = ca.DM(np.eye(nx) - mpc.A)
        us = [ca.mtimes(Bp, ca.mtimes(IA, xs[k]) - w) for k in range(N)]
    else:
        Mp = mpc._Mpinv
        M1, M2 = ca.DM(Mp[:, :nx]), ca.DM(Mp[:, nx:])
        sols = [ca.mtimes(M1, w) + ca.mtimes(M2, refs[k, :].T) for k in range(N + 1)]
        xs = [s_[:nx] for s_ in sols]
        us = [sols[k][nx:] for k in range(N)]
    Qs, Rs, PNs = ca.DM(qp._Qk[0]), ca.DM(qp._R), ca.DM(qp._PN)
    xss = [xs[k] / sx for k in range(N + 1)]
    uss = [us[k] / su for k in range(N)]
    q = ca.vertcat(*[-ca.mtimes(Qs, xss[k]) for k in range(N)], -ca.mtimes(PNs, xss[N]),
                   *[-ca.mtimes(Rs, uss[k]) for k in range(N)], ca.DM(qp._s_lin) if qp.ns else ca.DM(0, 1))
    const = 0.5 * (sum(ca.bilin(Qs, xss[k], xss[k]) + ca.bilin(Rs, uss[k], uss[k]) for k in range(N))
                   + ca.bilin(PNs, xss[N], xss[N]))
    # bounds: numeric template with the symbolic parts patched in
    BIG = 1e20
    c_s = w / sx
    lo0, hi0 = ca.DM(np.nan_to_num(mpc.u_lb, neginf=-BIG)), ca.DM(np.nan_to_num(mpc.u_ub, posinf=BIG))
    if mpc.du_lb is not None:
        lo_u = ca.fmax(lo0, u_prev + ca.DM(np.nan_to_num(mpc.du_lb, neginf=-BIG)))
        hi_u = ca.fmin(hi0, u_prev + ca.DM(np.nan_to_num(mpc.du_ub, posinf=BIG)))
        bad = lo_u > hi_u
        hold = ca.fmin(ca.fmax(u_prev, lo0), hi0)
        lo_u, hi_u = ca.if_else(bad, hold, lo_u), ca.if_else(bad, hold, hi_u)
    else:
        lo_u, hi_u = lo0, hi0
    qp.set_vectors(np.zeros(nx), np.zeros((N + 1, nx)), np.zeros((N, nu)), np.zeros(nx),
                   mpc.x_lb / mpc.sx, mpc.x_ub / mpc.sx, mpc.u_lb / mpc.su, mpc.u_ub / mpc.su,
                   None if mpc.du_lb is None else mpc.du_lb / mpc.su,
                   None if mpc.du_ub is None else mpc.du_ub / mpc.su, None)
    l_tpl = np.clip(qp.l, -BIG, BIG)
    u_tpl = np.clip(qp.u, -BIG, BIG)
    dyn = ca.vertcat(-x_hat / sx, ca.repmat(-c_s, N, 1))
    r0 = qp.r_ub
    lvec = ca.vertcat(dyn, ca.DM(l_tpl[qp.m_dyn : r0]), lo_u / su, ca.DM(l_tpl[r0 + nu :]))
    uvec = ca.vertcat(dyn, ca.DM(u_tpl[qp.m_dyn : r0]), hi_u / su, ca.DM(u_tpl[r0 + nu :]))
    # warm start: the stored plan shifted (a fixed permutation)
    pz, py = qp.shift(np.arange(n, dtype=float), np.arange(m, dtype=float))
    z_sh = z_prev[[int(i) for i in pz]]
    lam_sh = lam_prev[[int(i) for i in py]]
    z0 = ca.if_else(valid > 0.5, z_sh, ca.DM.zeros(n))
    y0 = ca.if_else(valid > 0.5, lam_sh, ca.DM.zeros(m))
    opts = {"error_on_fail": False}
    if solver == "qrqp":
        opts.update({"print_iter": False, "print_header": False, "print_info": False})
    opts.update(solver_options or {})
    qps = ca.conic(f"{mpc.name.replace('-', '_')}_qp", solver, {"h": H.sparsity(), "a": A.sparsity()}, opts)
    sol = qps(h=H, g=q, a=A, lba=lvec, uba=uvec, x0=z0, lam_a0=y0)
    z = ca.SX.sym("z_qp", n)  # the QP solution enters the rest of the graph through these
    lam = ca.SX.sym("lam_qp", m)
    Az = ca.mtimes(A, z)
    viol = ca.fmax(0, ca.fmax(ca.mmax(lvec - Az), ca.mmax(Az - uvec)))
    ok = _finite(z) * (viol <= viol_tol)
    iu0 = qp.iu(0)
    u_opt = ca.fmin(ca.fmax(z[iu0 : iu0 + nu] * su, lo_u), hi_u)
    # fallback: LQR around the shifted plan, or around the target
    K = ca.DM(mpc.K)
    xn = z_sh[:nx] * sx
    un = z_sh[iu0 : iu0 + nu] * su
    use_plan = (valid > 0.5) * (fails + 1 < N)
    u_fb = ca.if_else(use_plan, un - ca.mtimes(K, x_hat - xn), us[0] - ca.mtimes(K, x_hat - xs[0]))
    u_fb = ca.fmin(ca.fmax(u_fb, lo_u), hi_u)
    u_hold = ca.fmin(ca.fmax(u_prev, lo0), hi0)
    u = ca.if_else(finite_in, ca.if_else(ok, u_opt, u_fb), u_hold)
    rho = X[sl["rho"]]  # carried unchanged (OSQP's step size; unused by the conic plugin)
    x_ok = ca.vertcat(z, lam, u_opt, rho, 1, 0, kk + 1)
    x_fb = ca.vertcat(ca.if_else(use_plan, z_sh, z_prev), ca.if_else(use_plan, lam_sh, lam_prev), u_fb,
                      rho, use_plan, fails + 1, kk + 1)
    x_hold = ca.vertcat(z_prev, lam_prev, u_hold, rho, valid, fails + 1, kk + 1)
    x_next = ca.if_else(finite_in, ca.if_else(ok, x_ok, x_fb), x_hold)
    status = ca.if_else(finite_in, ca.if_else(ok, float(Status.OK), float(Status.FALLBACK)),
                        float(Status.E_NONFINITE))
    # -1 = "no QP cost" (fallback): diagnostics stay finite, as a generated C step needs
    cost = ca.if_else(ok, 0.5 * ca.bilin(H, z, z) + ca.dot(q, z) + const, -1.0)
    diag = ca.vertcat(-1, cost, ca.if_else(ok, 0, -1), ca.if_else(ok, 0, fails + 1), viol)
    fname = (name or f"{mpc.name}-casadi").replace("-", "_")
    post = ca.Function(f"{fname}_post", [X, Y, R, Pp, z, lam], [u, x_next, status, diag])
    io = dict(name_in=["x", "y", "r", "p"], name_out=["u", "x_next", "status", "diag"])
    f = ca.Function(fname, [X, Y, R, Pp], post(X, Y, R, Pp, sol["x"], sol["lam_a"]), io["name_in"],
                    io["name_out"])
    nan_z, nan_l = ca.DM.nan(n, 1), ca.DM.nan(m, 1)  # "no QP solution": the fallback branch
    f_fb = ca.Function(f"{fname}_fallback", [X, Y, R, Pp], post(X, Y, R, Pp, nan_z, nan_l), io["name_in"],
                       io["name_out"])
    x0 = mpc.initial_state()

    def init(y0_: np.ndarray) -> np.ndarray:
        return mpc.initial_state(y0_)

    law = QPCasadiLaw(name or f"{mpc.name}-casadi", f, mpc.dt_s, x0, np.zeros(0), init=init,
                      fallback_function=f_fb, u_names=mpc.u_names,
                      diag_names=("qp_iter", "qp_cost", "qp_status", "fallback_count", "qp_violation"))
    # the graph split at the QP, for solvers outside CasADi (embedded OSQP,
    # optctl.codegen.mpc_law): pre -> QP data and warm start; post -> the rest
    law.qp_pre = ca.Function(f"{fname}_pre", [X, Y, R, Pp], [q, lvec, uvec, z0, y0], io["name_in"],
                             ["q", "l", "u", "z0", "y0"])
    law.qp_post = post
    law.qp_P, law.qp_A = Pu.tocsc(), qp._A_csc.tocsc()  # P upper triangle (OSQP's form), A
    return law


class QPCasadiLaw(CasadiLaw):
    r"""A :class:`~optctl.protocol.CasadiLaw` whose graph contains a QP solve.

    In the CasADi VM the QP plugin reports failure as data (``error_on_fail=False``)
    and the graph's own fallback branch runs. In *generated C* a failing ``qrqp``
    makes the whole function return a non-zero code before the rest of the graph
    is evaluated; :meth:`compiled` therefore builds both ``function`` and
    ``fallback_function`` (the same graph with "no QP solution", i.e. the fallback
    branch) and calls the latter whenever the former returns non-zero — the
    generated-C analogue of the VM behaviour. A C package of this law must do the
    same (``<name>_fallback`` on a non-zero return).
    """

    def __init__(self, *args, fallback_function: ca.Function, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.fallback_function = fallback_function

    def compiled(self) -> "QPCasadiLaw":
        from optctl.codegen.build import compile_function

        law = QPCasadiLaw.__new__(QPCasadiLaw)
        law.__dict__.update(self.__dict__)
        main = compile_function(self.function, check_rc=False)
        fb = compile_function(self.fallback_function, check_rc=False)

        def call(*args):
            out = main(*args)
            if getattr(main, "last_rc", 0) != 0:
                out = fb(*args)
            return out

        law._call = call
        return law



def _expm_taylor(M, order: int = 8, squarings: int = 2):
    """Matrix exponential by scaling and squaring of a Taylor polynomial (CasADi or numpy)."""
    n = M.shape[0]
    Ms = M / (2.0**squarings)
    term = ca.SX.eye(n) if isinstance(M, ca.SX) else np.eye(n)
    out = term
    for k in range(1, order + 1):
        term = term @ Ms / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def joint_space_masked_model(platform, ki_per_s: float, dt_s: float, *, order: int = 8) -> ca.Function:
    r"""Pose-dependent coupled masked model of an n-leg platform, for ``linearise``.

    With the force inner loops closed, the legs see the platform's rigid-body inertia
    mapped to joint space at the current pose :math:`X` (seed 000,
    :math:`M(X)\ddot X + V\dot X + G = J^\top F`; velocity and gravity terms go to the
    measured/estimated leg-space disturbance :math:`F_d`):

    .. math::

        M_q(X)\,\ddot q = F - F_d, \qquad M_q = J^{-\top} M(X) J^{-1}, \qquad
        \dot F = k_i (F^\star - F),

    states interleaved per leg ``[q_i, qd_i, F_i]`` as in :func:`masked_actuator_model`
    (to which it reduces for a diagonal :math:`M_q`). Discretised exactly (ZOH) by a
    scaling-and-squaring Taylor exponential of the augmented matrix (error below 1e-12
    for :math:`\|A_c T_s\| < 1`).

    Parameters
    ----------
    platform : optctl.models.stewart.Platform
        Provides ``jacobian(X) -> (J, Jt)`` and ``dynamics(X, Xd) -> (M, Cxd, G)``.
    ki_per_s, dt_s : float
        Inner force-loop gain [1/s] and sample period [s].

    Returns
    -------
    casadi.Function
        ``y -> (A, B, E)`` with ``y = [x (3n), F_d (n), X (6)]`` (the MPC measurement
        with the pose appended; use ``ny_extra=6``).
    """
    n = platform.n
    y = ca.SX.sym("y", 3 * n + n + 6)
    X = y[4 * n :]
    J = platform.jacobian(X)[0]
    M = platform.dynamics(X, ca.SX.zeros(6))[0]
    Jinv = ca.inv(J) if n == 6 else ca.pinv(J)
    Mq = Jinv.T @ M @ Jinv
    Mqi = ca.inv(Mq)
    nx = 3 * n
    Ac = ca.SX.zeros(nx, nx)
    Bc = ca.SX.zeros(nx, n)
    Ec = ca.SX.zeros(nx, n)
    for i in range(n):
        Ac[3 * i, 3 * i + 1] = 1.0
        Ac[3 * i + 2, 3 * i + 2] = -ki_per_s
        Bc[3 * i + 2, i] = ki_per_s
        for j in range(n):
            Ac[3 * i + 1, 3 * j + 2] = Mqi[i, j]
            Ec[3 * i + 1, j] = -Mqi[i, j]
    Aug = ca.SX.zeros(nx + 2 * n, nx + 2 * n)
    Aug[:nx, :nx] = Ac
    Aug[:nx, nx : nx + n] = Bc
    Aug[:nx, nx + n :] = Ec
    Md = _expm_taylor(Aug * dt_s, order)
    return ca.Function("joint_space_masked_model", [y], [Md[:nx, :nx], Md[:nx, nx : nx + n], Md[:nx, nx + n :]],
                       ["y"], ["A", "B", "E"])
