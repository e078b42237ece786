r"""Seed-001 baselines: P with velocity feed-forward, and PID with anti-windup (joint space).

Pi & Wang (2010), Section 4, compare the observer-based cascade with "a P with speed
feed forward controller" and "a conventional PID controller". Both act per leg on the
length error :math:`e = q_d - q` and command the valve directly:

.. math::

    \text{P-FF:}\quad u = \mathrm{sat}_{u_{max}}(K_p e + K_v \dot q_d),

    \text{PID:}\quad u = \mathrm{sat}_{u_{max}}\!\Big(K_p e + K_i\!\int e\,dt
        + K_d \tfrac{d}{dt}\mathrm{LPF}_{T_f}(e)\Big),

with the integral protected by back-calculation anti-windup (tracking time
:math:`T_t`). A valve-controlled cylinder is a velocity source
(:math:`\dot x_L \approx k_q\sqrt{\Delta p}\,u / A`), so :math:`K_v \dot q_d` is the
flow the reference needs. Both are the foundation's
:func:`optctl.laws.pid.joint_pid_law` (one CasADi step, explicit state
``[I, D, e_prev, u_prev]``, non-finite inputs hold the previous command with status
``E_NONFINITE``) restricted to the gains each baseline has; the gains are found by
:mod:`optctl.tuning`, never by hand.
"""

from __future__ import annotations

import numpy as np

from optctl.laws.pid import joint_pid_law, pid_params
from optctl.protocol import CasadiLaw

__all__ = ["p_ff_law", "p_ff_params", "pid_law", "pid_baseline_params"]


def p_ff_law(n: int = 6, dt_s: float = 0.002, *, Kp: float = 20.0, Kv: float = 3.0,
             u_max: float = 1.0, name: str = "p-ff") -> CasadiLaw:
    """P + velocity feed-forward per leg; ``Kp`` [1/m], ``Kv`` [s/m] (normalised command)."""
    return joint_pid_law(n, dt_s, Kp=Kp, Ki=0.0, Kd=0.0, Kv=Kv, u_max=u_max, name=name.replace("-", "_"))


def p_ff_params(n: int, Kp: float, Kv: float, u_max: float = 1.0) -> np.ndarray:
    """Parameter vector of :func:`p_ff_law` (equal gains on every leg)."""
    return pid_params(n, Kp, 0.0, 0.0, Kv, u_max=u_max)


def pid_law(n: int = 6, dt_s: float = 0.002, *, Kp: float = 20.0, Ki: float = 10.0, Kd: float = 0.05,
            Tf_s: float = 0.005, Tt_s: float = 0.05, u_max: float = 1.0, name: str = "pid") -> CasadiLaw:
    """Conventional PID per leg with filtered derivative and back-calculation anti-windup."""
    return joint_pid_law(n, dt_s, Kp=Kp, Ki=Ki, Kd=Kd, Kv=0.0, Tf_s=Tf_s, Tt_s=Tt_s, u_max=u_max, name=name)


def pid_baseline_params(n: int, Kp: float, Ki: float, Kd: float, Tf_s: float = 0.005, Tt_s: float = 0.05,
                        u_max: float = 1.0) -> np.ndarray:
    """Parameter vector of :func:`pid_law` (equal gains on every leg, no feed-forward)."""
    return pid_params(n, Kp, Ki, Kd, 0.0, Tf_s=Tf_s, Tt_s=Tt_s, u_max=u_max)
