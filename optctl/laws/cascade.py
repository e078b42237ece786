r"""Observer-based cascade control of hydraulic actuators (seed 001), per leg and composed.

Pi & Wang, *Observer-based cascade control of a 6-DOF parallel hydraulic manipulator
in joint space coordinate*, Mechatronics 20 (2010) 648-655 (seed 001); equations and
signs as restated in ``shared/docs/seed-equations.md`` section 001.

Structure (paper Fig. 3), per actuator :math:`i`, joint space (no platform dynamics,
no forward kinematics):

1. **Velocity estimate** :math:`\hat v` from the measured length: the seeds'
   difference + low-pass (:mod:`optctl.estimators.differentiator`) or the steady-state
   Kalman filter (:mod:`optctl.estimators.kalman`).
2. **Disturbance observer** :math:`\hat F_d` (:mod:`optctl.estimators.dob`, eqs. 18-25),
   or a fixed prior estimate (paper Fig. 12: 1200 / 1250 / 1300 N).
3. **Outer loop** (sliding mode with boundary layer, eqs. 38-53), design model
   :math:`\ddot x_L = w + b F_p`, :math:`w = -F_d/m`, :math:`b = 1/m`:

   .. math::

       \tilde x = x_L - x_d, \quad s = \dot{\tilde x} + \lambda \tilde x, \quad
       F_{pd} = m\,(\ddot x_d - \lambda \dot{\tilde x} - k\,\mathrm{sat}(s/\phi)) + \hat F_d .

   *Lyapunov argument.* With :math:`V = s^2/2` and an ideal inner loop
   (:math:`F_p = F_{pd}`),
   :math:`\dot s = w + b F_p - \ddot x_d + \lambda\dot{\tilde x}
   = (w - \hat w) - k\,\mathrm{sat}(s/\phi)`, :math:`\hat w = -\hat F_d/m`. If
   :math:`|w - \hat w| = |e_d|/m \le \zeta` and :math:`k = \zeta + \eta`, then outside
   the boundary layer (:math:`|s| > \phi`)
   :math:`\tfrac12 \tfrac{d}{dt}s^2 = s(w-\hat w) - k|s| \le -\eta |s|`, so :math:`s`
   reaches :math:`|s| \le \phi` in finite time :math:`\le |s(0)|/\eta` and stays there;
   inside it :math:`\tilde x` obeys :math:`\dot{\tilde x} + \lambda\tilde x = s`, hence
   :math:`|\tilde x| \to \le \phi/\lambda` (and :math:`|\dot{\tilde x}| \le 2\phi`). The
   observer (:math:`\dot e_d = -k_o e_d`) shrinks :math:`\zeta` exponentially, which is
   why the bound on the raw disturbance is not needed (paper Section 3.3).
4. **Inner loop** (feedback linearisation, eqs. 29-37): design model
   :math:`\dot F_p = f + g u` (:func:`optctl.models.hydraulics.inner_loop_fg`),

   .. math::

       v = \dot F_{pd} - k_i (F_p - F_{pd}), \qquad u = (v - f)/g
       \;\Rightarrow\; \dot e_F = -k_i e_F, \quad e_F = F_p - F_{pd},

   with the flow branch chosen by :math:`\mathrm{sign}(v - f)` (:math:`g > 0` on
   both branches, so :math:`\mathrm{sign}\,u = \mathrm{sign}(v - f)`).

   The feedback-linearising part is eq. 34's :math:`-f` and :math:`1/g` (the drift of
   eq. 32 and the :math:`\sqrt{\Delta P}`/volume-dependent gain of eq. 33);
   ``feedback_linearisation=False`` replaces them by the constant :math:`1/g_0`
   (:func:`inner_loop_expr`, :func:`g_linear`): the per-term ablation of issue 15
   section 4 (``cascade-nofl`` in seed 001).

Discrete implementation choices (documented deviations from the continuous paper):

- :math:`\dot F_{pd}` is a **filtered backward difference**,
  :math:`\dot F_{pd,k} \approx \mathrm{LPF}_{\omega_F}\{(F_{pd,k} - F_{pd,k-1})/T\}`,
  scaled by ``kff`` (1 = full feed-forward). The analytic derivative would need the
  acceleration (through :math:`\dot{\tilde x}` and :math:`\dot{\hat F}_d`), which the paper
  avoids on purpose.
- **Saturation**: :math:`F_{pd}` is clamped to the force range the supply can
  produce, :math:`[A_1 P_r - A_2 P_s,\ A_1 P_s - A_2 P_r]`, *before* the difference
  (so the feed-forward does not wind up on an unreachable force); the valve command
  is clamped to :math:`\pm u_{max}`. No controller state integrates the command, so
  no further anti-windup is needed; the observer uses the *measured* force, so it
  stays consistent when the valve saturates. Either clamp sets status ``SATURATED``.
- :math:`g` is floored at a small positive value (pressures measured beyond supply
  would otherwise make :math:`g \le 0`).
- **Sampling**: the law is the continuous-time design evaluated once per period with
  the command held. :math:`f` is dominated by :math:`-\beta_e (A_1^2/V_1 + A_2^2/V_2)\dot x_L`,
  which drifts within a period as the load accelerates, so at 500 Hz on a 120 kg leg
  load (hydraulic natural frequency 272 rad/s, :math:`\omega_h T = 0.54`) the force
  error decays with an effective time constant of about :math:`1.46/k_i`, not
  :math:`1/k_i`; at 50 kHz the :math:`1/k_i` law holds within 5 %
  (``tests/test_cascade.py``).
- **Design mass**: the paper's :math:`m` is the piston mass (payload lumped in
  :math:`F_d`). The outer loop's authority scales with :math:`m` (it commands
  :math:`m\,(\ldots)` on top of :math:`\hat F_d`); with the 12 kg rod/piston mass of
  ``zju6dof`` it cannot overcome the inner loop's velocity-dependent force errors and
  the platform drifts to an end stop, so the experiments tune :math:`m` (from the
  leg's share of the moving mass, which is also :func:`build_cascade_law`'s default,
  :func:`default_design_mass_kg`). ``m_kg`` is a run-time parameter.
- **Bad inputs**: any non-finite measurement, reference, parameter or state gives
  :math:`u = 0` (valve centred: the legs hold), the state unchanged and status
  ``E_NONFINITE``; the test is :math:`|x| < \infty` (false for NaN and inf).

Builders: :func:`inner_loop_expr` and :func:`sliding_outer_expr` (casadi expressions,
reusable by other outer loops, MPC and codegen), :class:`OuterLoop` (plug-in outer
law), :func:`build_cascade_law_n` (``n`` independent legs) and
:func:`build_cascade_law` (a :class:`~optctl.models.stewart.Platform`'s legs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from optctl.estimators.differentiator import diff_lpf_expr, lowpass_expr
from optctl.estimators.dob import dob_expr, dob_gains
from optctl.estimators.kalman import const_accel_model, measurement_variance, steady_state_gain
from optctl.exceptions import ConfigError
from optctl.models.hydraulics import CylinderParams, chamber_volumes, fluid_force, inner_loop_fg
from optctl.protocol import CasadiLaw, Status

__all__ = [
    "force_limits",
    "g_floor",
    "inner_loop_expr",
    "sliding_outer_expr",
    "OuterLoop",
    "sliding_outer",
    "CASCADE_PARAMS",
    "build_cascade_law_n",
    "build_cascade_law",
    "default_design_mass_kg",
    "build_pose_cascade_law",
    "build_outer_force_law",
]


def force_limits(cyl: CylinderParams) -> tuple[float, float]:
    """Net fluid force range ``(F_min, F_max)`` [N] the supply/return pressures allow."""
    return (
        cyl.A1_m2 * cyl.p_return_Pa - cyl.A2_m2 * cyl.p_supply_Pa,
        cyl.A1_m2 * cyl.p_supply_Pa - cyl.A2_m2 * cyl.p_return_Pa,
    )


def g_floor(cyl: CylinderParams, fraction: float = 0.02) -> float:
    """Lower bound on the input gain ``g`` [N/s]: ``fraction`` of g at mid-stroke, mid-pressure."""
    Pm = 0.5 * (cyl.p_supply_Pa + cyl.p_return_Pa)
    _, g = inner_loop_fg(0.5 * cyl.stroke_m, 0.0, Pm, Pm, 1.0, cyl)
    return fraction * float(g)


def g_linear(cyl: CylinderParams) -> float:
    r"""The constant input gain :math:`g_0` [N/s] of the force loop without feedback
    linearisation: eq. 33 at mid-stroke, zero velocity, both chambers at
    :math:`(P_s + P_r)/2` (the branches coincide there), i.e. ``g_floor(cyl, 1.0)``."""
    return g_floor(cyl, 1.0)


def inner_loop_expr(cyl: CylinderParams, xL, vL, P1, P2, Fpd, dFpd, ki, *, u_max: float | None = None,
                    feedback_linearisation: bool = True):
    r"""Feedback-linearising force loop for one or more legs (casadi expressions).

    .. math::

        v = \dot F_{pd} - k_i (F_p - F_{pd}),\quad
        u = \mathrm{sat}_{u_{max}}\!\left(\frac{v - f}{g_{\mathrm{sign}(v-f)}}\right)

    The **feedback linearisation** is the inversion of the force dynamics
    :math:`\dot F_p = f + g u` (seed 001 eqs. 31-33) in the control choice
    :math:`u = (v - f)/g` (eq. 34): subtracting the drift

    .. math::

        f = -\dot x_L \beta_e \Big(\frac{A_1^2}{V_1} + \frac{A_2^2}{V_2}\Big)
            - \beta_e C_t (P_1 - P_2)\Big(\frac{A_1}{V_1} + \frac{A_2}{V_2}\Big)
        \qquad \text{(eq. 32: motion-induced compression and leakage)}

    and dividing by the state-dependent input gain

    .. math::

        g = \beta_e k_a k_q \Big(\frac{A_1\sqrt{\Delta P_1}}{V_1} + \frac{A_2\sqrt{\Delta P_2}}{V_2}\Big)
        \qquad \text{(eq. 33: orifice law } \sqrt{P_s - P}\text{ and chamber volumes)},

    which together make :math:`\dot e_F = -k_i e_F` (eq. 36) exact on the design model.
    With ``feedback_linearisation=False`` (the ablation "no feedback linearisation",
    issue 15 section 4) both are removed: :math:`f` is dropped and :math:`g` is frozen
    at its value :math:`g_0` at mid-stroke, zero velocity and both chambers at the mean
    pressure :math:`(P_s + P_r)/2` (where the two flow branches coincide,
    :math:`\Delta P_{1,2} = (P_s - P_r)/2`),

    .. math::

        u = \mathrm{sat}_{u_{max}}\!\left(\frac{v}{g_0}\right)
          = \mathrm{sat}_{u_{max}}\!\left(\frac{\dot F_{pd} - k_i (F_p - F_{pd})}{g_0}\right),

    a linear force loop (proportional force feedback plus force-rate feed-forward) with
    the same gain :math:`k_i` at the linearisation point. Eq. 35 (:math:`v`) is unchanged.

    Parameters
    ----------
    cyl : CylinderParams
        Design-model cylinder (constant :math:`\beta_e`, static valve).
    xL, vL : piston displacement [m] and velocity estimate [m/s]
    P1, P2 : measured chamber pressures [Pa]
    Fpd, dFpd : desired net force [N] and its time derivative [N/s]
    ki : force error gain [1/s] (paper: 30)
    u_max : command limit (default ``cyl.u_max``)
    feedback_linearisation : bool
        ``True`` (default): the paper's law, eq. 34. ``False``: :math:`u = v/g_0` (above).

    Returns
    -------
    dict
        ``u`` saturated command, ``u_raw``, ``Fp`` measured force [N], ``f`` [N/s]
        (the model drift, eq. 32; computed in both modes, used only with the
        linearisation), ``g`` [N/s] (the gain divided by: eq. 33 or :math:`g_0`),
        ``v`` [N/s], ``sat`` (1 where the command saturated).
    """
    umax = cyl.u_max if u_max is None else u_max
    Fp = fluid_force(P1, P2, cyl)
    v = dFpd - ki * (Fp - Fpd)
    f, g_ext = inner_loop_fg(xL, vL, P1, P2, 1.0, cyl)
    _, g_ret = inner_loop_fg(xL, vL, P1, P2, -1.0, cyl)
    if feedback_linearisation:
        g = ca.if_else(v - f >= 0, g_ext, g_ret)
        g = ca.fmax(g, g_floor(cyl))
        u_raw = (v - f) / g
    else:
        g = g_linear(cyl) + 0 * v  # the constant g_0, shaped like v
        u_raw = v / g
    u = ca.fmin(ca.fmax(u_raw, -umax), umax)
    return {"u": u, "u_raw": u_raw, "Fp": Fp, "f": f, "g": g, "v": v, "sat": ca.fabs(u_raw) > umax}


def sliding_outer_expr(xt, xt_dot, qdd_d, Fd_hat, m, lam, phi, k):
    r"""Sliding-mode outer loop with boundary layer (seed 001 eqs. 43-51).

    .. math::

        s = \dot{\tilde x} + \lambda\tilde x,\qquad
        F_{pd} = m\,(\ddot x_d - \lambda\dot{\tilde x} - k\,\mathrm{sat}(s/\phi)) + \hat F_d

    ``xt = x_L - x_d`` [m], ``xt_dot`` [m/s], ``qdd_d`` [m/s^2], ``Fd_hat`` [N],
    ``m`` [kg], ``lam`` [1/s], ``phi`` [m/s], ``k`` [m/s^2] (``k = zeta + eta``).
    Returns ``(Fpd, s)``.
    """
    s = xt_dot + lam * xt
    sat = ca.fmin(ca.fmax(s / phi, -1), 1)
    return m * (qdd_d - lam * xt_dot - k * sat) + Fd_hat, s


@dataclass(frozen=True)
class OuterLoop:
    r"""A plug-in outer (motion) loop producing the desired leg forces.

    ``expr(e, e_dot, qdd_d, Fd_hat, m, p) -> (Fpd (n), s (n))`` on casadi column
    vectors over all ``n`` legs (so cross-coupled laws such as seed 000's synchronous
    loop can mix legs); ``p`` is the loop's own parameter slice, named by
    ``param_names`` with defaults ``defaults``.
    """

    name: str
    param_names: tuple[str, ...]
    defaults: tuple[float, ...]
    expr: Callable = field(compare=False)


def _sliding(e, ed, qdd_d, Fd_hat, m, p):
    return sliding_outer_expr(e, ed, qdd_d, Fd_hat, m, p[0], p[1], p[2])


def sliding_outer(lam: float = 1.0, phi: float = 0.3, k: float = 10.0) -> OuterLoop:
    """The paper's sliding outer loop (defaults: paper gains ``lam=1, phi=0.3, k=eta=10``)."""
    return OuterLoop("sliding", ("lam_per_s", "phi_m_s", "k_m_s2"), (lam, phi, k), _sliding)


