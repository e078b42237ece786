r"""A real law to generate C from before the team's laws land: per-axis discrete PID.

The law is a textbook discrete PID per axis with derivative on the measurement
through a first-order filter, back-calculation anti-windup and output saturation
(Åström & Hägglund, *Advanced PID Control*, ISA 2006, §3.5 "Integrator windup",
eq. 3.16 back-calculation, and §13.3 discretisation by backward differences). For
axis :math:`i` with sample period :math:`h`:

.. math::

    e_k &= r_k - y_k \\
    D_k &= \frac{T_f}{T_f + h} D_{k-1} - \frac{K_d}{T_f + h}\,(y_k - y_{k-1}) \\
    v_k &= K_p e_k + I_k + D_k \\
    u_k &= \operatorname{sat}_{[-u_{max},\,u_{max}]}(v_k) \\
    I_{k+1} &= \operatorname{sat}_{[-u_{max},\,u_{max}]}
        \Bigl(I_k + K_i h\, e_k + \frac{h}{T_t}(u_k - v_k)\Bigr)

The state is :math:`x = (I, D, y_{k-1})` (3 n values), the parameters per axis are
:math:`(K_p, K_i, K_d, T_f, T_t, u_{max})` stored block-wise (all :math:`K_p`
first, ...). Guards keep the map finite for any finite parameter: :math:`T_f` is
clipped at 0, :math:`T_t` at :math:`h`, :math:`u_{max}` at 0. The status is
``SATURATED`` (1) when any :math:`|v_i| > u_{max,i}`, else ``OK``; the diagnostics
are :math:`(e, v)`.

:func:`demo_pid_trajectory` records a closed loop of the PID on a per-axis
velocity-servo plant (first-order valve/cylinder velocity response, exact ZOH
discretisation, seeded sensor noise and quantisation) so the generated C test
replays a trajectory with saturation, anti-windup and noise — the inputs a real
controller sees. The gains are hand-chosen for this codegen fixture so that the
step references saturate the command (they are not a tuned baseline).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.protocol import CasadiLaw, Status

__all__ = ["pid_axes_law", "demo_pid_trajectory", "PID_PARAM_BLOCKS"]

PID_PARAM_BLOCKS = ("kp", "ki", "kd", "tf_s", "tt_s", "umax")


def pid_axes_law(
    n_axes: int = 3,
    dt_s: float = 1e-3,
    *,
    kp: float = 200.0,  # [V/m]
    ki: float = 1000.0,  # [V/(m s)]
    kd: float = 2.0,  # [V s/m]
    tf_s: float = 0.002,  # [s] derivative filter time constant
    tt_s: float = 0.01,  # [s] anti-windup tracking time constant
    umax: float = 10.0,  # [V] valve command limit
    name: str = "pid_axes",
) -> CasadiLaw:
    """Build the per-axis PID with anti-windup and saturation as a :class:`CasadiLaw`.

    Parameters
    ----------
    n_axes : int
        Number of independent axes ``n``.
    dt_s : float
        Sample period ``h`` [s].
    kp, ki, kd, tf_s, tt_s, umax : float
        Default gains, applied to every axis (retunable per axis in ``p``).

    Returns
    -------
    CasadiLaw
        ``(x[3n], y[n], r[n], p[6n]) -> (u[n], x_next[3n], status, diag[2n])`` with
        ``p_names`` set (``kp_0``, ..., ``umax_{n-1}``).
    """
    n = int(n_axes)
    h = float(dt_s)
    x = ca.SX.sym("x", 3 * n)
    y = ca.SX.sym("y", n)
    r = ca.SX.sym("r", n)
    p = ca.SX.sym("p", 6 * n)
    I, D, y_prev = x[0:n], x[n : 2 * n], x[2 * n : 3 * n]
    Kp, Ki, Kd = p[0:n], p[n : 2 * n], p[2 * n : 3 * n]
    Tf = ca.fmax(p[3 * n : 4 * n], 0.0)
    Tt = ca.fmax(p[4 * n : 5 * n], h)
    umax_ = ca.fmax(p[5 * n : 6 * n], 0.0)
    e = r - y
    D_new = Tf / (Tf + h) * D - Kd / (Tf + h) * (y - y_prev)
    v = Kp * e + I + D_new
    u = ca.fmin(ca.fmax(v, -umax_), umax_)
    I_new = I + Ki * h * e + (h / Tt) * (u - v)
    I_new = ca.fmin(ca.fmax(I_new, -umax_), umax_)
    sat = ca.SX(0)
    for i in range(n):
        sat = ca.fmax(sat, ca.if_else(ca.fabs(v[i]) > umax_[i], 1, 0))
    status = sat * int(Status.SATURATED)
    f = ca.Function(
        name,
        [x, y, r, p],
        [u, ca.vertcat(I_new, D_new, y), status, ca.vertcat(e, v)],
        ["x", "y", "r", "p"],
        ["u", "x_next", "status", "diag"],
    )
    p0 = np.concatenate([np.full(n, v_) for v_ in (kp, ki, kd, tf_s, tt_s, umax)])

    def init(y0: np.ndarray) -> np.ndarray:
        return np.concatenate([np.zeros(2 * n), np.asarray(y0, dtype=float).reshape(n)])

    law = CasadiLaw(
        name,
        f,
        h,
        np.zeros(3 * n),
        p0,
        init=init,
        y_names=[f"pos_{i}_m" for i in range(n)],
        r_names=[f"pos_ref_{i}_m" for i in range(n)],
        u_names=[f"valve_{i}_V" for i in range(n)],
        diag_names=[f"e_{i}_m" for i in range(n)] + [f"v_unsat_{i}_V" for i in range(n)],
    )
    law.p_names = tuple(f"{b}_{i}" for b in PID_PARAM_BLOCKS for i in range(n))  # type: ignore[attr-defined]
    law.x_names = tuple(  # type: ignore[attr-defined]
        [f"integrator_{i}_V" for i in range(n)]
        + [f"derivative_{i}_V" for i in range(n)]
        + [f"y_prev_{i}_m" for i in range(n)]
    )
    return law


def demo_pid_trajectory(
    law: CasadiLaw, n_steps: int = 400, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    r"""Closed-loop measurements and references of ``law`` on a velocity-servo plant.

    Per axis the plant is :math:`\dot q = v`, :math:`\tau \dot v = K_v u - v`
    (valve-controlled cylinder velocity response, :math:`K_v = 0.1` m/(s V),
    :math:`\tau = 20` ms), discretised exactly with zero-order hold; the sensor adds
    Gaussian noise (std 2 µm) and 1 µm quantisation. The references are steps of
    ``0.02 (i+1)`` m at 50 ms plus a 2 Hz sine of 5 mm, which saturate the command.

    Returns
    -------
    Y, R : ndarray, shape (n_steps, n)
        Measurement fed to the law and reference at each step (seeded, ``seed``).
    """
    rng = np.random.default_rng(seed)
    n = law.nu
    h = law.dt_s
    Kv, tau = 0.1, 0.02  # [m/(s V)], [s]
    a = np.exp(-h / tau)
    q = np.zeros(n)  # [m]
    v = np.zeros(n)  # [m/s]
    t = np.arange(n_steps) * h
    R = np.zeros((n_steps, n))
    for i in range(n):
        R[:, i] = np.where(t >= 0.05, 0.02 * (i + 1), 0.0) + 0.005 * np.sin(2 * np.pi * 2.0 * t + i)
    Y = np.zeros((n_steps, n))

    def measure(q_: np.ndarray) -> np.ndarray:
        return np.round((q_ + rng.normal(0.0, 2e-6, n)) / 1e-6) * 1e-6

    y = measure(q)
    x = law.initial_state(y)
    p = law.default_params()
    for k in range(n_steps):
        Y[k] = y
        u, x, _ = law.step(x, y, R[k], p)
        # exact ZOH of the first-order velocity response, position by trapezoid of v
        v_next = a * v + (1 - a) * Kv * u
        q = q + 0.5 * h * (v + v_next)
        v = v_next
        y = measure(q)
    return Y, R
