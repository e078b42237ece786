r"""Nonlinear disturbance observer (DOB) of a hydraulic actuator, acceleration-free form.

Pi & Wang, *Observer-based cascade control of a 6-DOF parallel hydraulic manipulator
in joint space coordinate*, Mechatronics 20 (2010) 648-655, Section 3.1, eqs. (12)-(25);
signs restated in ``shared/docs/seed-equations.md`` section 001 **[R]**.

The piston force balance (eq. 11) :math:`F_p = A_1 P_1 - A_2 P_2 = m \ddot x_L + F_d`
lumps payload, coupling, friction and gravity into :math:`F_d`. The ideal observer

.. math::

    \dot{\hat F}_d = k_o (F_d - \hat F_d) = k_o (F_p - m \ddot x_L - \hat F_d)

needs the acceleration. With the auxiliary variable
:math:`\lambda = \hat F_d - p(\dot x_L)`, :math:`p = c\,\dot x_L`, :math:`c = -k_o m`
(eqs. 18-25) the acceleration cancels:

.. math::

    \dot\lambda = -k_o \lambda - k_o p + k_o F_p, \qquad
    \hat F_d = \lambda + p
    \;\Rightarrow\; \dot e_d = -k_o e_d \quad (\dot F_d = 0),

and :math:`V = m e_d^2` gives :math:`\dot V = -2 k_o m e_d^2 \le 0` (eqs. 26-28).

Discretisation (sample period :math:`T`, inputs held over the period, ZOH)
-------------------------------------------------------------------------
The :math:`\lambda` dynamics are linear with input :math:`u_\lambda = F_p - c\,\dot x_L`;
its exact ZOH discretisation is

.. math::

    \lambda_{k+1} = a\,\lambda_k + (1 - a)\,(F_{p,k} - c_d v_k), \qquad a = e^{-k_o T},

with the *matched* gain :math:`c_d = -m (1 - a)/T` (:math:`\to -k_o m` as
:math:`T \to 0`) in place of :math:`c`. Then
:math:`\hat F_{d,k+1} = a \hat F_{d,k} + (1-a)\,[F_{p,k} - m (v_{k+1}-v_k)/T]`: for a
force held over each period (constant acceleration) and constant :math:`F_d` the
error obeys exactly :math:`e_{d,k+1} = a\,e_{d,k}`, the sampled :math:`e^{-k_o t}`. With
plain :math:`c = -k_o m` the acceleration term would be mis-weighted by
:math:`k_o T/(1 - a) - 1 \approx k_o T / 2` (6 % at :math:`k_o = 60`, 500 Hz).

The estimate output at step :math:`k` is :math:`\hat F_{d,k} = \lambda_k + c_d v_k` (uses
the velocity measured now; :math:`\lambda_k` holds information up to :math:`k-1`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.protocol import CasadiLaw, Status

__all__ = ["dob_gains", "dob_expr", "build_dob_law"]


def dob_gains(ko, m, dt_s: float):
    r"""Discrete observer constants :math:`(a, c_d)` for gain ``ko`` [1/s] and mass ``m`` [kg].

    Works on floats and casadi expressions.
    """
    if isinstance(ko, (int, float)):
        a = float(np.exp(-ko * dt_s))
    else:
        a = ca.exp(-ko * dt_s)
    c_d = -m * (1 - a) / dt_s
    return a, c_d


def dob_expr(lam, Fp, v, ko, m, dt_s: float):
    r"""One observer step as expressions: ``(Fd_hat_k, lambda_{k+1})``.

    Parameters
    ----------
    lam : casadi SX/MX or float, shape (n,)
        Auxiliary state :math:`\lambda_k` [N].
    Fp : shape (n,)
        Measured net fluid force :math:`A_1 P_1 - A_2 P_2` [N].
    v : shape (n,)
        Estimated piston velocity :math:`\dot x_L` [m/s].
    ko : scalar
        Observer gain [1/s] (error time constant :math:`1/k_o`).
    m : scalar or shape (n,)
        Design moving mass of the piston model [kg].
    dt_s : float
        Sample period [s].
    """
    a, c_d = dob_gains(ko, m, dt_s)
    Fd_hat = lam + c_d * v
    lam_next = a * lam + (1 - a) * (Fp - c_d * v)
    return Fd_hat, lam_next


def build_dob_law(n: int, dt_s: float, *, ko: float = 60.0, m_kg: float | np.ndarray = 1.0,
                  name: str = "dob") -> CasadiLaw:
    r"""The observer as a stand-alone step-protocol law over ``n`` actuators.

    ``y = [v (n) m/s, Fp (n) N]``, no reference, ``p = [ko, m_1..m_n]``,
    output ``u = Fd_hat (n)`` [N], state ``lambda (n)`` [N]. Non-finite inputs hold the
    state, output the last consistent estimate :math:`\lambda_k` and report
    ``E_NONFINITE``.

    Parameters
    ----------
    n : int
        Number of actuators.
    dt_s : float
        Sample period [s].
    ko : float
        Default observer gain [1/s] (paper: 60).
    m_kg : float or array
        Default design mass per actuator [kg].
    """
    if n < 1 or not dt_s > 0 or not ko > 0:
        raise ConfigError(f"build_dob_law: need n >= 1, dt_s > 0, ko > 0; got {n}, {dt_s}, {ko}")
    x = ca.SX.sym("x", n)
    y = ca.SX.sym("y", 2 * n)
    r = ca.SX.sym("r", 0)
    p = ca.SX.sym("p", 1 + n)
    v, Fp = y[:n], y[n:]
    ko_s, m = p[0], p[1:]
    Fd_hat, lam_next = dob_expr(x, Fp, v, ko_s, m, dt_s)
    ok = 1
    for e in ca.vertsplit(ca.vertcat(x, y, p)):
        ok = ok * (ca.fabs(e) < ca.inf)
    u = ca.if_else(ok, Fd_hat, x)
    xn = ca.if_else(ok, lam_next, x)
    st = ca.if_else(ok, float(Status.OK), float(Status.E_NONFINITE))
    f = ca.Function(name.replace("-", "_"), [x, y, r, p], [u, xn, st, ca.SX.zeros(0)],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    m_arr = np.broadcast_to(np.asarray(m_kg, dtype=float), (n,)).copy()
    p0 = np.concatenate([[ko], m_arr])

    def init(y0: np.ndarray) -> np.ndarray:
        # start with Fd_hat = measured Fp (system at rest): lambda_0 = Fp_0 - c_d v_0
        _, c_d = dob_gains(float(ko), m_arr, dt_s)
        return np.asarray(y0[n:] - c_d * y0[:n], dtype=float)

    return CasadiLaw(name, f, dt_s, np.zeros(n), p0, init=init,
                     y_names=[f"v{i}" for i in range(n)] + [f"Fp{i}" for i in range(n)],
                     u_names=[f"Fd_hat{i}" for i in range(n)])