# Parameter vector of the composed law: common block, then the outer loop's block,
# then the fixed prior disturbance (n values; unused when dob=True).
CASCADE_PARAMS = ("ki_per_s", "ko_per_s", "m_kg", "wc_v_rad_s", "wc_a_rad_s", "wc_F_rad_s", "kff")


def _finite_all(*vecs) -> ca.SX:
    ok = ca.SX(1)
    for v in vecs:
        for e in ca.vertsplit(ca.vec(v)) if v.numel() else []:
            ok = ok * (ca.fabs(e) < ca.inf)
    return ok


def build_cascade_law_n(
    n: int,
    cylinder: CylinderParams,
    q0_m: float | np.ndarray,
    dt_s: float = 0.002,
    *,
    outer: OuterLoop | str = "sliding",
    dob: bool = True,
    Fd_prior_N: float | Sequence[float] = 0.0,
    velocity: str = "diff",
    feedback_linearisation: bool = True,
    ki: float = 30.0,
    ko: float = 60.0,
    m_kg: float = 12.0,
    wc_v_rad_s: float = 2 * np.pi * 20,
    wc_a_rad_s: float = 2 * np.pi * 10,
    wc_F_rad_s: float = 2 * np.pi * 20,
    kff: float = 1.0,
    kalman_q_jerk: float = 10.0,
    kalman_R_m2: float | None = None,
    name: str = "cascade",
    ki_per_s: float | None = None,
    ko_per_s: float | None = None,
    **outer_params: float,
) -> CasadiLaw:
    r"""The cascade law over ``n`` legs as one :class:`CasadiLaw` step.

    Signals: ``y = [q (n) m, P1 (n) Pa, P2 (n) Pa]``, ``r = [q_d (n) m, qd_d (n) m/s,
    qdd_d (n) m/s^2]``, ``u`` = valve commands (n, normalised). State
    ``[velocity estimator (3n), lambda (n, DOB only), Fpd_{k-1} (n), dFpd_f (n)]``.
    Parameters ``p = [ki, ko, m, wc_v, wc_a, wc_F, kff, <outer params>, Fd_prior (n)]``
    (see ``law.param_names``). Diagnostics ``[Fp, Fpd, Fd_hat, v_hat, s]`` (n each).

    Parameters
    ----------
    n : int
        Number of legs.
    cylinder : CylinderParams
        Design model of each leg.
    q0_m : float or (n,)
        Leg length at zero piston displacement, :math:`x_L = q - q_0` [m].
    outer : OuterLoop or "sliding"
        Outer loop; ``"sliding"`` is :func:`sliding_outer` with the paper's gains.
    dob : bool
        Use the disturbance observer; else the fixed prior ``Fd_prior_N`` (paper Fig. 12).
    velocity : {"diff", "kalman"}
        Difference + LPF (seeds) or the steady-state Kalman filter (gain fixed at
        build from ``kalman_q_jerk`` [m^2/s^5] and ``kalman_R_m2`` [m^2]).
    feedback_linearisation : bool
        ``True`` (default): the paper's feedback-linearising force loop, eq. 34
        :math:`u = (v - f)/g` with :math:`f, g` of eqs. 32-33. ``False``: the ablation
        without it, :math:`u = v/g_0` with the constant gain :math:`g_0` of
        :func:`g_linear` (:func:`inner_loop_expr`); everything else (velocity estimate,
        observer or prior, outer loop, clamps, parameter vector, state) is unchanged,
        so the same gains run in both.
    ki, ko : float
        Force loop and observer gains [1/s] (paper: 30, 60).
    m_kg : float
        Design mass of the piston model [kg] (paper: the piston mass).
    wc_v_rad_s, wc_a_rad_s, wc_F_rad_s : float
        Velocity / acceleration / force-derivative filter cut-offs [rad/s].
    kff : float
        Weight of the :math:`\dot F_{pd}` feed-forward (1 = paper).
    ki_per_s, ko_per_s : float, optional
        The same gains as ``ki``, ``ko`` under their parameter names (``law.p_names``,
        the saved gains files); give one spelling, not both.
    **outer_params : float
        Defaults of the outer loop's parameters by their names (sliding:
        ``lam_per_s``, ``phi_m_s``, ``k_m_s2``), replacing ``outer.defaults``.

    Every keyword that is a parameter sets that parameter's default by the name it
    has in ``law.p_names``: ``build_cascade_law_n(..., name=v)`` equals
    ``build_cascade_law_n(...).with_params(name=v)`` (``tests/test_builder_keywords.py``).
    """
    for alias, given, legacy, default in (("ki_per_s", ki_per_s, "ki", 30.0), ("ko_per_s", ko_per_s, "ko", 60.0)):
        if given is not None:
            if (ki if legacy == "ki" else ko) != default:
                raise ConfigError(f"build_cascade_law_n: give {alias} or {legacy}, not both")
    ki = ki if ki_per_s is None else float(ki_per_s)
    ko = ko if ko_per_s is None else float(ko_per_s)
    if n < 1 or not dt_s > 0:
        raise ConfigError(f"build_cascade_law_n: need n >= 1 and dt_s > 0, got {n}, {dt_s}")
    if velocity not in ("diff", "kalman"):
        raise ConfigError(f"build_cascade_law_n: velocity must be 'diff' or 'kalman', got {velocity!r}")
    if isinstance(outer, str):
        if outer != "sliding":
            raise ConfigError(f"build_cascade_law_n: unknown outer loop {outer!r} (use 'sliding' or an OuterLoop)")
        outer = sliding_outer()
    unknown = sorted(set(outer_params) - set(outer.param_names))
    if unknown:
        raise ConfigError(
            f"build_cascade_law_n: unknown keyword(s) {unknown}; the outer loop {outer.name!r} has parameters "
            f"{list(outer.param_names)}"
        )
    if outer_params:
        outer = OuterLoop(outer.name, outer.param_names,
                          tuple(float(outer_params.get(k, d)) for k, d in zip(outer.param_names, outer.defaults)),
                          outer.expr)
    q0 = np.broadcast_to(np.asarray(q0_m, dtype=float), (n,)).copy()
    prior = np.broadcast_to(np.asarray(Fd_prior_N, dtype=float), (n,)).copy()
    n_out = len(outer.param_names)
    n_vel = 3 * n
    nx = n_vel + (n if dob else 0) + 2 * n
    x = ca.SX.sym("x", nx)
    y = ca.SX.sym("y", 3 * n)
    r = ca.SX.sym("r", 3 * n)
    p = ca.SX.sym("p", len(CASCADE_PARAMS) + n_out + n)
    ki_, ko_, m_, wcv, wca, wcF, kff_ = (p[i] for i in range(len(CASCADE_PARAMS)))
    p_out = p[len(CASCADE_PARAMS) : len(CASCADE_PARAMS) + n_out]
    Fd_prior = p[len(CASCADE_PARAMS) + n_out :]
    q, P1, P2 = y[:n], y[n : 2 * n], y[2 * n :]
    q_d, qd_d, qdd_d = r[:n], r[n : 2 * n], r[2 * n :]
    xs_vel = x[:n_vel]
    off = n_vel
    if dob:
        lam = x[off : off + n]
        off += n
    Fpd_prev, dF_prev = x[off : off + n], x[off + n : off + 2 * n]

    # 1. velocity estimate
    if velocity == "diff":
        v_hat, _, xn_vel = diff_lpf_expr(xs_vel, q, wcv, wca, dt_s)
    else:
        R = measurement_variance(1e-5, 5e-6) if kalman_R_m2 is None else kalman_R_m2
        K = ca.DM(steady_state_gain(dt_s, kalman_q_jerk, R))
        F, _ = const_accel_model(dt_s, 1.0)
        posts, vs = [], []
        for i in range(n):
            xi = ca.DM(F) @ xs_vel[3 * i : 3 * i + 3]
            xi = xi + K * (q[i] - xi[0])
            posts.append(xi)
            vs.append(xi[1])
        v_hat, xn_vel = ca.vertcat(*vs), ca.vertcat(*posts)
    xL = q - ca.DM(q0)
    Fp = fluid_force(P1, P2, cylinder)
    # 2. disturbance estimate
    if dob:
        Fd_hat, lam_next = dob_expr(lam, Fp, v_hat, ko_, m_, dt_s)
    else:
        Fd_hat = Fd_prior
    # 3. outer loop
    e = q - q_d
    ed = v_hat - qd_d
    Fpd_raw, s = outer.expr(e, ed, qdd_d, Fd_hat, m_, p_out)
    Fmin, Fmax = force_limits(cylinder)
    Fpd = ca.fmin(ca.fmax(Fpd_raw, Fmin), Fmax)
    dF = lowpass_expr(dF_prev, (Fpd - Fpd_prev) / dt_s, wcF, dt_s)
    # 4. inner loop
    il = inner_loop_expr(cylinder, xL, v_hat, P1, P2, Fpd, kff_ * dF, ki_,
                         feedback_linearisation=bool(feedback_linearisation))
    sat_any = ca.SX(0)
    for i in range(n):
        sat_any = ca.fmax(sat_any, ca.fmax(il["sat"][i], ca.fabs(Fpd_raw[i] - Fpd[i]) > 0))
    xn = ca.vertcat(xn_vel, lam_next, Fpd, dF) if dob else ca.vertcat(xn_vel, Fpd, dF)
    ok = _finite_all(x, y, r, p)
    u = ca.if_else(ok, il["u"], ca.DM.zeros(n))
    x_next = ca.if_else(ok, xn, x)
    st = ca.if_else(ok, ca.if_else(sat_any, float(Status.SATURATED), float(Status.OK)), float(Status.E_NONFINITE))
    diag = ca.vertcat(Fp, Fpd, Fd_hat, v_hat, s)
    diag = ca.if_else(ok, diag, ca.DM.zeros(5 * n))
    fname = name.replace("-", "_")
    fn = ca.Function(fname, [x, y, r, p], [u, x_next, st, diag], ["x", "y", "r", "p"],
                     ["u", "x_next", "status", "diag"])

    p0 = np.concatenate([[ki, ko, m_kg, wc_v_rad_s, wc_a_rad_s, wc_F_rad_s, kff], outer.defaults, prior])
    a_dob, c_d = dob_gains(float(ko), float(m_kg), dt_s)
    A1, A2 = cylinder.A1_m2, cylinder.A2_m2

    def init(y0: np.ndarray) -> np.ndarray:
        y0 = np.asarray(y0, dtype=float).reshape(-1)
        q_0 = np.where(np.isfinite(y0[:n]), y0[:n], q0)
        Fp0 = A1 * y0[n : 2 * n] - A2 * y0[2 * n :]
        Fp0 = np.where(np.isfinite(Fp0), Fp0, 0.0)
        if velocity == "diff":
            s_vel = np.concatenate([q_0, np.zeros(2 * n)])
        else:
            s_vel = np.column_stack([q_0, np.zeros(n), np.zeros(n)]).reshape(-1)
        parts = [s_vel]
        if dob:
            parts.append(Fp0.copy())  # Fd_hat(0) = Fp(0): at rest the fluid force carries the load
        parts += [Fp0.copy(), np.zeros(n)]
        return np.concatenate(parts)

    law = CasadiLaw(
        name,
        fn,
        dt_s,
        init(np.concatenate([q0, np.zeros(2 * n)])),
        p0,
        init=init,
        y_names=[f"q{i}" for i in range(n)] + [f"P1_{i}" for i in range(n)] + [f"P2_{i}" for i in range(n)],
        r_names=[f"q_d{i}" for i in range(n)] + [f"qd_d{i}" for i in range(n)] + [f"qdd_d{i}" for i in range(n)],
        u_names=[f"u{i}" for i in range(n)],
        diag_names=[f"{s}{i}" for s in ("Fp", "Fpd", "Fd_hat", "v_hat", "s") for i in range(n)],
    )
    law.param_names = tuple(CASCADE_PARAMS) + tuple(outer.param_names) + tuple(f"Fd_prior{i}_N" for i in range(n))
    law.n_legs = n
    law.dob_constants = (a_dob, c_d)
    return law


