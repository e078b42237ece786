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
    "SYNC_CASCADE_PARAMS",
    "build_sync_cascade_law",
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


# -- the composed law: synchronous outer loop + seed-001 force inner loop ---------------

#: Names of the parameter vector of :func:`build_sync_cascade_law`.
SYNC_CASCADE_PARAMS = (
    "beta_m2_s",  # coupling gain
    "Lam_per_s",  # sliding-surface slope
    "K1_Ns_per_m",  # sliding feedback
    "K2_N_per_m",  # coupled-error feedback
    "k_inner_per_s",  # force-loop gain (seed 001 k_i; paper 000: k = 20)
    "kff",  # weight of the dFd/dt feed-forward of the inner loop (1 = paper)
    "k_fric",  # weight of the design-model friction feed-forward at the desired velocity
    "wc_v_rad_s",  # cut-off of the leg-velocity filter (difference + first-order low-pass)
    "wc_F_rad_s",  # cut-off of the dFd/dt filter
)


def build_sync_cascade_law(
    platform,
    cylinder=None,
    dt_s: float = 0.002,
    *,
    m_piston_kg: float | None = None,
    gains: SyncGains | None = None,
    fip: str = "desired",
    fk_iters: int = 2,
    wc_v_rad_s: float = 2 * np.pi * 20,
    wc_a_rad_s: float = 2 * np.pi * 10,
    wc_F_rad_s: float = 2 * np.pi * 20,
    kff: float = 1.0,
    k_fric: float = 1.0,
    ny: int | None = None,
    velocity: str = "error",
    name: str = "sync-cascade",
    beta_m2_s: float | None = None,
    Lam_per_s: float | None = None,
    K1_Ns_per_m: float | None = None,
    K2_N_per_m: float | None = None,
    k_inner_per_s: float | None = None,
):
    r"""Synchronous outer loop (this module) composed with the seed-001 force inner loop.

    One step at the control rate:

    1. :math:`\hat{\dot q}` by difference + low-pass
       (:func:`optctl.estimators.differentiator.diff_lpf_expr`, the seeds' method) of the
       tracking error (default) or of the measured lengths (``velocity``);
    2. :math:`F_d` from :func:`outer_force_expr` (+ ``k_fric`` × the design friction
       :math:`F_f(\dot q_d)`: the inner loop controls the fluid force
       :math:`A_1P_1 - A_2P_2`, the platform receives it minus seal friction),
       clamped to the force range the supply allows;
    3. :math:`z_{k+1} = z_k + h\,\varepsilon_k` (forward Euler of :math:`\dot z = \varepsilon`);
    4. :math:`\dot F_d` by filtered backward difference, and the force loop
       :math:`u = (v - f)/g`, :math:`v = k_{ff}\dot F_d - k (F_p - F_d)`
       (:func:`optctl.laws.cascade.inner_loop_expr`).

    Parameters
    ----------
    platform : Platform
        Design model of the platform (its ``dynamics`` gives :math:`F_{ip}`). Pass a
        model *without* the lumped rods together with ``m_piston_kg`` for the paper's
        structure (piston mass per leg), or the lumped model with ``m_piston_kg=0``.
    cylinder : CylinderParams, optional
        Design model of each leg (default ``platform.cylinder``).
    dt_s : float
        Control period [s].
    m_piston_kg : float, optional
        Piston/rod mass per leg [kg]; default 0 when the platform model already lumps
        the rods at its joints (required otherwise).
    gains : SyncGains
        Outer and inner gains (default: :data:`PAPER_GAINS`, hardware units — retune).
    fip : {"desired", "measured"}
        Where :math:`F_{ip}` is evaluated (module docstring; default ``"desired"``).
    wc_v_rad_s, wc_F_rad_s : float
        Default cut-offs of the velocity and force-derivative filters [rad/s] (parameters).
    wc_a_rad_s : float
        Cut-off of the differentiator's acceleration stage (not used by the law).
    kff, k_fric : float
        Default weights of the force-rate and friction feed-forwards.
    ny : int, optional
        Measurement length (default 18; extra entries such as load cells are ignored).
    velocity : {"error", "leg"}
        ``"error"`` (default): :math:`\hat{\dot q} = \dot q_d + \mathrm{LPF}\{\Delta e/T\}`,
        difference + low-pass of the tracking error, so the filter lag acts on the error
        only; ``"leg"``: difference + low-pass of the leg length (the seeds' method; its
        lag on the full leg rate costs force accuracy through :math:`f` of the inner loop).
    beta_m2_s, Lam_per_s, K1_Ns_per_m, K2_N_per_m, k_inner_per_s : float, optional
        Single gains by their parameter names (:data:`SYNC_CASCADE_PARAMS`, the saved
        gains file ``seed000_sync_cascade_gains.json``), replacing that field of
        ``gains``. Every keyword named like a parameter sets that parameter's default:
        ``build_sync_cascade_law(P, name=v)`` equals
        ``build_sync_cascade_law(P).with_params(name=v)``.

    Returns
    -------
    CasadiLaw
        ``y = [q (6) m, P1 (6) Pa, P2 (6) Pa, ...]`` (extra entries ignored),
        ``r = [X_d (6), Xd_d (6), Xdd_d (6)]`` (pose, m and rad), ``u`` valve commands
        (6, normalised). State ``[e_prev (or q_prev), e_dot (or v), a (18), z (6),
        F_d,k-1 (6), dF_d (6)]``.
        ``p`` named by ``law.param_names`` (:data:`SYNC_CASCADE_PARAMS`). Diagnostics
        ``[Fp, Fd, e, eps, s, E]`` (6 each; N, N, m, -, m/s, m).
    """
    from optctl.estimators.differentiator import diff_lpf_expr, lowpass_expr
    from optctl.laws.cascade import force_limits, inner_loop_expr
    from optctl.models.hydraulics import friction_force
    from optctl.protocol import CasadiLaw, Status

    if not dt_s > 0:
        raise ConfigError(f"build_sync_cascade_law: dt_s must be > 0, got {dt_s}")
    if velocity not in ("error", "leg"):
        raise ConfigError(f"build_sync_cascade_law: velocity must be 'error' or 'leg', got {velocity!r}")
    n = platform.n
    if n != 6:
        raise ConfigError(f"build_sync_cascade_law: the cyclic synchronisation is for 6 legs, platform has {n}")
    cyl = platform.cylinder if cylinder is None else cylinder
    if m_piston_kg is None:
        if platform.params.m_rod_kg == 0:
            raise ConfigError(
                "build_sync_cascade_law: the platform model has no lumped rod masses; give m_piston_kg"
            )
        m_piston_kg = 0.0  # the rods are already part of the platform's rigid body
    gains = PAPER_GAINS if gains is None else gains
    by_name = {"beta": beta_m2_s, "Lam": Lam_per_s, "K1": K1_Ns_per_m, "K2": K2_N_per_m, "k_inner": k_inner_per_s}
    if any(v is not None for v in by_name.values()):
        from dataclasses import replace

        gains = replace(gains, **{k: float(v) for k, v in by_name.items() if v is not None})
    q0 = platform.params.q_min_m
    ny = 3 * n if ny is None else int(ny)
    if ny < 3 * n:
        raise ConfigError(f"build_sync_cascade_law: ny must be >= {3 * n} (q, P1, P2), got {ny}")
    x = ca.SX.sym("x", 6 * n)
    y = ca.SX.sym("y", ny)
    r = ca.SX.sym("r", 18)
    p = ca.SX.sym("p", len(SYNC_CASCADE_PARAMS))
    beta, lam, K1, K2, k_in, kff_, kfr, wcv, wcF = (p[i] for i in range(len(SYNC_CASCADE_PARAMS)))
    q, P1, P2 = y[:n], y[n : 2 * n], y[2 * n : 3 * n]
    Xd, Xd_dot, Xd_ddot = r[0:6], r[6:12], r[12:18]
    xs_vel, z, Fd_prev, dF_prev = x[: 3 * n], x[3 * n : 4 * n], x[4 * n : 5 * n], x[5 * n :]

    if velocity == "error":
        # filter the tracking error, not the leg length: the lag of the low-pass then acts
        # on the (small) error only, and the reference rate passes undelayed
        jref = joint_reference_function(platform)
        qd_, qd_dot_, _ = jref(Xd, Xd_dot, Xd_ddot)
        e_dot_hat, _, xn_vel = diff_lpf_expr(xs_vel, q - qd_, wcv, wc_a_rad_s, dt_s)
        v_hat = qd_dot_ + e_dot_hat
    else:
        v_hat, _, xn_vel = diff_lpf_expr(xs_vel, q, wcv, wc_a_rad_s, dt_s)
    o = outer_force_expr(
        platform, m_piston_kg, q, v_hat, z, Xd, Xd_dot, Xd_ddot, [beta, lam, K1, K2],
        fip=fip, fk_iters=fk_iters, g_m_s2=platform.params.g_m_s2,
    )
    Fd_raw = o["Fd"] + kfr * friction_force(o["qd_dot"], cyl)
    Fmin, Fmax = force_limits(cyl)
    Fd = ca.fmin(ca.fmax(Fd_raw, Fmin), Fmax)
    z_next = z + dt_s * o["eps"]
    dF = lowpass_expr(dF_prev, (Fd - Fd_prev) / dt_s, wcF, dt_s)
    il = inner_loop_expr(cyl, q - q0, v_hat, P1, P2, Fd, kff_ * dF, k_in)
    sat_any = ca.SX(0)
    for i in range(n):
        sat_any = ca.fmax(sat_any, ca.fmax(il["sat"][i], ca.fabs(Fd_raw[i] - Fd[i]) > 0))
    ok = ca.SX(1)
    for v in ca.vertsplit(ca.vertcat(x, y, r, p)):
        ok = ok * (ca.fabs(v) < ca.inf)
    u = ca.if_else(ok, il["u"], ca.DM.zeros(n))
    x_next = ca.if_else(ok, ca.vertcat(xn_vel, z_next, Fd, dF), x)
    st = ca.if_else(ok, ca.if_else(sat_any, float(Status.SATURATED), float(Status.OK)), float(Status.E_NONFINITE))
    diag = ca.if_else(ok, ca.vertcat(il["Fp"], Fd, o["e"], o["eps"], o["s"], o["E"]), ca.DM.zeros(6 * n))
    fn = ca.Function(
        name.replace("-", "_"), [x, y, r, p], [u, x_next, st, diag],
        ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"],
    )
    p0 = np.concatenate([gains.vector()[:4], [gains.k_inner, kff, k_fric, wc_v_rad_s, wc_F_rad_s]])
    A1, A2 = cyl.A1_m2, cyl.A2_m2

    def init(y0: np.ndarray) -> np.ndarray:
        y0 = np.asarray(y0, dtype=float).reshape(-1)
        q_0 = np.where(np.isfinite(y0[:n]), y0[:n], q0)
        Fp0 = A1 * y0[n : 2 * n] - A2 * y0[2 * n : 3 * n]
        Fp0 = np.where(np.isfinite(Fp0), Fp0, 0.0)
        # at rest: F_d(-1) = measured force, so the first difference is not a jump from 0;
        # the error filter starts from e = 0 (the reference starts at the measured pose)
        first = q_0 if velocity == "leg" else np.zeros(n)
        return np.concatenate([first, np.zeros(2 * n), np.zeros(n), Fp0, np.zeros(n)])

    law = CasadiLaw(
        name, fn, dt_s, init(np.concatenate([platform.lengths(platform.X0), np.zeros(ny - n)])), p0,
        init=init,
        y_names=([f"q{i + 1}_m" for i in range(n)] + [f"P1_{i + 1}_Pa" for i in range(n)]
                 + [f"P2_{i + 1}_Pa" for i in range(n)] + [f"y{i}" for i in range(3 * n, ny)]),
        r_names=[f"Xd{i}" for i in range(6)] + [f"Xd_dot{i}" for i in range(6)] + [f"Xd_ddot{i}" for i in range(6)],
        u_names=[f"u{i + 1}" for i in range(n)],
        diag_names=[f"{s}{i + 1}" for s in ("Fp_N", "Fd_N", "e_m", "eps", "s_m_s", "E_m") for i in range(n)],
    )
    law.param_names = SYNC_CASCADE_PARAMS
    law.fip = fip
    law.m_piston_kg = m_piston_kg
    return law
