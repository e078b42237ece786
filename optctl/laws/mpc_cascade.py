r"""MPC outer loops composed with the seed-001 force inner loop, and per-leg NMPC, on a platform.

Two step-protocol controllers for an ``n``-leg hydraulic platform whose plant
measures ``y = [q (n) m, P1 (n) Pa, P2 (n) Pa]`` and takes valve commands:

:class:`MPCForceCascade` — a linear MPC (:class:`optctl.mpc.linear.LinearMPC`,
:class:`~optctl.mpc.crosscoupled.CrossCoupledMPC` or
:class:`~optctl.mpc.offset_free.OffsetFreeMPC`) on the masked outer-loop model plans the
desired leg forces :math:`F^\star`; the seed-001 feedback-linearising force loop
(Pi & Wang, Mechatronics 20 (2010), eqs. 29-37; :func:`optctl.laws.cascade.inner_loop_expr`)
tracks them with the valves:

.. math::

    u = \mathrm{sat}_{u_{max}}\!\Big(\frac{v - f}{g}\Big),\qquad
    v = -k_i (F_p - F^\star) \;\Rightarrow\; \dot F_p = k_i (F^\star - F_p),

i.e. *without* the :math:`\dot F_{pd}` feed-forward, so that the closed inner loop is
exactly the first-order force lag the masked model
(:func:`optctl.mpc.linear.masked_actuator_model`,
:func:`~optctl.mpc.linear.joint_space_masked_model`) assumes. The MPC measurement is
built by the same estimators as the cascade law: leg velocity from the steady-state
Kalman filter (:mod:`optctl.estimators.kalman`), net force
:math:`F_p = A_1 P_1 - A_2 P_2` from the measured pressures, and — for the offset-free
variant — the seed-001 disturbance observer (:func:`optctl.estimators.dob.dob_expr`,
eqs. 18-25) estimate :math:`\hat F_d` of the lumped leg load. The other variants get
a fixed nominal load ``d_nominal_N`` (the static leg forces of the design model).

MPC state per leg ``[q_i - q_{n,i}, \dot q_i, F_{p,i}]`` (length change about the
neutral lengths :math:`q_n`); ``ref`` = the previewed desired lengths
``[q_d(k), ..., q_d(k+N)]`` (``n (N+1)`` values, time-major).

:class:`PerLegNMPC` — ``n`` independent :class:`optctl.mpc.nonlinear.HydraulicNMPC`
(valve-commanded cylinder, multiple shooting, RTI or IPOPT), one per leg, each fed
``[x_L, \hat v, P_1, P_2, \hat F_d]`` (Kalman velocity, DOB load); no cascade.

Both keep every memory in the explicit state vector (estimators, then each MPC's
own state: plan, multipliers, step size, counters); the pre-processing (estimators)
and the inner loop are ``casadi.Function`` objects built once. ``diag`` =
``[qp_iter (sum over QPs), qp_status (worst), u_request (n), Fstar (n), Fd_hat (n)]``
where ``u_request`` is the valve command *before* the clip (the wind-up measure) and
``Fstar`` the force the inner loop is asked for (NMPC: the measured force).
"""

from __future__ import annotations

from typing import Sequence

import casadi as ca
import numpy as np

from optctl.estimators.dob import dob_expr
from optctl.estimators.kalman import const_accel_model, measurement_variance, steady_state_gain
from optctl.exceptions import ConfigError
from optctl.laws.cascade import inner_loop_expr
from optctl.models.hydraulics import CylinderParams, fluid_force
from optctl.protocol import Controller, Status, StepInfo, worst_status

__all__ = ["estimator_function", "inner_loop_function", "MPCForceCascade", "PerLegNMPC",
           "valve_velocity_limits"]