def default_design_mass_kg(platform) -> float:
    """Default design mass of the cascade's piston model [kg]: the leg's share of the
    moving mass, ``platform.params.m_rod_kg + platform.params.m_kg / platform.n``."""
    return float(platform.params.m_rod_kg + platform.params.m_kg / platform.n)


def build_cascade_law(platform, cylinder: CylinderParams | None = None, outer: OuterLoop | str = "sliding",
                      dob: bool = True, **kw) -> CasadiLaw:
    """The cascade law for every leg of ``platform`` (a :class:`optctl.models.stewart.Platform`).

    ``cylinder`` defaults to ``platform.cylinder``; :math:`q_0` is the fully retracted
    leg length ``platform.params.q_min_m``. The design mass ``m_kg`` defaults to the
    leg's share of the moving mass, ``m_rod_kg + m_kg / n`` of the platform (where the
    seed experiments start their tuning), not the paper's piston mass: with the piston
    mass the default-gain law drifts to an end stop (module docstring, "Design mass";
    ``tests/test_rig.py`` holds neutral on a non-built-in rig with the default).
    Other keywords go to :func:`build_cascade_law_n`.
    """
    cyl = platform.cylinder if cylinder is None else cylinder
    kw.setdefault("m_kg", default_design_mass_kg(platform))
    return build_cascade_law_n(platform.n, cyl, platform.params.q_min_m, outer=outer, dob=dob, **kw)


