r"""Synchronous cross-coupled cascade control of a 6-leg hydraulic platform (seed 000).

Pi, Wang & Gu, *J. Cent. South Univ. Technol.* 18 (2011) 1554–1562, Sect. 3.2. The
extraction lost the formulas of Eqs. (20)–(38); the forms below are reconstructed
from the text's description and derived here so that the stability argument can be
written down (full derivation: ``docs/synchronous.md``).

Synchronisation errors (Eqs. 20–25 [R])
---------------------------------------
Goal :math:`q_1/q_{1d} = \dots = q_6/q_{6d}`. With :math:`e = q - q_d` and
:math:`a_i = 1/q_{id}`, the first-order expansion of the neighbour ratios gives

.. math::

    \varepsilon_i = 2 a_i e_i - a_{i-1} e_{i-1} - a_{i+1} e_{i+1}, \qquad
    \varepsilon = T e, \quad T = \mathcal{L}\,D(t), \quad D = \operatorname{diag}(a),

where :math:`\mathcal{L} = 2I - P - P^\top` is the Laplacian of the 6-cycle
(:math:`P` the cyclic shift). :math:`T e = 0` iff :math:`D e \propto \mathbf 1`, i.e.
exactly when the ratios :math:`q_i/q_{id}` are equal. :math:`T` varies with the
reference: :math:`\dot T = \mathcal L \dot D`, :math:`\dot a_i = -\dot q_{id}/q_{id}^2`,
:math:`\ddot a_i = -\ddot q_{id}/q_{id}^2 + 2\dot q_{id}^2/q_{id}^3`.

Coupled error and sliding variable (Eqs. 26–28 [R])
---------------------------------------------------
With :math:`z = \int_0^t \varepsilon\,d\tau` (:math:`\dot z = \varepsilon`),

.. math::

    E &= e + \beta T^\top z, \\
    \dot E &= \dot e + \beta\,(\dot T^\top z + T^\top T e), \\
    \ddot E &= \ddot e + \beta N, \quad
    N = \ddot T^\top z + 2 \dot T^\top T e + T^\top \dot T e + T^\top T \dot e, \\
    s &= \dot E + \Lambda E, \qquad \dot s = \ddot q - \ddot q_r, \quad
    \ddot q_r = \ddot q_d - \beta N - \Lambda \dot E .

Desired actuator force (Eq. 29 [R])
-----------------------------------
Each leg: piston/rod mass :math:`m_p` driven by the net fluid force :math:`F` and
loaded by the force :math:`F_{p}` it exerts on the platform,
:math:`m_p \ddot q = F - F_p`; platform :math:`M \ddot X + C\dot X + G = J^\top F_p`
(:math:`J = \partial q/\partial X`). The law is

.. math::

    F_d = m_p \ddot q_r + \hat F_{p} - K_1 s - K_2 E,
    \qquad
    \hat F_{p} = J^{-\top}\bigl(M \ddot X_r + C \dot X + G\bigr),\;
    \ddot X_r = J^{-1}(\ddot q_r - \dot J \dot X),

with :math:`M, C, G, J` evaluated along the desired motion :math:`(X_d, \dot X_d)`
(``fip="desired"``, default) or along the measured one, :math:`\hat X` from
forward kinematics of the measured legs (Newton steps from :math:`X_d`) and
:math:`\dot{\hat X} = J^{-1}\dot{\hat q}` (``fip="measured"``). :math:`K_2 E` is the
synchronisation feedback: its part :math:`K_2 \beta T^\top z` feeds the integrated
synchronisation error of each leg and its two neighbours back into every leg.

Stability (ideal force source :math:`F = F_d`). With ``fip="measured"`` the platform
reaction is :math:`F_p = M_q(q)\ddot q + h_q(q,\dot q)` (:math:`M_q = J^{-\top} M J^{-1}`)
and the law evaluates the same terms with :math:`\ddot q_r`, so
:math:`(m_p I + M_q)\dot s = -K_1 s - K_2 E`. With
:math:`V = \tfrac12 s^\top (m_p I + M_q) s + \tfrac12 K_2 E^\top E`,

.. math::

    \dot V = -s^\top\bigl(K_1 I - \tfrac12 \dot M_q\bigr)s - K_2 \Lambda\,E^\top E
          \le -(K_1 - \tfrac12 \mu \bar v)\,\|s\|^2 - K_2\Lambda\|E\|^2 ,

(:math:`\|\dot M_q\| \le \mu \|\dot q\| \le \mu\bar v` on the operating set), so
:math:`s, E \in L_2 \cap L_\infty`, :math:`\dot s, \dot E` bounded and Barbalat gives
:math:`s \to 0`, :math:`E \to 0`. Then :math:`TE = \varepsilon + \beta T T^\top z`, i.e.
:math:`\dot z = -\beta T T^\top z + T E`; :math:`z` stays in
:math:`\operatorname{range}\mathcal L` where :math:`T T^\top = \mathcal L D^2 \mathcal L
\succeq a_{min}^2 \lambda_2(\mathcal L)^2 I` (:math:`\lambda_2 = 1` for the 6-cycle), so
:math:`z \to 0`, :math:`\varepsilon = \dot z \to 0` and :math:`e = E - \beta T^\top z \to 0`.
With ``fip="desired"`` the mismatch :math:`M_q(q)\ddot q_r - M_q(q_d)\ddot q_r +
h_q(q,\dot q) - h_q(q_d,\dot q_d)` is Lipschitz in :math:`(e,\dot e)` and vanishes at
zero error, so the same :math:`V` proves local exponential convergence for gains that
dominate it. After the fast transient of :math:`E`, :math:`z` relaxes at rates
:math:`\beta a^2 \lambda_k(\mathcal L)^2` (slowest ~0.06 1/s for :math:`\beta = 0.2`
m^2/s); a constant leg disturbance leaves :math:`E_{ss} \ne 0` but
:math:`\varepsilon_{ss} = \dot z = 0` (integral action on the synchronisation error).
The paper's piston-only version (:math:`F_p` known,
:math:`V_i = \frac12 m_i s_i^2 + \dots`) is the special case :math:`M_q = 0`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError

__all__ = [
    "cyclic_laplacian",
    "sync_matrices",
    "coupled_error",
    "coupled_error_function",
    "SyncGains",
    "PAPER_GAINS",
    "joint_reference_function",
    "outer_force_expr",
    "outer_force_function",
    "sync_error_length",
]


def cyclic_laplacian(n: int = 6) -> np.ndarray:
    r"""Laplacian :math:`\mathcal L = 2I - P - P^\top` of the n-cycle (neighbours i±1 mod n)."""
    if n < 3:
        raise ConfigError(f"cyclic synchronisation needs n >= 3 actuators, got {n}")
    L = 2.0 * np.eye(n)
    for i in range(n):
        L[i, (i + 1) % n] -= 1.0
        L[i, (i - 1) % n] -= 1.0
    return L


def sync_matrices(qd, qd_dot, qd_ddot):
    r"""Synchronisation matrix :math:`T = \mathcal L\,\mathrm{diag}(1/q_d)` and its time derivatives.

    Parameters
    ----------
    qd, qd_dot, qd_ddot : casadi SX/MX or array, shape (n,)
        Desired leg lengths [m] and their first two time derivatives.

    Returns
    -------
    T, T_dot, T_ddot : same type, (n, n)
        :math:`T`, :math:`\dot T`, :math:`\ddot T` [1/m, 1/(m s), 1/(m s^2)].
    """
    numeric = not isinstance(qd, (ca.SX, ca.MX, ca.DM))
    if numeric:
        qd, qd_dot, qd_ddot = (np.asarray(v, dtype=float).reshape(-1) for v in (qd, qd_dot, qd_ddot))
    n = qd.shape[0]
    L = cyclic_laplacian(n)
    a = 1.0 / qd
    a_dot = -qd_dot / qd**2
    a_ddot = -qd_ddot / qd**2 + 2.0 * qd_dot**2 / qd**3
    if numeric:
        return L * a[None, :], L * a_dot[None, :], L * a_ddot[None, :]
    Lc = ca.DM(L)
    return Lc @ ca.diag(a), Lc @ ca.diag(a_dot), Lc @ ca.diag(a_ddot)


def coupled_error(e, e_dot, z, qd, qd_dot, qd_ddot, beta, Lam) -> dict[str, Any]:
    r"""Synchronisation error, coupled error, its derivatives and the sliding variable.

    Parameters
    ----------
    e, e_dot : (n,)
        Leg tracking error :math:`q - q_d` [m] and its rate [m/s].
    z : (n,)
        :math:`\int \varepsilon\, dt` [s] (dimensionless error integrated over time).
    qd, qd_dot, qd_ddot : (n,)
        Desired leg lengths and derivatives.
    beta, Lam : scalar
        Coupling gain :math:`\beta` [m^2/s] (so that :math:`\beta T^\top z` is a length;
        the paper quotes 0.2) and surface slope :math:`\Lambda` [1/s].

    Returns
    -------
    dict
        ``eps`` (:math:`Te`), ``E``, ``E_dot``, ``N`` (:math:`\ddot E = \ddot e + \beta N`),
        ``s`` and ``T``.
    """
    T, Td, Tdd = sync_matrices(qd, qd_dot, qd_ddot)
    eps = T @ e
    E = e + beta * (T.T @ z)
    E_dot = e_dot + beta * (Td.T @ z + T.T @ eps)
    N = Tdd.T @ z + 2.0 * (Td.T @ eps) + T.T @ (Td @ e) + T.T @ (T @ e_dot)
    s = E_dot + Lam * E
    return {"eps": eps, "E": E, "E_dot": E_dot, "N": N, "s": s, "T": T}


def coupled_error_function(n: int = 6) -> ca.Function:
    """``coupled_error`` as a ``casadi.Function`` ``(e, e_dot, z, qd, qd_dot, qd_ddot, beta, Lam)``."""
    e, ed, z, qd, qdd, qddd = (ca.SX.sym(nm, n) for nm in ("e", "e_dot", "z", "qd", "qd_dot", "qd_ddot"))
    beta, lam = ca.SX.sym("beta"), ca.SX.sym("Lam")
    out = coupled_error(e, ed, z, qd, qdd, qddd, beta, lam)
    names = ["eps", "E", "E_dot", "N", "s"]
    return ca.Function(
        "coupled_error",
        [e, ed, z, qd, qdd, qddd, beta, lam],
        [out[k] for k in names],
        ["e", "e_dot", "z", "qd", "qd_dot", "qd_ddot", "beta", "Lam"],
        names,
    )


def sync_error_length(eps: np.ndarray, qd: np.ndarray) -> np.ndarray:
    r"""Synchronisation error scaled back to length, :math:`\varepsilon_i q_{id}` [m].

    :math:`\varepsilon_i q_{id} = 2e_i - (q_{id}/q_{i-1,d}) e_{i-1} - (q_{id}/q_{i+1,d}) e_{i+1}`.
    """
    return np.asarray(eps) * np.asarray(qd)


@dataclass(frozen=True)
class SyncGains:
    """Outer-loop gains (all legs equal, the paper's ``diag{.}``).

    Attributes
    ----------
    beta : coupling gain on :math:`T^\\top\\int\\varepsilon` [m^2/s]
    Lam : sliding-surface slope [1/s]
    K1 : sliding feedback [N s/m]
    K2 : coupled-error feedback [N/m]
    k_inner : force-loop gain [1/s] (seed-001 inner loop)
    """

    beta: float
    Lam: float
    K1: float
    K2: float
    k_inner: float

    def vector(self) -> np.ndarray:
        return np.array([self.beta, self.Lam, self.K1, self.K2, self.k_inner], dtype=float)

    @staticmethod
    def names() -> tuple[str, ...]:
        return ("beta", "Lam", "K1", "K2", "k_inner")


#: Gains printed in the paper (hardware units unknown; only a starting point).
PAPER_GAINS = SyncGains(beta=0.2, Lam=0.5, K1=6.0, K2=10.0, k_inner=20.0)


def joint_reference_function(platform) -> ca.Function:
    r"""``(Xd, Xd_dot, Xd_ddot) -> (qd, qd_dot, qd_ddot)`` through the platform's IK.

    :math:`q_d = \mathrm{ik}(X_d)`, :math:`\dot q_d = J \dot X_d`,
    :math:`\ddot q_d = J \ddot X_d + \dot J \dot X_d` with
    :math:`\dot J \dot X = \partial (J \dot X)/\partial X \cdot \dot X`.
    """
    X, Xd, Xdd = ca.SX.sym("X", 6), ca.SX.sym("X_dot", 6), ca.SX.sym("X_ddot", 6)
    q = platform.ik(X)
    J = platform.jacobian(X)[0]
    qd = J @ Xd
    jdx = ca.jtimes(qd, X, Xd)
    return ca.Function(
        "joint_reference",
        [X, Xd, Xdd],
        [q, qd, J @ Xdd + jdx],
        ["X", "X_dot", "X_ddot"],
        ["q", "q_dot", "q_ddot"],
    )


def _jdot_xdot_function(platform) -> ca.Function:
    r"""``(X, Xdot) -> \dot J \dot X = \partial(J\dot X)/\partial X\,\dot X`` (pose-rate Jacobian)."""
    Xs, Vs = ca.SX.sym("X", 6), ca.SX.sym("V", 6)
    return ca.Function("jdot_xdot", [Xs, Vs], [ca.jtimes(platform.jacobian(Xs)[0] @ Vs, Xs, Vs)])


def _fk_newton(platform, q, X0, iters: int):
    """Forward kinematics by ``iters`` Newton steps from ``X0`` (symbolic, fixed count)."""
    X = X0
    for _ in range(iters):
        J = platform.jacobian(X)[0]
        X = X - ca.solve(J, platform.ik(X) - q)
    return X


def outer_force_expr(
    platform,
    m_piston_kg: float,
    q,
    q_dot,
    z,
    Xd,
    Xd_dot,
    Xd_ddot,
    gains,
    *,
    fip: str = "desired",
    fk_iters: int = 2,
    g_m_s2: float = 9.81,
) -> dict[str, Any]:
    r"""Desired leg forces of the synchronous outer loop (symbolic).

    Parameters
    ----------
    platform : object with casadi Functions ``ik``, ``jacobian``, ``dynamics``, ``legs``
        (see :mod:`optctl.models.stewart`).
    m_piston_kg : float
        Moving piston + rod mass per leg that the platform dynamics does not hold
        (0 when the platform model already lumps it at the joints).
    q, q_dot : (6,)
        Measured (filtered) leg lengths [m] and estimated rates [m/s].
    z : (6,)
        :math:`\int\varepsilon\,dt` (law state).
    Xd, Xd_dot, Xd_ddot : (6,)
        Desired pose and derivatives.
    gains : sequence ``(beta, Lam, K1, K2)`` of scalars.
    fip : {"desired", "measured"}
        Where the platform dynamics is evaluated (see module docstring).
    fk_iters : int
        Newton steps of the symbolic forward kinematics (``fip="measured"``).
    g_m_s2 : float
        Gravity on the piston mass along the leg axis.

    Returns
    -------
    dict with ``Fd`` (N), ``Fip``, ``s``, ``E``, ``eps``, ``e``, ``qd``, ``qd_dot``,
    ``qr_ddot``.
    """
    if fip not in ("desired", "measured"):
        raise ConfigError(f"fip must be 'desired' or 'measured', got {fip!r}")
    beta, Lam, K1, K2 = gains[0], gains[1], gains[2], gains[3]
    jref = joint_reference_function(platform)
    qd, qd_dot, qd_ddot = jref(Xd, Xd_dot, Xd_ddot)
    e = q - qd
    e_dot = q_dot - qd_dot
    ce = coupled_error(e, e_dot, z, qd, qd_dot, qd_ddot, beta, Lam)
    qr_ddot = qd_ddot - beta * ce["N"] - Lam * ce["E_dot"]
    if fip == "desired":
        Xp, Xp_dot = Xd, Xd_dot
    else:
        Xp = _fk_newton(platform, q, Xd, fk_iters)
        Xp_dot = ca.solve(platform.jacobian(Xp)[0], q_dot)
    Jp = platform.jacobian(Xp)[0]
    jdx = _jdot_xdot_function(platform)(Xp, Xp_dot)
    Xr_ddot = ca.solve(Jp, qr_ddot - jdx)
    M, Cxd, G = platform.dynamics(Xp, Xp_dot)
    Fip = ca.solve(Jp.T, M @ Xr_ddot + Cxd + G)
    # piston gravity along the leg axis (leg unit vectors point base -> platform)
    n_hat = platform.legs(Xp)[1]
    Fg = m_piston_kg * g_m_s2 * n_hat[2, :].T
    Fd = m_piston_kg * qr_ddot + Fg + Fip - K1 * ce["s"] - K2 * ce["E"]
    return {
        "Fd": Fd,
        "Fip": Fip,
        "s": ce["s"],
        "E": ce["E"],
        "eps": ce["eps"],
        "e": e,
        "qd": qd,
        "qd_dot": qd_dot,
        "qr_ddot": qr_ddot,
    }


def outer_force_function(
    platform, m_piston_kg: float, *, fip: str = "desired", fk_iters: int = 2, g_m_s2: float = 9.81
) -> ca.Function:
    """:func:`outer_force_expr` as one ``casadi.Function``.

    ``(q, q_dot, z, Xd, Xd_dot, Xd_ddot, gains[4]) -> (Fd, Fip, s, E, eps, e, qd, qd_dot)``.
    """
    q, qv, z = ca.SX.sym("q", 6), ca.SX.sym("q_dot", 6), ca.SX.sym("z", 6)
    Xd, Xdd, Xddd = ca.SX.sym("Xd", 6), ca.SX.sym("Xd_dot", 6), ca.SX.sym("Xd_ddot", 6)
    k = ca.SX.sym("gains", 4)
    o = outer_force_expr(
        platform, m_piston_kg, q, qv, z, Xd, Xdd, Xddd, [k[0], k[1], k[2], k[3]],
        fip=fip, fk_iters=fk_iters, g_m_s2=g_m_s2,
    )
    names = ["Fd", "Fip", "s", "E", "eps", "e", "qd", "qd_dot"]
    return ca.Function(
        f"sync_outer_{fip}",
        [q, qv, z, Xd, Xdd, Xddd, k],
        [o[n] for n in names],
        ["q", "q_dot", "z", "Xd", "Xd_dot", "Xd_ddot", "gains"],
        names,
    )