def valve_velocity_limits(cyl: CylinderParams, F_load_N: float, u: float = 1.0) -> tuple[float, float]:
    r"""Steady piston speeds [m/s] at full valve opening against a load ``F_load_N`` [N].

    From the orifice law (seed 001 eq. 3) with :math:`Q_1 = A_1 v`, :math:`Q_2 = A_2 v`
    and :math:`A_1 P_1 - A_2 P_2 = F` (leakage neglected). Extending,
    :math:`Q_1 = k_q u\sqrt{P_s - P_1}`, :math:`Q_2 = k_q u\sqrt{P_2 - P_r}`:

    .. math::

        v_{ext} = \frac{k_q u}{A_1}\sqrt{\frac{A_1 P_s - A_2 P_r - F}{A_1 + A_2^3/A_1^2}},\qquad
        v_{ret} = \frac{k_q u}{A_1}\sqrt{\frac{F - A_1 P_r + A_2 P_s}{A_1 + A_2^3/A_1^2}}.

    Returns ``(v_ext, v_ret)``, both >= 0 (0 where the load exceeds the stall force).
    """
    A1, A2 = cyl.A1_m2, cyl.A2_m2
    den = A1 + A2**3 / A1**2
    ext = max(A1 * cyl.p_supply_Pa - A2 * cyl.p_return_Pa - F_load_N, 0.0) / den
    ret = max(F_load_N - A1 * cyl.p_return_Pa + A2 * cyl.p_supply_Pa, 0.0) / den
    return cyl.kq * u * np.sqrt(ext) / A1, cyl.kq * u * np.sqrt(ret) / A1


def estimator_function(n: int, cyl: CylinderParams, dt_s: float, *, q_neutral_m, ko_per_s: float,
                       m_dob_kg, kalman_q_jerk: float = 10.0, kalman_R_m2: float | None = None) -> ca.Function:
    r"""``(x_est (4n), y (3n)) -> (x_mpc (3n), Fd_hat (n), v_hat (n), x_est_next (4n))``.

    Estimator state ``[Kalman (3 per leg, leg by leg), DOB lambda (n)]``; ``x_mpc``
    interleaved ``[q_i - q_{n,i}, \hat v_i, F_{p,i}]``.
    """
    R = measurement_variance(1e-5, 5e-6) if kalman_R_m2 is None else kalman_R_m2
    K = ca.DM(steady_state_gain(dt_s, kalman_q_jerk, R))
    F, _ = const_accel_model(dt_s, 1.0)
    xs = ca.SX.sym("x_est", 4 * n)
    y = ca.SX.sym("y", 3 * n)
    q, P1, P2 = y[:n], y[n : 2 * n], y[2 * n :]
    posts, vs = [], []
    for i in range(n):
        xi = ca.DM(F) @ xs[3 * i : 3 * i + 3]
        xi = xi + K * (q[i] - xi[0])
        posts.append(xi)
        vs.append(xi[1])
    v_hat = ca.vertcat(*vs)
    Fp = fluid_force(P1, P2, cyl)
    m_dob = ca.DM(np.broadcast_to(np.asarray(m_dob_kg, float), (n,)).copy())
    a, c_d = [], []
    Fd_hat, lam_next = [], []
    for i in range(n):
        fd, ln = dob_expr(xs[3 * n + i], Fp[i], v_hat[i], ko_per_s, float(m_dob[i]), dt_s)
        Fd_hat.append(fd)
        lam_next.append(ln)
    qn = ca.DM(np.broadcast_to(np.asarray(q_neutral_m, float), (n,)).copy())
    x_mpc = ca.vertcat(*[ca.vertcat(q[i] - qn[i], v_hat[i], Fp[i]) for i in range(n)])
    return ca.Function("mpc_estimators", [xs, y], [x_mpc, ca.vertcat(*Fd_hat), v_hat,
                                                   ca.vertcat(*posts, *lam_next)],
                       ["x_est", "y"], ["x_mpc", "Fd_hat", "v_hat", "x_est_next"])


def estimator_init(n: int, cyl: CylinderParams, y0: np.ndarray, m_dob_kg, ko_per_s: float, dt_s: float) -> np.ndarray:
    """Estimator state at rest from the first measurement (DOB: ``Fd_hat(0) = Fp(0)``)."""
    y0 = np.asarray(y0, float).reshape(-1)
    q0 = y0[:n]
    Fp0 = cyl.A1_m2 * y0[n : 2 * n] - cyl.A2_m2 * y0[2 * n :]
    s = np.zeros(4 * n)
    s[0 : 3 * n : 3] = q0
    s[3 * n :] = Fp0  # v_hat(0) = 0, so lambda(0) = Fd_hat(0) = Fp(0)
    return s


def inner_loop_function(n: int, cyl: CylinderParams, q0_m, ki_per_s: float) -> ca.Function:
    r"""``(y (3n), v_hat (n), Fstar (n)) -> (u (n), u_raw (n))``: seed-001 force loop, no feed-forward."""
    y = ca.SX.sym("y", 3 * n)
    v = ca.SX.sym("v", n)
    Fs = ca.SX.sym("Fstar", n)
    q0 = ca.DM(np.broadcast_to(np.asarray(q0_m, float), (n,)).copy())
    il = inner_loop_expr(cyl, y[:n] - q0, v, y[n : 2 * n], y[2 * n :], Fs, ca.SX.zeros(n), ki_per_s)
    return ca.Function("mpc_inner_loop", [y, v, Fs], [il["u"], il["u_raw"]], ["y", "v_hat", "Fstar"],
                       ["u", "u_raw"])