def build_outer_force_law(n: int, dt_s: float = 0.002, *, outer: OuterLoop | str = "sliding", dob: bool = True,
                          ko: float = 60.0, m_kg: float = 12.0, Fd_prior_N: float = 0.0,
                          name: str = "outer_force") -> CasadiLaw:
    r"""Outer loop + observer alone, commanding forces (ideal inner loop / force actuators).

    ``y = [x (n) m, v (n) m/s, Fp (n) N]`` (measured position, velocity and net
    force), ``r = [x_d, xd_d, xdd_d]``, ``u = Fpd (n)`` [N], state ``lambda (n)``,
    ``p = [ko, m, <outer params>, Fd_prior (n)]``, diag ``[Fd_hat, s]``.
    Used to verify the outer loop independently of the hydraulics.
    """
    if isinstance(outer, str):
        outer = sliding_outer()
    n_out = len(outer.param_names)
    x = ca.SX.sym("x", n)
    y = ca.SX.sym("y", 3 * n)
    r = ca.SX.sym("r", 3 * n)
    p = ca.SX.sym("p", 2 + n_out + n)
    pos, vel, Fp = y[:n], y[n : 2 * n], y[2 * n :]
    if dob:
        Fd_hat, lam_next = dob_expr(x, Fp, vel, p[0], p[1], dt_s)
    else:
        Fd_hat, lam_next = p[2 + n_out :], x
    Fpd, s = outer.expr(pos - r[:n], vel - r[n : 2 * n], r[2 * n :], Fd_hat, p[1], p[2 : 2 + n_out])
    ok = _finite_all(x, y, r, p)
    fn = ca.Function(name.replace("-", "_"), [x, y, r, p],
                     [ca.if_else(ok, Fpd, ca.DM.zeros(n)), ca.if_else(ok, lam_next, x),
                      ca.if_else(ok, float(Status.OK), float(Status.E_NONFINITE)), ca.vertcat(Fd_hat, s)],
                     ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    p0 = np.concatenate([[ko, m_kg], outer.defaults, np.full(n, Fd_prior_N)])

    _, c_d0 = dob_gains(float(ko), float(m_kg), dt_s)

    def init(y0):
        y0 = np.asarray(y0, dtype=float)
        return y0[2 * n :] - c_d0 * y0[n : 2 * n]  # Fd_hat(0) = Fp(0)

    return CasadiLaw(name, fn, dt_s, np.zeros(n), p0, init=init if dob else None)


def build_pose_cascade_law(platform, name: str = "cascade_ik", **kw) -> CasadiLaw:
    r"""The complete 6-actuator controller: pose reference -> inverse kinematics -> the
    seed-001 cascade (velocity estimator, DOB, sliding outer loop, force inner loop).

    ``r = [X_d (6), Xd_d (6), Xdd_d (6)]`` (pose, pose rate, pose acceleration; m, rad)
    is mapped to the joint reference of :func:`build_cascade_law` by the platform's
    inverse kinematics :math:`q_d = \mathrm{ik}(X_d)` and its derivatives,

    .. math::

        \dot q_d = J(X_d)\,\dot X_d, \qquad
        \ddot q_d = J(X_d)\,\ddot X_d + \big(\partial_X (J \dot X_d)\big)\dot X_d,

    (:math:`J = \partial q / \partial X`, exact by CasADi's AD;
    :func:`optctl.sim.reference.joint_reference_function`), all in the same step
    function. Keywords go to :func:`build_cascade_law`.
    """
    from optctl.sim.reference import joint_reference_function

    inner = build_cascade_law(platform, **kw)
    f = inner.function
    X, Xd, Xdd = (ca.SX.sym(s, 6) for s in ("X_d", "Xd_d", "Xdd_d"))
    q, qd, qdd = joint_reference_function(platform)(X, Xd, Xdd)  # the simulator's own map
    x = ca.SX.sym("x", f.size1_in(0))
    y = ca.SX.sym("y", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(3))
    r = ca.vertcat(X, Xd, Xdd)
    out = f(x, y, ca.vertcat(q, qd, qdd), p)
    g = ca.Function(name, [x, y, r, p], list(out), ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    r_names = tuple(f"{s}{i}" for s in ("X_d", "Xd_d", "Xdd_d") for i in range(6))
    law = CasadiLaw(name, g, inner.dt_s, inner.initial_state(), inner.default_params(), init=inner.initial_state,
                    y_names=inner.y_names, r_names=r_names, u_names=inner.u_names, diag_names=inner.diag_names,
                    p_names=getattr(inner, "p_names", ()), x_names=getattr(inner, "x_names", ()))
    if hasattr(inner, "param_names"):
        law.param_names = inner.param_names
    return law
