r"""P + direction-dependent velocity feed-forward for single-rod (asymmetric) cylinders.

The seed-001 baseline of Pi & Wang (2010), Section 4, is "a P with speed feed forward
controller", :func:`optctl.laws.baselines.p_ff_law`: :math:`u = K_p e + K_v \dot q_d`
with *one* feed-forward gain. A valve-controlled cylinder is a velocity source, but a
single-rod one is a different source in each direction: extending, the valve meters
the flow into the cap side (area :math:`A_1`); retracting, into the rod side
(:math:`A_2 = \alpha A_1`, area ratio :math:`\alpha` = 0.53 on ``zju6dof``). With the
orifice law :math:`Q = k_q u \sqrt{\Delta p}` the steady leg speed per unit command is

.. math::

    \dot x_L^{+} = \frac{k_q \sqrt{p_s - p_1}}{A_1}\,u \quad (u > 0), \qquad
    \dot x_L^{-} = \frac{k_q \sqrt{p_s - p_2}}{\alpha A_1}\,u \quad (u < 0),

(Merritt, *Hydraulic Control Systems*, 1967, §5.3; Jelali & Kroll, *Hydraulic Servo-
systems*, 2003, §3.3 for the asymmetric cylinder), so the command a given reference
speed needs differs by roughly :math:`\alpha` times the ratio of the pressure drops
between the two directions; one :math:`K_v` is right for at most one of them. This
law (issue #15 section 4, seed 001) gives each direction its own gain:

.. math::

    u = \mathrm{sat}_{u_{max}}\!\big(K_p e + K_{v}^{+} \max(\dot q_d, 0)
        + K_{v}^{-} \min(\dot q_d, 0)\big), \qquad e = q_d - q,

per leg. It is an extra, labelled controller (``p-ff-dir`` in seed 001) beside the
paper-literal P+FF; its gains are found by :mod:`optctl.tuning_policy`, never by hand.

Signals: ``y = [q (n) m, ...]`` (the first ``n`` entries are the leg lengths;
pressures may follow and are ignored), ``r = [q_d, qd_d, qdd_d]`` (3n), ``u`` the
normalised valve commands (n). State ``u_prev`` (n, the hold value). Parameters
``p = [Kp (n) 1/m, Kv_ext (n) s/m, Kv_ret (n) s/m, u_max]``, named ``Kp0 ..
Kp{n-1}, Kv_ext0 .., Kv_ret0 .., u_max``. A non-finite length or reference holds the
previous command with status ``E_NONFINITE``; saturation reports ``SATURATED``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.protocol import CasadiLaw, Status

__all__ = ["p_ff_dir_law", "p_ff_dir_params", "PFF_DIR_GAINS"]

#: The per-leg gains of :func:`p_ff_dir_law`'s parameter vector, in order.
PFF_DIR_GAINS = ("Kp", "Kv_ext", "Kv_ret")


def p_ff_dir_law(n: int = 6, dt_s: float = 0.002, *, Kp: float = 20.0, Kv_ext: float = 3.0,
                 Kv_ret: float = 3.0, u_max: float = 1.0, ny: int | None = None,
                 name: str = "p_ff_dir") -> CasadiLaw:
    r"""P + direction-dependent velocity feed-forward per leg (module docstring).

    Parameters
    ----------
    n : int
        Number of legs.
    dt_s : float
        Control period [s].
    Kp : float
        Proportional gain [1/m] (normalised command per metre of length error).
    Kv_ext, Kv_ret : float
        Feed-forward gains [s/m] for an extending (:math:`\dot q_d > 0`) and a
        retracting reference.
    u_max : float
        Command limit (normalised valve).
    ny : int, optional
        Measurement length (default ``3 n``: lengths, P1, P2).

    Returns
    -------
    CasadiLaw
        Parameter names ``Kp0 .. Kv_ret{n-1}, u_max`` (``law.with_params``).
    """
    if n < 1 or not dt_s > 0:
        raise ConfigError(f"p_ff_dir_law: need n >= 1 and dt_s > 0, got {n}, {dt_s}")
    ny = 3 * n if ny is None else int(ny)
    if ny < n:
        raise ConfigError(f"p_ff_dir_law: the measurement must hold the {n} leg lengths, got ny = {ny}")
    x = ca.SX.sym("x", n)
    y = ca.SX.sym("y", ny)
    r = ca.SX.sym("r", 3 * n)
    p = ca.SX.sym("p", 3 * n + 1)
    Kp_, Kve, Kvr = (p[k * n : (k + 1) * n] for k in range(3))
    umax = ca.fmax(p[3 * n], 0.0)
    q, q_d, qd_d = y[:n], r[:n], r[n : 2 * n]
    e = q_d - q
    v = Kp_ * e + Kve * ca.fmax(qd_d, 0.0) + Kvr * ca.fmin(qd_d, 0.0)
    u = ca.fmin(ca.fmax(v, -umax), umax)
    finite = ca.SX(1)
    sat = ca.SX(0)
    for k in range(n):
        finite = finite * (q[k] == q[k]) * (q_d[k] == q_d[k]) * (qd_d[k] == qd_d[k])
        finite = finite * (ca.fabs(q[k]) < 1e6) * (ca.fabs(q_d[k]) < 1e6) * (ca.fabs(qd_d[k]) < 1e6)
        sat = ca.fmax(sat, ca.fabs(v[k]) > umax)
    ok = finite > 0
    u_out = ca.if_else(ok, u, x)
    f = ca.Function(name, [x, y, r, p],
                    [u_out, u_out, ca.if_else(ok, sat * int(Status.SATURATED), int(Status.E_NONFINITE)),
                     ca.if_else(ok, e, 0 * e)],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    p0 = p_ff_dir_params(n, Kp, Kv_ext, Kv_ret, u_max)
    names = tuple(f"{g}{i}" for g in PFF_DIR_GAINS for i in range(n)) + ("u_max",)
    return CasadiLaw(name, f, dt_s, np.zeros(n), p0, init=lambda y0: np.zeros(n),
                     y_names=[f"y{i}" for i in range(ny)], r_names=[f"qd{i}" for i in range(3 * n)],
                     u_names=[f"u{i + 1}" for i in range(n)], diag_names=[f"e{i + 1}_m" for i in range(n)],
                     p_names=names, x_names=[f"u_prev{i}" for i in range(n)])


def p_ff_dir_params(n: int, Kp: float, Kv_ext: float, Kv_ret: float, u_max: float = 1.0) -> np.ndarray:
    """Parameter vector of :func:`p_ff_dir_law` (equal gains on every leg)."""
    return np.concatenate([np.full(n, float(Kp)), np.full(n, float(Kv_ext)), np.full(n, float(Kv_ret)),
                           [float(u_max)]])