class MPCForceCascade(Controller):
    r"""Linear MPC on the masked model → desired leg forces → seed-001 inner loop (module docstring).

    Parameters
    ----------
    mpc : LinearMPC
        Built with ``preview=True``, ``C`` selecting the positions, states interleaved
        per leg ``[q - q_n, v, F]``, ``E`` (n columns) for the leg load, ``ny_extra = 0``.
    cyl : CylinderParams
        Design cylinder of every leg.
    q_neutral_m : (n,)
        Leg lengths about which the MPC positions are measured [m].
    q0_m : float
        Leg length at zero piston displacement (fully retracted) [m].
    ki_per_s : float
        Inner force-loop gain [1/s].
    d_source : {"nominal", "dob"}
        The load fed to the MPC: the fixed ``d_nominal_N`` or the DOB estimate.
    d_nominal_N : (n,)
        Nominal leg loads [N] (static leg forces of the design model).
    ko_per_s, m_dob_kg : DOB gain [1/s] and per-leg design mass [kg].
    """

    def __init__(self, mpc, cyl: CylinderParams, *, q_neutral_m, q0_m: float, ki_per_s: float,
                 d_source: str = "nominal", d_nominal_N=None, ko_per_s: float = 60.0, m_dob_kg=120.0,
                 name: str | None = None) -> None:
        if d_source not in ("nominal", "dob"):
            raise ConfigError(f"MPCForceCascade: d_source must be 'nominal' or 'dob', got {d_source!r}")
        if not getattr(mpc, "preview", False):
            raise ConfigError("MPCForceCascade: the MPC must be built with preview=True")
        n = mpc.nu
        if mpc.nd != n or mpc.ny != 4 * n:
            raise ConfigError(f"MPCForceCascade: need an MPC with {n} load inputs and ny = {4 * n}")
        self.mpc = mpc
        self.n = n
        self.cyl = cyl
        self.name = name or mpc.name
        self.dt_s = mpc.dt_s
        self.N = mpc.N
        self.d_source = d_source
        self.d_nom = np.zeros(n) if d_nominal_N is None else np.broadcast_to(np.asarray(d_nominal_N, float), (n,)).copy()
        self.qn = np.broadcast_to(np.asarray(q_neutral_m, float), (n,)).copy()
        self.ko, self.m_dob = float(ko_per_s), m_dob_kg
        self.est = estimator_function(n, cyl, self.dt_s, q_neutral_m=self.qn, ko_per_s=ko_per_s, m_dob_kg=m_dob_kg)
        self.inner = inner_loop_function(n, cyl, q0_m, ki_per_s)
        self.ny = 3 * n
        self.nr = n * (self.N + 1)
        self.nu = n
        self.np_ = 0
        self._ne = 4 * n
        self.nx = self._ne + mpc.nx
        self.u_names = tuple(f"u{i}" for i in range(n))
        self.diag_names = ("qp_iter", "qp_status", *(f"u_req{i}" for i in range(n)),
                           *(f"Fstar{i}_N" for i in range(n)), *(f"Fd_hat{i}_N" for i in range(n)))

    def default_params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        n = self.n
        if y0 is None or not np.all(np.isfinite(y0)):
            est = np.zeros(self._ne)
            est[0 : 3 * n : 3] = self.qn
            return np.r_[est, self.mpc.initial_state(None)]
        est = estimator_init(n, self.cyl, y0, self.m_dob, self.ko, self.dt_s)
        x_mpc, Fd, _, _ = self.est(est, y0)
        d = np.asarray(Fd).ravel() if self.d_source == "dob" else self.d_nom
        return np.r_[est, self.mpc.initial_state(np.r_[np.asarray(x_mpc).ravel(), d])]

    def step(self, state, y, ref, params=None):
        n = self.n
        state = np.asarray(state, float)
        y = np.asarray(y, float).reshape(-1)
        r = np.asarray(ref, float).reshape(-1)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(r)) and np.all(np.isfinite(state[: self._ne]))):
            z = np.zeros(n)
            return z, state.copy(), StepInfo(int(Status.E_NONFINITE), np.r_[0.0, -2.0, z, z, z])
        x_mpc, Fd, v_hat, est_next = (np.asarray(o, float).ravel() for o in self.est(state[: self._ne], y))
        d = Fd if self.d_source == "dob" else self.d_nom
        rr = (r.reshape(self.N + 1, n) - self.qn[None, :]).ravel()
        Fs, mpc_next, info = self.mpc.step(state[self._ne :], np.r_[x_mpc, d], rr)
        u, u_raw = (np.asarray(o, float).ravel() for o in self.inner(y, v_hat, Fs))
        st = int(info.status)
        if np.any(np.abs(u_raw) > self.cyl.u_max):
            st = worst_status(st, int(Status.SATURATED))
        diag = np.r_[info.diag[0], info.diag[2], u_raw, Fs, Fd]
        return u, np.r_[est_next, mpc_next], StepInfo(st, diag)


