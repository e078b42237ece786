r"""Task-space cross-coupled control and augmented PD of the planar 3-RRR (seed 004).

Shang, Cong & Ge, "Dynamic model based cross-coupled control of parallel
manipulators", WCICA 2011, Secs. III-IV, eqs. (4)-(29). Signs follow the optctl
convention :math:`e = \text{measured} - \text{desired}`:

.. math::

    e_t = q_e - q_e^d, \qquad
    s_{e1} = J^T S e_a \ \ (\text{eq. 10}), \qquad
    s_{e2} = \begin{bmatrix}\sin^2\theta & -\sin\theta\cos\theta\\
              -\sin\theta\cos\theta & \cos^2\theta\end{bmatrix} e_t \ \ (\text{eq. 14}),

    e_{cc} = e_t + R\int_0^t s_e\,dt, \quad e_{cc}' = e_t' + R s_e, \quad
    s = e_{cc}' + P e_{cc},

    q_r' = q_d' - R s_e - P e_{cc}, \qquad q_r'' = q_d'' - R s_e' - P e_{cc}',

    J^T\tau_a = M_e q_r'' + C_e q_r' + J^T \hat f_a - K_d s \quad (\text{eq. 21}),

with :math:`e_a = q_a - \mathrm{IK}(q_e^d)` the active-joint errors, :math:`S` the
ring matrix (eq. 8) and :math:`\theta` the tangent angle of the path (in the
reference). The derivatives are exact:
:math:`s_{e1}' = J^T S e_a' + (J')^T S e_a`,
:math:`s_{e2}' = \Pi(\theta) e_t' + \Pi_\theta(\theta)\,\theta' e_t`.
Lyapunov (004 eqs. 23-29): :math:`V = \tfrac12 s^T M_e s`, closed loop
:math:`M_e s' + C_e s + K_d s = 0`, :math:`V' = -s^T K_d s`; here exact because the
task coordinates are independent (no constraint residual).

APD baseline (004 Sec. V, "similar dynamics and friction compensation"):

.. math::

    J^T\tau_a = M_e q_d'' + C_e q_d' + J^T \hat f_a - K_p e_t - K_d e_t' .

Labelled variants (issue #18; the paper-literal forms above are kept)
----------------------------------------------------------------------
``cc-se1-jpinv`` — the unit-consistent joint synchronisation error

.. math::

    s_{e1}^{+} = J^{+} S e_a,\qquad J^{+} = (J^TJ)^{-1}J^T,\qquad
    s_{e1}^{+\prime} = J^{+} S e_a' + \dot J^{+} S e_a,\quad
    \dot J^{+} = -J^{+}\dot J J^{+} + (J^TJ)^{-1}\dot J^T(I - JJ^{+}).

Why: eq. 10 adds :math:`R\int s_e` to :math:`e_t` [m] with one gain R for both
errors, but :math:`J^T S e_a` is in rad²/m (:math:`J` in rad/m). Near consistent
joint errors :math:`e_a \approx J e_t`, so :math:`J^TSe_a \approx (J^TSJ)e_t` and the
integral state obeys :math:`\zeta' = G(e_{cc} - R\zeta)`, :math:`G = J^TSJ`, whose
eigenvalues here are tens per m² (about 43 ± 19j): at R = 30 the pole
:math:`R\lambda(G)` is near 1300 rad/s, beyond what a 2 ms loop can integrate
(λ·dt ≈ 2.6, the literal law diverges at the paper's gains). With :math:`J^{+}`,
:math:`G^{+} = J^{+}SJ` is dimensionless (a pseudo-inverse maps joint errors back to
task errors, so :math:`s_{e1}^{+}` is in metres like :math:`e_t`), with eigenvalues
of order one and positive real part over the workspace (:math:`S` has eigenvalues
0 and 1.5 ± 0.87j; the zero one belongs to the common mode :math:`[1,1,1]`, almost
orthogonal to the range of :math:`J`). Lyapunov argument: with the model exact the
law gives :math:`M_e s' + C_e s + K_d s = 0`, so
:math:`V_1 = \tfrac12 s^TM_es`, :math:`V_1' = -s^TK_ds`, :math:`s \to 0`
exponentially (:math:`M_e' - 2C_e` skew). Then :math:`e_{cc}' = -Pe_{cc} + s`,
:math:`e_{cc} \to 0`, and the integral state obeys
:math:`\zeta' = G^{+}(e_{cc} - R\zeta) + O(|e|^2)`; since :math:`-G^{+}` is Hurwitz
there is :math:`\Pi = \Pi^T > 0` with :math:`G^{+T}\Pi + \Pi G^{+} = Q > 0`, and
:math:`V_2 = \zeta^T\Pi\zeta` gives :math:`V_2' = -R\zeta^TQ\zeta + 2\zeta^T\Pi G^{+}e_{cc}`,
an input-to-state stable system driven by the vanishing :math:`e_{cc}`: :math:`\zeta
\to 0`, hence :math:`e_t = e_{cc} - R\zeta \to 0` and :math:`S e_a \to 0` (locally,
with :math:`G^{+}` frozen along slow paths; the same argument for the literal
:math:`G` holds in continuous time but its pole is beyond the sampling rate).
``R`` of this form is its own gain (tuned on its own; the paper's R = 30 is the start).

``cc-se2-path`` — the contour integral in the path frame. With the path normal
:math:`n(\theta) = [-\sin\theta,\ \cos\theta]^T`, tangent :math:`t`, scalar contour
error :math:`\varepsilon_c = n^Te_t` (so :math:`s_{e2} = n\varepsilon_c = \Pi e_t`):

.. math::

    \zeta_c' = \varepsilon_c,\quad e_{cc} = e_t + R\,n\,\zeta_c,\quad
    e_{cc}' = e_t' + R g,\quad g = n\varepsilon_c - t\,\zeta_c\theta',

    q_r' = q_d' - Rg - Pe_{cc},\quad q_r'' = q_d'' - Rg' - Pe_{cc}',\quad
    g' = n\varepsilon_c' - 2t\varepsilon_c\theta' - n\zeta_c\theta'^2
    \ (\theta'' \text{ neglected: zero at constant speed}).

Why: the paper-literal :math:`\int \Pi e_t\,dt` is accumulated in the fixed frame; on a
circle whose normal turns at 8.3 rad/s the accumulated normal error rotates into the
tangential direction (a lag ≈ R/ω of the contour error). Lyapunov: the same
:math:`V_1` gives :math:`s \to 0`, :math:`e_{cc} \to 0`; then :math:`n^Te_t = -R\zeta_c`
(normal row) and :math:`t^Te_t \to 0` (tangential row), so
:math:`\zeta_c' = -R\zeta_c`: the integral converges and never creates a tangential
error.

Redundancy resolution (three torques, two task DOF): the minimum-norm
:math:`\tau_a = J (J^T J)^{-1} F` (pseudo-inverse); ``optctl.allocation.QPAllocator``
solves the torque-limited version of the same equality (compared in the seed-004
experiment). Measurement front-end as in :mod:`optctl.laws.ajs`;
:math:`q_e = \mathrm{FK}(q_a)`, :math:`q_e' = J^+ \hat q_a'`.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from optctl.models.planar3rrr import S_RING, Planar3RRR
from optctl.protocol import CasadiLaw

__all__ = [
    "CC_PARAM_NAMES",
    "APD_PARAM_NAMES",
    "TASK_REF_NAMES",
    "CC_KINDS",
    "build_crosscoupled_law",
    "build_apd_law",
    "contour_projector",
]

CC_PARAM_NAMES = ("R_1_s", "P_1_s", "K_d_Ns_m", "wc_v_rad_s", "wc_a_rad_s")
APD_PARAM_NAMES = ("K_p_N_m", "K_d_Ns_m", "wc_v_rad_s", "wc_a_rad_s")
#: Cross-coupled law kinds: the paper-literal forms and the labelled variants (module doc).
CC_KINDS = ("cc-se1", "cc-se1-jpinv", "cc-se2", "cc-se2-path")
TASK_REF_NAMES = ("xd_m", "yd_m", "xd_dot_m_s", "yd_dot_m_s", "xd_ddot_m_s2", "yd_ddot_m_s2", "theta_rad", "theta_dot_rad_s")


def contour_projector(theta):
    r""":math:`\Pi(\theta)` of 004 eq. (14) (the normal projector) and :math:`d\Pi/d\theta`."""
    s, c = ca.sin(theta), ca.cos(theta)
    Pi = ca.vertcat(ca.horzcat(s * s, -s * c), ca.horzcat(-s * c, c * c))
    dPi = ca.vertcat(ca.horzcat(2 * s * c, -(c * c - s * s)), ca.horzcat(-(c * c - s * s), -2 * s * c))
    return Pi, dPi


def _build_task_law(model: Planar3RRR, kind: str, dt_s, gains, velocity="diff-lpf", q_jerk=1e3) -> CasadiLaw:
    from optctl.laws.ajs import finish_torque, frontend_init, velocity_expr

    pm = model.params
    dt = pm.dt_s if dt_s is None else float(dt_s)
    if kind in CC_KINDS:
        names = CC_PARAM_NAMES
        p0 = {"R_1_s": 30.0, "P_1_s": 100.0, "K_d_Ns_m": 210.0}  # 004 Sec. V
    else:
        names = APD_PARAM_NAMES
        p0 = {"K_p_N_m": 210.0 * 100.0, "K_d_Ns_m": 210.0}  # same PD as K_d (s' + P e) at R = 0
    p0 = {**p0, "wc_v_rad_s": 2 * math.pi * 60.0, "wc_a_rad_s": 2 * math.pi * 20.0, **(gains or {})}
    x = ca.SX.sym("x", 14)  # [q_prev, v, a (9), zeta = int s_e (2), tau_prev (3)]
    y = ca.SX.sym("y", 3)
    r = ca.SX.sym("r", 8)
    p = ca.SX.sym("p", len(names))
    P = {n: p[i] for i, n in enumerate(names)}
    count = 2 * math.pi / pm.counts_per_rev
    va, aa, xd_next = velocity_expr(x[0:9], y, P["wc_v_rad_s"], P["wc_a_rad_s"], dt, velocity, q_jerk, count)
    qe = model.f_fk(y)
    J, _ = model.f_jac(qe)
    Jpinv = ca.solve(J.T @ J, J.T)
    ve = Jpinv @ va
    Me, Ce, J, _ = model.f_task(qe, ve)
    fa = model.f_friction(va)
    qd, vd, ad, th, thd = r[0:2], r[2:4], r[4:6], r[6], r[7]
    et = qe - qd
    etd = ve - vd
    zeta = x[9:11]
    S = ca.DM(S_RING)
    if kind == "apd":
        F = Me @ ad + Ce @ vd + J.T @ fa - P["K_p_N_m"] * et - P["K_d_Ns_m"] * etd
        se = ca.SX.zeros(2)
        s = etd
        zeta_next = zeta
    elif kind == "cc-se2-path":
        # scalar contour error integrated in the path frame (module doc)
        th_s, th_c = ca.sin(th), ca.cos(th)
        nrm = ca.vertcat(-th_s, th_c)  # path normal
        tan = ca.vertcat(th_c, th_s)  # dn/dtheta = -t
        ec = ca.dot(nrm, et)
        ecd = ca.dot(nrm, etd) - ca.dot(tan, et) * thd
        zc = zeta[0]
        R_, P_ = P["R_1_s"], P["P_1_s"]
        se = nrm * ec  # = Pi(theta) e_t, the estimated contour error (eq. 14)
        g = nrm * ec - tan * (zc * thd)  # d/dt (n zeta_c)
        gd = -tan * thd * ec + nrm * ecd - tan * (ec * thd) - nrm * (zc * thd * thd)
        ecc = et + R_ * nrm * zc
        eccd = etd + R_ * g
        s = eccd + P_ * ecc
        vr = vd - R_ * g - P_ * ecc
        ar = ad - R_ * gd - P_ * eccd
        F = Me @ ar + Ce @ vr + J.T @ fa - P["K_d_Ns_m"] * s
        zeta_next = ca.vertcat(zc + dt * ec, 0.0)
    else:
        if kind in ("cc-se1", "cc-se1-jpinv"):
            qad, _ = model.f_ik(qd)
            Jd, _ = model.f_jac(qd)
            ea = y - qad
            ead = va - Jd @ vd
            Jdot = model.f_jdot(qe, ve)  # J' along the measured motion
            if kind == "cc-se1":
                se = J.T @ (S @ ea)
                sed = J.T @ (S @ ead) + Jdot.T @ (S @ ea)
            else:
                # J^+ = (J^T J)^-1 J^T, d(J^+)/dt = -J^+ J' J^+ + (J^T J)^-1 J'^T (I - J J^+)
                JtJ = J.T @ J
                Jp = ca.solve(JtJ, J.T)
                Jpd = -Jp @ Jdot @ Jp + ca.solve(JtJ, Jdot.T @ (ca.DM.eye(3) - J @ Jp))
                se = Jp @ (S @ ea)
                sed = Jp @ (S @ ead) + Jpd @ (S @ ea)
        else:
            Pi, dPi = contour_projector(th)
            se = Pi @ et
            sed = Pi @ etd + dPi @ et * thd
        R_, P_ = P["R_1_s"], P["P_1_s"]
        ecc = et + R_ * zeta
        eccd = etd + R_ * se
        s = eccd + P_ * ecc
        vr = vd - R_ * se - P_ * ecc
        ar = ad - R_ * sed - P_ * eccd
        F = Me @ ar + Ce @ vr + J.T @ fa - P["K_d_Ns_m"] * s
        zeta_next = zeta + dt * se
    tau0 = J @ ca.solve(J.T @ J, F)  # minimum-norm torque, J^T tau0 = F

    ncr = ca.vertcat(
        J[1, 0] * J[2, 1] - J[2, 0] * J[1, 1],
        J[2, 0] * J[0, 1] - J[0, 0] * J[2, 1],
        J[0, 0] * J[1, 1] - J[1, 0] * J[0, 1],
    )
    A = (ncr / ca.norm_2(ncr)).T
    tau, status, _ = finish_torque(tau0, A, pm.tau_max_Nm, y)
    diag = ca.vertcat(et, etd, se, s, F, qe)
    xn = ca.vertcat(xd_next, zeta_next, tau)
    fname = "p3rrr_" + kind.replace("-", "_")
    f = ca.Function(fname, [x, y, r, p], [tau, xn, status, diag], ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

    def init(y0: np.ndarray) -> np.ndarray:
        return np.r_[frontend_init(y0, velocity), np.zeros(5)]

    return CasadiLaw(
        kind,
        f,
        dt,
        np.zeros(14),
        np.array([p0[n] for n in names], dtype=float),
        init=init,
        y_names=[f"q_a{i + 1}_rad" for i in range(3)],
        r_names=TASK_REF_NAMES,
        u_names=[f"tau_a{i + 1}_Nm" for i in range(3)],
        diag_names=(
            "etx_m", "ety_m", "etx_dot_m_s", "ety_dot_m_s", "sex", "sey", "sx_m_s", "sy_m_s",
            "Fx_N", "Fy_N", "x_m", "y_m",
        ),
    )


def build_crosscoupled_law(
    model: Planar3RRR,
    sync: str = "se2",
    *,
    dt_s: float | None = None,
    gains: dict | None = None,
    velocity: str = "diff-lpf",
    q_jerk: float = 1e3,
) -> CasadiLaw:
    r"""Task-space cross-coupled law (004 eq. 21) with ``sync`` = ``"se1"`` or ``"se2"``
    (paper-literal), ``"se1-jpinv"`` or ``"se2-path"`` (labelled variants, module doc).

    ``y = q_a`` (3) [rad]; ``r`` = :data:`TASK_REF_NAMES` (8);
    ``p = [R, P, K_d, wc_v, wc_a]`` (scalar diagonal gains, 004 Sec. V starts from
    R = 30, P = 100, K_d = 210); ``u = tau_a`` (3) [N m]; state
    ``[q_prev, v, a, zeta = int s_e dt, tau_prev]`` (14; ``se2-path`` uses ``zeta[0]``
    for the scalar contour integral). Named ``"cc-" + sync``.
    """
    if sync not in ("se1", "se2", "se1-jpinv", "se2-path"):
        from optctl.exceptions import ConfigError

        raise ConfigError(f"sync must be 'se1' (joint-space), 'se2' (contour), 'se1-jpinv' or 'se2-path' "
                          f"(the labelled variants), got {sync!r}")
    return _build_task_law(model, f"cc-{sync}", dt_s, gains, velocity, q_jerk)


def build_apd_law(
    model: Planar3RRR,
    *,
    dt_s: float | None = None,
    gains: dict | None = None,
    velocity: str = "diff-lpf",
    q_jerk: float = 1e3,
) -> CasadiLaw:
    """Augmented PD in task space (004 baseline), ``p = [K_p, K_d, wc_v, wc_a]``, named ``"apd"``.

    ``velocity`` as in :func:`optctl.laws.ajs.velocity_expr`.
    """
    return _build_task_law(model, "apd", dt_s, gains, velocity, q_jerk)
