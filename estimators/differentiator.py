r"""Numerical differentiation + first-order low-pass filtering (the seeds' method).

Seed 001 (Pi & Wang 2010, Section 4) and seed 000 obtain actuator velocity from the
measured lengths by differencing and low-pass filtering ("all measured signals are
processed through a low-pass filter"). Per actuator, at sample period :math:`T`
and cut-off :math:`\omega_c` [rad/s]:

.. math::

    \alpha = e^{-\omega_c T},\qquad
    \tilde v_k = \frac{q_k - q_{k-1}}{T},\qquad
    v_k = \alpha\, v_{k-1} + (1 - \alpha)\, \tilde v_k,

    \tilde a_k = \frac{v_k - v_{k-1}}{T},\qquad
    a_k = \alpha_a\, a_{k-1} + (1 - \alpha_a)\, \tilde a_k,

i.e. a backward difference followed by the exact ZOH discretisation of
:math:`\omega_c/(s + \omega_c)`. The velocity lags by about :math:`T/2 + 1/\omega_c`
at low frequency. :func:`lowpass_expr` is the same first-order filter for any signal
(pressures, forces). A non-finite length holds the filter state (status ``HELD``).

An alternative with a model of the noise is :mod:`optctl.estimators.kalman`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.protocol import CasadiLaw, Status

__all__ = ["lowpass_alpha", "lowpass_expr", "diff_lpf_expr", "build_differentiator_law"]


def lowpass_alpha(wc, dt_s: float):
    r""":math:`\alpha = e^{-\omega_c T}` (float or casadi)."""
    return float(np.exp(-wc * dt_s)) if isinstance(wc, (int, float)) else ca.exp(-wc * dt_s)


def lowpass_expr(y_prev_f, y, wc, dt_s: float):
    r"""One first-order low-pass step :math:`y^f_k = \alpha y^f_{k-1} + (1-\alpha) y_k`."""
    a = lowpass_alpha(wc, dt_s)
    return a * y_prev_f + (1 - a) * y


def diff_lpf_expr(state, q, wc_v, wc_a, dt_s: float):
    r"""Differentiate-and-filter step for ``n`` actuators (casadi expressions).

    Parameters
    ----------
    state : (3n,)
        ``[q_prev (n), v (n), a (n)]``.
    q : (n,)
        Lengths measured now [m].
    wc_v, wc_a : scalar
        Velocity and acceleration filter cut-offs [rad/s].

    Returns
    -------
    v (n) [m/s], a (n) [m/s^2], state_next (3n)
    """
    n = q.numel()
    q_prev, v_prev, a_prev = state[:n], state[n : 2 * n], state[2 * n :]
    v = lowpass_expr(v_prev, (q - q_prev) / dt_s, wc_v, dt_s)
    a = lowpass_expr(a_prev, (v - v_prev) / dt_s, wc_a, dt_s)
    return v, a, ca.vertcat(q, v, a)


def build_differentiator_law(n: int, dt_s: float, *, wc_v_rad_s: float = 2 * np.pi * 20,
                             wc_a_rad_s: float = 2 * np.pi * 10, name: str = "diff-lpf") -> CasadiLaw:
    r"""The differentiator over ``n`` actuators as a :class:`CasadiLaw`.

    ``y = q (n)`` [m], no reference, ``p = [wc_v, wc_a]`` [rad/s],
    ``u = [q (n), v (n), a (n)]``, state ``[q_prev, v, a]``.
    """
    if n < 1 or not dt_s > 0 or not wc_v_rad_s > 0 or not wc_a_rad_s > 0:
        raise ConfigError("build_differentiator_law: need n >= 1, dt_s > 0 and positive cut-offs")
    x = ca.SX.sym("x", 3 * n)
    y = ca.SX.sym("y", n)
    r = ca.SX.sym("r", 0)
    p = ca.SX.sym("p", 2)
    v, a, xn = diff_lpf_expr(x, y, p[0], p[1], dt_s)
    ok = 1
    for e in ca.vertsplit(y):
        ok = ok * (ca.fabs(e) < ca.inf)
    xn = ca.if_else(ok, xn, x)
    u = ca.if_else(ok, ca.vertcat(y, v, a), x)
    st = ca.if_else(ok, float(Status.OK), float(Status.HELD))
    f = ca.Function(name.replace("-", "_"), [x, y, r, p], [u, xn, st, ca.SX.zeros(0)],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

    def init(y0: np.ndarray) -> np.ndarray:
        y0 = np.asarray(y0, dtype=float).reshape(-1)[:n]
        return np.concatenate([np.where(np.isfinite(y0), y0, 0.0), np.zeros(2 * n)])

    return CasadiLaw(name, f, dt_s, np.zeros(3 * n), np.array([wc_v_rad_s, wc_a_rad_s]), init=init,
                     y_names=[f"q{i}" for i in range(n)],
                     u_names=[f"{s}{i}" for s in ("q", "v", "a") for i in range(n)])
