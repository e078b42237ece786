r"""Joint-space PID for valve-controlled legs (the foundation's end-to-end baseline).

Per leg :math:`i`, with the tracking error :math:`e = q_d - q` (command convention:
positive valve opening extends), sample period :math:`h`:

.. math::

    u_k &= \operatorname{sat}_{u_{max}}\bigl(K_p e_k + I_k + D_k + K_v \dot q_{d,k}\bigr) \\
    D_k &= \frac{T_f}{T_f + h} D_{k-1} + \frac{K_d}{T_f + h}\,(e_k - e_{k-1}) \\
    I_{k+1} &= I_k + K_i h e_k + \frac{h}{T_t}(u_k - v_k)

(derivative through a first-order filter, back-calculation anti-windup, optional
velocity feed-forward :math:`K_v \dot q_d`: a valve-controlled cylinder is a velocity
source, :math:`\dot x_L \approx k_q \sqrt{\Delta p}\, u / A`). Åström & Hägglund,
*Advanced PID Control* (2006), §3.5 and §13.3.

Measurement ``y``: the first ``n`` entries are the leg lengths [m] (the plant's
layout; pressures may follow and are ignored). Reference ``r = [q_d, qd_d, qdd_d]``
(3n). Parameters ``p = [Kp, Ki, Kd, Kv] (each n), Tf_s, Tt_s, u_max``. A non-finite
length or reference holds the previous command and reports ``E_NONFINITE``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.protocol import CasadiLaw, Status

__all__ = ["joint_pid_law"]


def joint_pid_law(
    n: int = 6,
    dt_s: float = 0.002,
    *,
    ny: int | None = None,
    Kp: float = 20.0,  # [1/m] normalised valve command per metre of error
    Ki: float = 0.0,  # [1/(m s)]
    Kd: float = 0.0,  # [s/m]
    Kv: float = 0.0,  # [s/m] velocity feed-forward
    Tf_s: float = 0.005,
    Tt_s: float = 0.05,
    u_max: float = 1.0,
    name: str = "pid",
) -> CasadiLaw:
    """Build the joint-space PID (+ optional velocity feed-forward) as a :class:`CasadiLaw`.

    Parameters
    ----------
    n : int
        Number of legs.
    ny : int, optional
        Measurement length (default ``3 n``: lengths, P1, P2).
    Kp, Ki, Kd, Kv : float
        Default gains for every leg (retunable per leg through ``p``).

    Returns
    -------
    CasadiLaw
        ``x = [I, D, e_prev, u_prev]`` (4n).
    """
    ny = 3 * n if ny is None else ny
    h = float(dt_s)
    x = ca.SX.sym("x", 4 * n)
    y = ca.SX.sym("y", ny)
    r = ca.SX.sym("r", 3 * n)
    p = ca.SX.sym("p", 4 * n + 3)
    I, D, e_prev, u_prev = (x[k * n : (k + 1) * n] for k in range(4))
    Kp_, Ki_, Kd_, Kv_ = (p[k * n : (k + 1) * n] for k in range(4))
    Tf, Tt, umax = ca.fmax(p[4 * n], 0.0), ca.fmax(p[4 * n + 1], h), ca.fmax(p[4 * n + 2], 0.0)
    q, qd_d = y[:n], r[n : 2 * n]
    e = r[:n] - q
    D_new = Tf / (Tf + h) * D + Kd_ / (Tf + h) * (e - e_prev)
    v = Kp_ * e + I + D_new + Kv_ * qd_d
    u = ca.fmin(ca.fmax(v, -umax), umax)
    I_new = I + Ki_ * h * e + (h / Tt) * (u - v)
    finite = ca.SX(1)
    for k in range(n):
        finite = finite * (q[k] == q[k]) * (r[k] == r[k]) * (r[n + k] == r[n + k])
        finite = finite * (ca.fabs(q[k]) < 1e6) * (ca.fabs(r[k]) < 1e6)
    sat = ca.SX(0)
    for k in range(n):
        sat = ca.fmax(sat, ca.fabs(v[k]) > umax)
    ok = finite > 0
    u_out = ca.if_else(ok, u, u_prev)
    x_next = ca.if_else(ok, ca.vertcat(I_new, D_new, e, u), ca.vertcat(I, D, e_prev, u_prev))
    status = ca.if_else(ok, sat * int(Status.SATURATED), int(Status.E_NONFINITE))
    f = ca.Function(
        name, [x, y, r, p], [u_out, x_next, status, ca.if_else(ok, e, 0 * e)],
        ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"],
    )
    p0 = np.concatenate([np.full(n, Kp), np.full(n, Ki), np.full(n, Kd), np.full(n, Kv), [Tf_s, Tt_s, u_max]])

    def init(y0: np.ndarray) -> np.ndarray:
        return np.zeros(4 * n)

    return CasadiLaw(
        name, f, h, np.zeros(4 * n), p0, init=init,
        y_names=[f"y{i}" for i in range(ny)],
        r_names=[f"qd{i}" for i in range(3 * n)],
        u_names=[f"u{i + 1}" for i in range(n)],
        diag_names=[f"e{i + 1}_m" for i in range(n)],
    )


def pid_params(n: int, Kp: float, Ki: float, Kd: float, Kv: float = 0.0, Tf_s: float = 0.005,
               Tt_s: float = 0.05, u_max: float = 1.0) -> np.ndarray:
    """Parameter vector of :func:`joint_pid_law` with equal gains on every leg."""
    return np.concatenate([np.full(n, Kp), np.full(n, Ki), np.full(n, Kd), np.full(n, Kv), [Tf_s, Tt_s, u_max]])


__all__.append("pid_params")
