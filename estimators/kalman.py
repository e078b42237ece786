r"""Kalman filter for actuator velocity and acceleration from noisy, quantised lengths.

An alternative to the seeds' numerical differentiation + low-pass filter
(:mod:`optctl.estimators.differentiator`). Per actuator, a constant-acceleration model
driven by continuous white jerk of spectral density :math:`q_j` [m^2/s^5]:

.. math::

    x = [q,\ \dot q,\ \ddot q]^T,\quad
    x_{k+1} = F x_k + w_k,\quad
    F = \begin{bmatrix} 1 & T & T^2/2 \\ 0 & 1 & T \\ 0 & 0 & 1 \end{bmatrix},\quad
    Q = q_j \begin{bmatrix} T^5/20 & T^4/8 & T^3/6 \\ T^4/8 & T^3/3 & T^2/2 \\
        T^3/6 & T^2/2 & T \end{bmatrix},

    z_k = H x_k + \nu_k,\quad H = [1\ 0\ 0],\quad
    R = \sigma_q^2 + \Delta^2 / 12,

where :math:`\sigma_q` is the sensor noise and :math:`\Delta` the quantisation step (the
quantisation error is treated as white, uniform on :math:`[-\Delta/2, \Delta/2]`).

Two implementations with the same maths:

- :class:`KalmanVelocityEstimator` — a numpy :class:`~optctl.protocol.Controller` using
  ``filterpy.kalman.KalmanFilter`` (imported lazily); state = means and covariances.
- :func:`build_kalman_law` / :func:`kalman_expr` — the same time-varying filter (Joseph
  form, as filterpy) as a ``casadi.Function``, code-generatable; or the steady-state
  filter with the gain from the discrete algebraic Riccati equation
  (:func:`steady_state_gain`).

Step order at sample :math:`k`: predict from :math:`k-1`, update with :math:`z_k`, output
the posterior :math:`\hat x_{k|k}`. A non-finite measurement skips the update
(prediction only, status ``HELD``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.protocol import CasadiLaw, Controller, Status, StepInfo

__all__ = [
    "const_accel_model",
    "measurement_variance",
    "steady_state_gain",
    "kalman_expr",
    "build_kalman_law",
    "KalmanVelocityEstimator",
]


def const_accel_model(dt_s: float, q_jerk) -> tuple[np.ndarray, object]:
    """``(F, Q)`` of the constant-acceleration model; ``Q`` scales with ``q_jerk`` (float or casadi)."""
    T = dt_s
    F = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    Q0 = np.array(
        [[T**5 / 20, T**4 / 8, T**3 / 6], [T**4 / 8, T**3 / 3, T**2 / 2], [T**3 / 6, T**2 / 2, T]]
    )
    return F, q_jerk * Q0


def measurement_variance(sigma_m: float, quant_m: float) -> float:
    """:math:`R = \\sigma^2 + \\Delta^2/12` [m^2] for noise ``sigma_m`` and quantisation step ``quant_m``."""
    return float(sigma_m) ** 2 + float(quant_m) ** 2 / 12.0


def steady_state_gain(dt_s: float, q_jerk: float, R_m2: float) -> np.ndarray:
    """Steady-state Kalman gain ``K`` (3,) of the posterior update (from the DARE)."""
    from scipy.linalg import solve_discrete_are

    F, Q = const_accel_model(dt_s, q_jerk)
    H = np.array([[1.0, 0.0, 0.0]])
    P = solve_discrete_are(F.T, H.T, Q, np.array([[R_m2]]))  # prior covariance
    S = H @ P @ H.T + R_m2
    return (P @ H.T / S).reshape(3)


def kalman_expr(xhat, Pflat, z, q_jerk, R, dt_s: float):
    r"""One time-varying filter step for one actuator (casadi expressions).

    Parameters
    ----------
    xhat : (3,)
        Posterior mean at k-1.
    Pflat : (9,)
        Posterior covariance at k-1, column-major.
    z : scalar
        Length measured at k [m]; non-finite -> prediction only.
    q_jerk, R : scalar
        Jerk spectral density [m^2/s^5], measurement variance [m^2].

    Returns
    -------
    x_post (3,), P_post_flat (9,), ok (1 if the update was done)
    """
    F, Q = const_accel_model(dt_s, q_jerk)
    F = ca.DM(F)
    P = ca.reshape(Pflat, 3, 3)
    xp = F @ xhat
    Pp = F @ P @ F.T + Q
    H = ca.DM([[1.0, 0.0, 0.0]])
    S = Pp[0, 0] + R
    K = Pp[:, 0] / S
    ok = ca.fabs(z) < ca.inf
    zs = ca.if_else(ok, z, 0.0)
    x_post = xp + K * (zs - xp[0])
    IKH = ca.DM.eye(3) - K @ H
    P_post = IKH @ Pp @ IKH.T + R * (K @ K.T)  # Joseph form (as filterpy)
    x_post = ca.if_else(ok, x_post, xp)
    P_post = ca.if_else(ok, ca.reshape(P_post, 9, 1), ca.reshape(Pp, 9, 1))
    return x_post, P_post, ok


def build_kalman_law(
    n: int,
    dt_s: float,
    *,
    q_jerk: float = 1.0,
    R_m2: float = 1e-10,
    steady_state: bool = False,
    P0_diag: tuple[float, float, float] = (1e-8, 1e-4, 1e-2),
    name: str = "kalman",
) -> CasadiLaw:
    r"""The per-actuator Kalman filter over ``n`` actuators as a :class:`CasadiLaw`.

    ``y = q (n)`` [m], no reference, ``u = [q_hat (n), v_hat (n), a_hat (n)]``.

    - ``steady_state=False``: state ``[x (3n), P (9n)]``, ``p = [q_jerk, R]`` retunable.
    - ``steady_state=True``: state ``x (3n)``, gain from :func:`steady_state_gain` at the
      given ``q_jerk, R_m2`` (fixed at build time; ``p`` is empty).
    """
    if n < 1 or not dt_s > 0 or not q_jerk > 0 or not R_m2 > 0:
        raise ConfigError("build_kalman_law: need n >= 1, dt_s > 0, q_jerk > 0, R_m2 > 0")
    F, _ = const_accel_model(dt_s, 1.0)
    y = ca.SX.sym("y", n)
    r = ca.SX.sym("r", 0)
    qs, vs, as_, xn, oks = [], [], [], [], []
    if steady_state:
        K = steady_state_gain(dt_s, q_jerk, R_m2)
        x = ca.SX.sym("x", 3 * n)
        p = ca.SX.sym("p", 0)
        for i in range(n):
            xi = x[3 * i : 3 * i + 3]
            xp = ca.DM(F) @ xi
            ok = ca.fabs(y[i]) < ca.inf
            xpost = ca.if_else(ok, xp + ca.DM(K) * (ca.if_else(ok, y[i], 0.0) - xp[0]), xp)
            xn.append(xpost)
            oks.append(ok)
            qs.append(xpost[0]); vs.append(xpost[1]); as_.append(xpost[2])
        x0 = np.zeros(3 * n)
        p0 = np.zeros(0)
    else:
        x = ca.SX.sym("x", 12 * n)
        p = ca.SX.sym("p", 2)
        Ps = []
        for i in range(n):
            xpost, Ppost, ok = kalman_expr(x[3 * i : 3 * i + 3], x[3 * n + 9 * i : 3 * n + 9 * i + 9],
                                           y[i], p[0], p[1], dt_s)
            xn.append(xpost)
            Ps.append(Ppost)
            oks.append(ok)
            qs.append(xpost[0]); vs.append(xpost[1]); as_.append(xpost[2])
        xn = xn + Ps
        P0 = np.diag(P0_diag).reshape(-1, order="F")
        x0 = np.concatenate([np.zeros(3 * n), np.tile(P0, n)])
        p0 = np.array([q_jerk, R_m2])
    allok = 1
    for o in oks:
        allok = allok * o
    st = ca.if_else(allok, float(Status.OK), float(Status.HELD))
    u = ca.vertcat(*qs, *vs, *as_)
    f = ca.Function(name.replace("-", "_"), [x, y, r, p], [u, ca.vertcat(*xn), st, ca.SX.zeros(0)],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    nx = x.numel()

    def init(y0: np.ndarray) -> np.ndarray:
        s = x0.copy()
        y0 = np.asarray(y0, dtype=float).reshape(-1)[:n]
        s[0 : 3 * n : 3] = np.where(np.isfinite(y0), y0, 0.0)
        return s[:nx]

    return CasadiLaw(name, f, dt_s, x0, p0, init=init,
                     y_names=[f"q{i}" for i in range(n)],
                     u_names=[f"q_hat{i}" for i in range(n)] + [f"v_hat{i}" for i in range(n)]
                     + [f"a_hat{i}" for i in range(n)])


class KalmanVelocityEstimator(Controller):
    r"""The per-actuator constant-acceleration Kalman filter, with ``filterpy`` inside.

    ``y = q (n)`` [m], output ``[q_hat (n), v_hat (n), a_hat (n)]``,
    state ``[x (3n), P (9n, column-major per actuator)]``, ``p = [q_jerk, R]``.
    The filterpy object is only a calculator: the means and covariances live in the
    explicit state, so :meth:`step` is a pure function of its arguments.

    Parameters
    ----------
    n : int
        Number of actuators.
    dt_s : float
        Sample period [s].
    q_jerk : float
        Jerk spectral density [m^2/s^5].
    R_m2 : float
        Measurement variance [m^2] (see :func:`measurement_variance`).
    P0_diag : tuple
        Initial covariance diagonal [m^2, (m/s)^2, (m/s^2)^2].
    """

    def __init__(self, n: int, dt_s: float, *, q_jerk: float = 1.0, R_m2: float = 1e-10,
                 P0_diag: tuple[float, float, float] = (1e-8, 1e-4, 1e-2), name: str = "kalman-filterpy") -> None:
        from filterpy.kalman import KalmanFilter

        if n < 1 or not dt_s > 0 or not q_jerk > 0 or not R_m2 > 0:
            raise ConfigError("KalmanVelocityEstimator: need n >= 1, dt_s > 0, q_jerk > 0, R_m2 > 0")
        self.name = name
        self.dt_s = float(dt_s)
        self.n = n
        self.nx, self.ny, self.nr, self.nu, self.np_ = 12 * n, n, 0, 3 * n, 2
        self._p0 = np.array([q_jerk, R_m2], dtype=float)
        self._P0 = np.diag(P0_diag).astype(float)
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.F, _ = const_accel_model(dt_s, 1.0)
        kf.H = np.array([[1.0, 0.0, 0.0]])
        self._kf = kf
        self.y_names = tuple(f"q{i}" for i in range(n))
        self.u_names = tuple(f"{s}{i}" for s in ("q_hat", "v_hat", "a_hat") for i in range(n))

    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        s = np.zeros(self.nx)
        if y0 is not None:
            y0 = np.asarray(y0, dtype=float).reshape(-1)[: self.n]
            s[0 : 3 * self.n : 3] = np.where(np.isfinite(y0), y0, 0.0)
        s[3 * self.n :] = np.tile(self._P0.reshape(-1, order="F"), self.n)
        return s

    def default_params(self) -> np.ndarray:
        return self._p0.copy()

    def step(self, state, y, ref, params=None):
        p = self._p0 if params is None else np.asarray(params, dtype=float)
        n = self.n
        kf = self._kf
        _, kf.Q = const_accel_model(self.dt_s, float(p[0]))
        kf.R = np.array([[float(p[1])]])
        state = np.asarray(state, dtype=float)
        y = np.asarray(y, dtype=float).reshape(-1)
        new = np.empty_like(state)
        status = Status.OK
        for i in range(n):
            kf.x = state[3 * i : 3 * i + 3].reshape(3, 1).copy()
            kf.P = state[3 * n + 9 * i : 3 * n + 9 * i + 9].reshape(3, 3, order="F").copy()
            kf.predict()
            if np.isfinite(y[i]):
                kf.update(np.array([[y[i]]]))
            else:
                status = Status.HELD
            new[3 * i : 3 * i + 3] = np.asarray(kf.x).reshape(3)
            new[3 * n + 9 * i : 3 * n + 9 * i + 9] = np.asarray(kf.P).reshape(-1, order="F")
        xs = new[: 3 * n].reshape(n, 3)
        u = np.concatenate([xs[:, 0], xs[:, 1], xs[:, 2]])
        return u, new, StepInfo(int(status), np.zeros(0))