class PerLegNMPC(Controller):
    r"""One :class:`~optctl.mpc.nonlinear.HydraulicNMPC` per leg, commanding the valves directly.

    Parameters
    ----------
    nmpcs : sequence of HydraulicNMPC
        Built with ``preview=True``; leg ``i`` gets ``[x_L, v_hat, P1, P2, Fd_hat]``.
    cyl : CylinderParams
    q0_m : float
        Leg length at ``x_L = 0`` [m].
    ko_per_s, m_dob_kg : DOB gain and per-leg design masses (the NMPC masses).
    """

    def __init__(self, nmpcs: Sequence, cyl: CylinderParams, *, q0_m: float, ko_per_s: float, m_dob_kg,
                 name: str = "nmpc-rti") -> None:
        self.legs = list(nmpcs)
        n = len(self.legs)
        if n < 1 or any(not c.preview for c in self.legs):
            raise ConfigError("PerLegNMPC: need >= 1 NMPC, each with preview=True")
        self.n, self.cyl, self.name = n, cyl, name
        self.dt_s = self.legs[0].dt_s
        self.N = self.legs[0].N
        self.q0 = float(q0_m)
        self.ko, self.m_dob = float(ko_per_s), m_dob_kg
        self.est = estimator_function(n, cyl, self.dt_s, q_neutral_m=np.full(n, self.q0), ko_per_s=ko_per_s,
                                      m_dob_kg=m_dob_kg)
        self._ne = 4 * n
        self._offs = np.cumsum([self._ne] + [c.nx for c in self.legs])
        self.nx = int(self._offs[-1])
        self.ny, self.nr, self.nu, self.np_ = 3 * n, n * (self.N + 1), n, 0
        self.u_names = tuple(f"u{i}" for i in range(n))
        self.diag_names = ("qp_iter", "qp_status", *(f"u_req{i}" for i in range(n)),
                           *(f"Fstar{i}_N" for i in range(n)), *(f"Fd_hat{i}_N" for i in range(n)))

    def default_params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        n = self.n
        if y0 is None or not np.all(np.isfinite(y0)):
            est = np.zeros(self._ne)
            est[0 : 3 * n : 3] = self.q0
        else:
            est = estimator_init(n, self.cyl, y0, self.m_dob, self.ko, self.dt_s)
        return np.concatenate([est, *[c.initial_state(None) for c in self.legs]])

    def step(self, state, y, ref, params=None):
        n = self.n
        state = np.asarray(state, float)
        y = np.asarray(y, float).reshape(-1)
        r = np.asarray(ref, float).reshape(-1)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(r)) and np.all(np.isfinite(state[: self._ne]))):
            z = np.zeros(n)
            return z, state.copy(), StepInfo(int(Status.E_NONFINITE), np.r_[0.0, -2.0, z, z, z])
        x_mpc, Fd, v_hat, est_next = (np.asarray(o, float).ravel() for o in self.est(state[: self._ne], y))
        R = r.reshape(self.N + 1, n) - self.q0
        u = np.zeros(n)
        new = [est_next]
        iters, st, code = 0.0, int(Status.OK), 0.0
        for i, c in enumerate(self.legs):
            si = state[self._offs[i] : self._offs[i + 1]]
            yi = np.array([x_mpc[3 * i], v_hat[i], y[n + i], y[2 * n + i], Fd[i]])
            ui, si_next, info = c.step(si, yi, R[:, i])
            u[i] = ui[0]
            new.append(si_next)
            iters += info.diag[0]
            code = min(code, info.diag[2]) if np.isfinite(info.diag[2]) else -2.0
            st = worst_status(st, int(info.status))
        Fp = x_mpc[2::3]
        diag = np.r_[iters, code, u, Fp, Fd]
        return u, np.concatenate(new), StepInfo(st, diag)
