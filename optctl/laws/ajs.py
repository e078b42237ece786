r"""Active joint synchronisation (AJ-S) control of the planar 3-RRR (seed 003).

Shang, Cong, Zhang & Liang, "Active joint synchronization control for a 2-DOF
redundantly actuated parallel manipulator", IEEE TCST 17(2), 2009, Sec. III,
eqs. (17)-(43). The text extraction lost the formulas; the law below is
**reconstructed [R]** from the words of Sec. III and checked by the Lyapunov
argument in :func:`build_ajs_law` and by closed-loop simulation
(``tests/test_planar_laws.py``).

Errors (003 eqs. 17-29, [R]), with :math:`e = q_a - q_a^d` (measured minus desired):

.. math::

    \varepsilon = S e = [e_1 - e_2,\ e_2 - e_3,\ e_3 - e_1]^T, \qquad
    \varepsilon_i - \varepsilon_{i-1} = (S^T S e)_i = (L e)_i,

    E = e + \beta \int_0^t L e\, dt, \qquad E' = e' + \beta L e, \qquad
    r = E' + \Lambda E,

    q_r' = q_d' - \beta L e - \Lambda E, \qquad
    q_r'' = q_d'' - \beta L e' - \Lambda E',

:math:`L = S^T S` the Laplacian of the three-joint ring. The five-part law (003 eq. 33):

.. math::

    \tau_a = \underbrace{M_a q_r'' + C_a q_r'}_{\text{dynamics}}
           + \underbrace{\hat f_a(q_a')}_{\text{friction}}
           + \underbrace{A^T \lambda_c}_{\text{internal force}}
           - \underbrace{K_r r}_{\text{coupled error}}
           - \underbrace{K_\varepsilon L E}_{\text{synchronisation error}} .

The internal-force term is chosen by linear projection onto the constraint normal
:math:`A` (unit, :math:`A J = 0`): :math:`\lambda_c = -A \tau_0`, :math:`\tau_0` the sum
of the other four parts, so the command produces no internal (antagonistic) load and
:math:`\tau_a = (I - A^T A)\tau_0 = J (J^T J)^{-1} J^T \tau_0` is the minimum-norm
torque with the same task-space effect :math:`J^T\tau_a = J^T\tau_0` (the
pseudo-inverse redundancy resolution). The multiplier that the *measured* motion
implies, 003 eq. (16) with the previous torque and the differentiated, low-pass
filtered velocity (the paper's acceleration estimate),

.. math::

    \hat\lambda = (A A^T)^{-1} A\,(\tau_{k-1} - M_a \hat q_a'' - C_a \hat q_a' - \hat f_a),

is reported in the diagnostics.

Note (what the synchronisation terms do on this mechanism): by the symmetry of the
bases the constraint normal is :math:`n \approx [1, 1, 1]/\sqrt 3` (0.93-1.00 over the
003 line), i.e. feasible joint errors are nearly orthogonal to the common mode that
:math:`L` annihilates, and :math:`L \approx 3 I` on them (singular values of
:math:`LJ` over those of :math:`J`: 2.82-3.00). So :math:`\beta\int L e` acts as
integral action on the whole tracking error and :math:`K_\varepsilon L E` as extra
stiffness: on the consistent (feasible) errors AJ-S behaves like Slotine–Li plus an
integral. What it adds beyond that is its action on the *inconsistent* part (the
common mode and the direction along :math:`A`), which exists on a plant with
calibration error and gear compliance; the seed-003 experiment compares it with
Slotine–Li + integral (``tracking-i``) on that plant.

Measurement front-end (003 Sec. V): encoder angles only; velocity by backward
difference and first-order low-pass, acceleration by differencing the filtered
velocity and low-passing again (:func:`optctl.estimators.differentiator.diff_lpf_expr`);
:math:`q_e = \mathrm{FK}(q_a)` for the configuration-dependent terms.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from optctl.estimators.differentiator import diff_lpf_expr
from optctl.models.planar3rrr import S_RING, Planar3RRR
from optctl.protocol import CasadiLaw, Status

__all__ = [
    "AJS_PARAM_NAMES",
    "TRACKING_PARAM_NAMES",
    "TRACKING_I_PARAM_NAMES",
    "JOINT_LAW_PARAMS",
    "JOINT_REF_NAMES",
    "build_ajs_law",
    "build_joint_law",
    "joint_frontend",
    "velocity_expr",
    "frontend_init",
    "finish_torque",
]

AJS_PARAM_NAMES = ("Lambda_1_s", "K_r_Nms", "beta_1_s", "K_eps_Nm", "wc_v_rad_s", "wc_a_rad_s")
#: Parameters of the Slotine-Li tracking law (:mod:`optctl.laws.slotine_li`), built by
#: the shared :func:`build_joint_law` here (defined here so the import is one way).
TRACKING_PARAM_NAMES = ("Lambda_1_s", "K_D_Nms", "wc_v_rad_s", "wc_a_rad_s")
#: Slotine-Li + integral (003 extra baseline): ``E = e + beta int e``, ``r = E' + Lambda E``.
TRACKING_I_PARAM_NAMES = ("Lambda_1_s", "K_D_Nms", "beta_1_s", "wc_v_rad_s", "wc_a_rad_s")
#: The joint-space law kinds of :func:`build_joint_law` and their parameter names.
JOINT_LAW_PARAMS = {"ajs": AJS_PARAM_NAMES, "ajs-paper": AJS_PARAM_NAMES, "tracking": TRACKING_PARAM_NAMES,
                    "tracking-i": TRACKING_I_PARAM_NAMES}
JOINT_REF_NAMES = tuple(f"{s}{i + 1}" for s in ("qd", "qd_dot", "qd_ddot") for i in range(3))
L_RING = S_RING.T @ S_RING  # ring Laplacian, L e = eps_i - eps_{i-1}


def velocity_expr(
    x9, q, wc_v, wc_a, dt_s: float, velocity: str = "diff-lpf", q_jerk: float = 1e3, count_rad: float = 2 * math.pi / 500000
):
    r"""Joint velocity and acceleration estimates from the encoder angles (casadi).

    ``velocity="diff-lpf"`` (the papers' method, 003 Sec. V): backward difference and
    first-order low-pass at ``wc_v``, acceleration by differencing the filtered
    velocity, low-passed at ``wc_a``; state ``[q_prev, v, a]``.
    ``velocity="kalman"``: the steady-state constant-acceleration Kalman filter of
    :mod:`optctl.estimators.kalman` per joint (jerk density ``q_jerk`` [rad^2/s^5],
    measurement variance ``count_rad^2 (1/12 + 0.3^2)``: quantisation + 0.3 counts jitter), gain
    from the DARE fixed at build time (``wc_v``, ``wc_a`` unused). The default
    ``q_jerk = 1e3`` (bandwidth ~ (q_jerk/R)^(1/6) ~ 190 rad/s) beat the tuned
    diff+LPF in both seed experiments; 1e5 and above pass so much encoder noise that
    no gain set meets the chatter budget. State
    ``[q_hat, v_hat, a_hat]`` per joint.

    Returns ``(v, a, x9_next)``.
    """
    if velocity == "diff-lpf":
        return diff_lpf_expr(x9, q, wc_v, wc_a, dt_s)
    if velocity != "kalman":
        from optctl.exceptions import ConfigError

        raise ConfigError(f"velocity must be 'diff-lpf' or 'kalman', got {velocity!r}")
    from optctl.estimators.kalman import const_accel_model, steady_state_gain

    R = count_rad**2 * (1 / 12 + 0.3**2)
    K = ca.DM(steady_state_gain(dt_s, q_jerk, R))
    F = ca.DM(const_accel_model(dt_s, 1.0)[0])
    vs, as_, xn = [], [], []
    for i in range(3):
        xp = F @ x9[3 * i : 3 * i + 3]
        xpost = xp + K * (q[i] - xp[0])
        xn.append(xpost)
        vs.append(xpost[1])
        as_.append(xpost[2])
    return ca.vertcat(*vs), ca.vertcat(*as_), ca.vertcat(*xn)


def joint_frontend(model: Planar3RRR, x_diff, q, wc_v, wc_a, dt_s: float, velocity: str = "diff-lpf",
                   q_jerk: float = 1e3):
    """Velocity/acceleration estimate and the model terms at the measured pose.

    Returns ``dict(v, a, x_diff_next, q_e, M_a, C_a, A, Adot_v, f_a, J)`` (casadi).
    """
    count = 2 * math.pi / model.params.counts_per_rev
    v, a, xn = velocity_expr(x_diff, q, wc_v, wc_a, dt_s, velocity, q_jerk, count)
    q_e = model.f_fk(q)
    Ma, Ca, A, Adv = model.f_active(q_e, v)
    J, _ = model.f_jac(q_e)
    return dict(v=v, a=a, x_diff_next=xn, q_e=q_e, M_a=Ma, C_a=Ca, A=A, Adot_v=Adv, f_a=model.f_friction(v), J=J)


def frontend_init(y0: np.ndarray, velocity: str = "diff-lpf") -> np.ndarray:
    """Initial front-end state (9) from the first encoder reading (at rest)."""
    y0 = np.asarray(y0, dtype=float).reshape(3)
    if velocity == "kalman":
        return np.concatenate([[y0[i], 0.0, 0.0] for i in range(3)])
    return np.r_[y0, np.zeros(6)]


def finish_torque(tau0, A, tau_max: float, y, project: bool = True):
    """Internal-force projection, saturation flag and the non-finite guard.

    Returns ``(tau, status, lambda_c)``: ``tau = (I - A^T A) tau0`` (``project``;
    else ``tau0`` as given, ``lambda_c = 0``) clipped to ``+-tau_max``; status
    ``SATURATED`` if clipped, ``E_NONFINITE`` (zero torque) if a measurement or the
    torque is not finite.
    """
    lam_c = -(A @ tau0) / (A @ A.T) if project else ca.DM.zeros(1)
    tau = tau0 + A.T * lam_c
    sat = ca.mmax(ca.fabs(tau)) > tau_max
    tau_c = ca.fmin(ca.fmax(tau, -tau_max), tau_max)
    ok = 1
    for s in ca.vertsplit(ca.vertcat(y, tau)):
        ok = ok * (ca.fabs(s) < ca.inf)
    status = ca.if_else(ok, ca.if_else(sat, float(Status.SATURATED), float(Status.OK)), float(Status.E_NONFINITE))
    tau_out = ca.if_else(ok, tau_c, ca.DM.zeros(3))
    return tau_out, status, lam_c


def build_joint_law(
    model: Planar3RRR,
    kind: str,
    *,
    dt_s: float | None = None,
    gains: dict | None = None,
    velocity: str = "diff-lpf",
    q_jerk: float = 1e3,
) -> CasadiLaw:
    r"""Shared builder of the joint-space laws, ``kind`` one of :data:`JOINT_LAW_PARAMS`.

    ``"ajs"``: AJ-S with the internal-force term by projection (minimum-norm torque);
    ``"ajs-paper"``: AJ-S with the internal-force term computed, as the paper does,
    from the measured (differentiated, filtered) acceleration,
    :math:`\tau = (I - A^TA)\tau_0 + A^T\hat\lambda` (see :func:`build_ajs_law`);
    ``"tracking"``: Slotine-Li; ``"tracking-i"``: Slotine-Li + integral.
    See :func:`build_ajs_law` and :mod:`optctl.laws.slotine_li`.
    """
    p_mod = model.params
    dt = p_mod.dt_s if dt_s is None else float(dt_s)
    if kind not in JOINT_LAW_PARAMS:
        from optctl.exceptions import ConfigError

        raise ConfigError(f"joint law kind must be one of {sorted(JOINT_LAW_PARAMS)}, got {kind!r}")
    names = JOINT_LAW_PARAMS[kind]
    if kind in ("ajs", "ajs-paper"):
        p0 = {"Lambda_1_s": 20.0, "K_r_Nms": 5.0, "beta_1_s": 5.0, "K_eps_Nm": 20.0}
    elif kind == "tracking":
        p0 = {"Lambda_1_s": 20.0, "K_D_Nms": 5.0}
    else:
        p0 = {"Lambda_1_s": 20.0, "K_D_Nms": 5.0, "beta_1_s": 5.0}
    p0 = {**p0, "wc_v_rad_s": 2 * math.pi * 60.0, "wc_a_rad_s": 2 * math.pi * 20.0, **(gains or {})}
    x = ca.SX.sym("x", 15)  # [q_prev, v, a (9), zeta = int L e (3), tau_prev (3)]
    y = ca.SX.sym("y", 3)  # measured active joint angles [rad]
    r = ca.SX.sym("r", 9)  # [q_d, q_d', q_d'']
    p = ca.SX.sym("p", len(names))
    P = {n: p[i] for i, n in enumerate(names)}
    fe = joint_frontend(model, x[0:9], y, P["wc_v_rad_s"], P["wc_a_rad_s"], dt, velocity, q_jerk)
    v, Ma, Ca, A = fe["v"], fe["M_a"], fe["C_a"], fe["A"]
    qd, vd, ad = r[0:3], r[3:6], r[6:9]
    zeta, tau_prev = x[9:12], x[12:15]
    e = y - qd
    ed = v - vd
    L = ca.DM(L_RING)
    if kind in ("ajs", "ajs-paper"):
        lam_, beta = P["Lambda_1_s"], P["beta_1_s"]
        E = e + beta * zeta
        Ed = ed + beta * (L @ e)
        vr = vd - beta * (L @ e) - lam_ * E
        ar = ad - beta * (L @ ed) - lam_ * Ed
        s = Ed + lam_ * E  # combined error r (003 eq. 28)
        tau0 = Ma @ ar + Ca @ vr + fe["f_a"] - P["K_r_Nms"] * s - P["K_eps_Nm"] * (L @ E)
        zeta_next = zeta + dt * (L @ e)
        extra = [E]
    elif kind == "tracking-i":
        lam_, beta = P["Lambda_1_s"], P["beta_1_s"]
        E = e + beta * zeta
        Ed = ed + beta * e
        vr = vd - beta * e - lam_ * E
        ar = ad - beta * ed - lam_ * Ed
        s = Ed + lam_ * E
        tau0 = Ma @ ar + Ca @ vr + fe["f_a"] - P["K_D_Nms"] * s
        zeta_next = zeta + dt * e
        extra = [E]
    else:
        lam_ = P["Lambda_1_s"]
        vr = vd - lam_ * e
        ar = ad - lam_ * ed
        s = ed + lam_ * e  # 003 eq. 45
        tau0 = Ma @ ar + Ca @ vr + fe["f_a"] - P["K_D_Nms"] * s
        zeta_next = zeta
        extra = [ca.SX.zeros(3)]
    lam_hat = (A @ (tau_prev - Ma @ fe["a"] - Ca @ v - fe["f_a"])) / (A @ A.T)
    if kind == "ajs-paper":
        # the paper's internal-force compensation: the multiplier the measured motion
        # implies (003 eq. 16 with the previous torque and the estimated acceleration)
        tau0 = tau0 - A.T @ (A @ tau0) / (A @ A.T) + A.T * lam_hat
    tau, status, lam_c = finish_torque(tau0, A, p_mod.tau_max_Nm, y, project=kind != "ajs-paper")
    if kind == "ajs-paper":
        lam_c = lam_hat  # the internal-force multiplier the command carries
    eps = ca.DM(S_RING) @ e
    diag = ca.vertcat(e, eps, s, *extra, lam_hat, lam_c, fe["q_e"])
    xn = ca.vertcat(fe["x_diff_next"], zeta_next, tau)
    f = ca.Function(
        f"p3rrr_{kind.replace('-', '_')}", [x, y, r, p], [tau, xn, status, diag], ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"]
    )

    def init(y0: np.ndarray) -> np.ndarray:
        return np.r_[frontend_init(y0, velocity), np.zeros(6)]

    diag_names = (
        [f"e{i + 1}_rad" for i in range(3)]
        + [f"eps{i + 1}_rad" for i in range(3)]
        + [f"s{i + 1}_rad_s" for i in range(3)]
        + [f"E{i + 1}_rad" for i in range(3)]
        + ["lambda_hat_Nm", "lambda_c_Nm", "x_m", "y_m"]
    )
    return CasadiLaw(
        kind,
        f,
        dt,
        np.zeros(15),
        np.array([p0[n] for n in names], dtype=float),
        init=init,
        y_names=[f"q_a{i + 1}_rad" for i in range(3)],
        r_names=JOINT_REF_NAMES,
        u_names=[f"tau_a{i + 1}_Nm" for i in range(3)],
        diag_names=diag_names,
    )


def build_ajs_law(
    model: Planar3RRR,
    *,
    dt_s: float | None = None,
    gains: dict | None = None,
    velocity: str = "diff-lpf",
    q_jerk: float = 1e3,
    internal_force: str = "projection",
) -> CasadiLaw:
    r"""The AJ-S law (003 eq. 32/33, reconstructed) as a :class:`CasadiLaw`.

    ``internal_force="projection"`` (law ``"ajs"``): the internal-force term cancels
    the internal component of the other four parts (minimum-norm torque).
    ``internal_force="measured"`` (law ``"ajs-paper"``): the term is
    :math:`A^T\hat\lambda`, the multiplier the *measured* motion implies (003
    eq. 16 with the previous torque and the differentiated, filtered acceleration),
    as the paper computes it. Property of that form (stated, measured in the seed-003
    experiment): since :math:`A\tau_{k-1} = \hat\lambda_{k-1}`, on a rigid closed
    chain :math:`\hat\lambda_k = \hat\lambda_{k-1} + \lambda(\tau_{0,k-1}) +` estimation
    error, i.e. the commanded internal load is a unit-gain integrator of the internal
    load the feasible torque produces plus the acceleration-estimate noise along
    :math:`A`: it does not change the task-space motion of a rigid mechanism and
    winds up the gears of a compliant one (no internal-force feedback closes it).

    ``y = q_a`` (3 encoder angles [rad]); ``r = [q_d, q_d', q_d'']`` (9);
    ``p = [Lambda, K_r, beta, K_eps, wc_v, wc_a]`` (:data:`AJS_PARAM_NAMES`, scalar
    diagonal gains); ``u = tau_a`` (3) [N m]; state
    ``[front-end (9), zeta = int L e dt, tau_prev]`` (15); ``velocity`` selects the
    front-end (:func:`velocity_expr`: ``"diff-lpf"``, the paper's, or ``"kalman"``).

    Stability (Lyapunov argument, reconstruction of 003 Theorem 1)
    ---------------------------------------------------------------
    Take the active-joint model (003 eq. 14), :math:`M_a q'' + C_a q' + f_a + A^T\lambda
    = \tau_a`, with exact model and friction compensation and the internal-force term
    compensated (:math:`A^T\lambda_c = A^T\lambda`, the paper's assumption). Subtracting
    the law gives the closed loop (003 eq. 36)

    .. math::

        M_a r' + C_a r + K_r r + K_\varepsilon L E = 0 .

    Choose

    .. math::

        V = \tfrac12 r^T M_a r + \tfrac12 K_\varepsilon E^T L E \;\ge 0

    (:math:`M_a` positive definite, :math:`L = S^T S` positive semi-definite, so
    :math:`E^T L E = |S E|^2 = |\varepsilon(E)|^2`). With the skew-symmetry of
    :math:`M_a' - 2C_a` (:math:`C_a = Q^T(MQ' + CQ)`, checked in the model tests) and
    :math:`r = E' + \Lambda E` (scalar :math:`\Lambda`, so it commutes with :math:`L`),

    .. math::

        V' = r^T(-K_r r - K_\varepsilon L E) + K_\varepsilon E^T L E'
           = -r^T K_r r - K_\varepsilon \Lambda\, E^T L E
           = -r^T K_r r - K_\varepsilon \Lambda\, |S E|^2 \le 0 .

    Hence :math:`r`, :math:`S E` are bounded and square integrable; bounded references
    (003 Assumption 1) make :math:`r'` bounded (closed loop), so :math:`V''` is bounded,
    :math:`V'` uniformly continuous and Barbalat's lemma gives :math:`r \to 0`,
    :math:`S E \to 0`. :math:`r = E' + \Lambda E` is a stable first-order filter, so
    :math:`E, E' \to 0`, and :math:`E' = e' + \beta L e` with :math:`E \to 0` gives
    :math:`e \to 0` and :math:`\varepsilon = S e \to 0`: tracking and synchronisation
    errors converge (003 Theorem 1).

    Caveat (the paper's too): on the real closed chain the multiplier is set by the
    constraint, not by the law, so the closed loop carries an extra :math:`A^T\mu`
    and :math:`V'` an extra :math:`\mu\, A r`, with
    :math:`A r = -A q_r' = A(\beta L e + \Lambda E) + O(|e|^2)`: zero when the
    reference velocity :math:`q_r'` is a feasible motion, not in general (:math:`L e`
    need not lie in the range of :math:`J`). The argument is therefore exact for the
    feasible part of :math:`r` and the rest is a perturbation that vanishes with the
    errors. Convergence of the implemented (projected, minimum-norm) law on the
    mismatched plant is checked by simulation.
    """
    if internal_force not in ("projection", "measured"):
        from optctl.exceptions import ConfigError

        raise ConfigError(f"internal_force must be 'projection' or 'measured', got {internal_force!r}")
    kind = "ajs" if internal_force == "projection" else "ajs-paper"
    return build_joint_law(model, kind, dt_s=dt_s, gains=gains, velocity=velocity, q_jerk=q_jerk)
