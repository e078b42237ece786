r"""Compliant motion control of hydraulic parallel mechanisms (seed 002 (a) and (c)).

Two laws, each one :class:`~optctl.protocol.CasadiLaw` (one ``casadi.Function`` step,
explicit state, no hidden memory):

:func:`parallel_force_law` — 002 (a), the train carriage-end test rig (paper §II,
Eqs. (1)–(3)). Joint-space parallel position/force control of the six legs plus a PI
position loop with high-pass dynamic force feedback on the 7th (horizontal) actuator:

.. math::

    u_i &= k_{l,i}\,(l_{d,i} - l_i) + k_{f,i}\,(f_{d,i} - (f_i - f_{0,i})), \qquad l_d = \mathrm{IK}(X_d) \\
    u_7 &= k_{P7}\, e_7 + k_{I7} \textstyle\int e_7\,dt - u_{fp}, \qquad
    u_{fp} = k_{fp}\, \frac{T_p s}{T_p s + 1} f_7 , \qquad e_7 = l_{d7} - l_7 .

Errors are *desired minus measured* so every gain is positive. ``f`` is the axial
load-cell force (positive = leg pushes the platform), ``f_0`` its tare value taken at
start-up (load cells are zeroed at the start pose, so "desired actuator forces zero"
means "no change of leg force from the start" — the paper's static gravity load is
not commanded away). At equilibrium (``u = 0``) the force loop gives each leg the
compliance :math:`\Delta l = (k_f/k_l)\,\Delta f`. ``k_f = 0`` is the paper's "pure
position control" baseline. The high-pass is Tustin-discretised
(:mod:`optctl.filters`); the integral is forward Euler with conditional integration
(frozen while the command saturates, in the direction that would deepen it).

:func:`hybrid_impedance_law` — 002 (c), the auto-docking mechanism (§IV, Eqs.
(12)–(20)). Inner joint-space loop at the fast rate (500 Hz):

.. math::

    u_2 &= k_{fp}\,\frac{T_p s}{T_p s+1} P_L, \qquad P_L = P_1 - n_1 P_2,\quad n_1 = A_2/A_1 \\
    u &= k_P e_l + k_I \textstyle\int e_l\,dt - u_2, \qquad e_l = \mathrm{IK}(q_d) - l \\
    u_c &= h(P_L, u)\, u ,

and the outer loop at the slow rate (100 Hz):

.. math::

    q_d = k_{PI} \textstyle\int (e_q - e_{qd})\,dt
          + S\bigl[k_{FP}(F_d - F) + k_{FI} \textstyle\int (F_d - F)\,dt\bigr].

Two additions not in the paper, both needed on the simulated rig: the integrand of
the first term is clipped to ``v_max`` per axis (a speed limit of the generated
trajectory; without it a 170 mm retraction step commands 1 m/s and saturates every
valve), and the measured force passes a first-order low-pass (``T_F_s``, Tustin at
the outer rate) before the force PI — the force plate also reads the heavy
end-effector's inertial force :math:`m_E \ddot p`, and without the filter the force
integral feeds back :math:`k_{FI} m_E \dot p`, a velocity loop that destabilises
the platform. ``e_q`` is the measured relative pose (target minus end-effector, from vision),
``e_qd`` the desired one (from the task sequencer), ``F`` the force the end-effector
exerts on the environment (6-axis force plate), ``S`` the diagonal selection matrix.
The paper writes :math:`\int(e_{qd} - e_q)` with the relative pose taken the other
way round (end-effector minus target); the closed loop is the same. The integrator
starts at the measured start pose, so :math:`q_d` is an absolute pose command.

**Multi-rate in one step.** The law runs at the inner rate ``dt_s``; its state holds
a sample counter ``k`` and the held outer output ``q_d``. When ``k = 0`` the outer loop
samples ``e_q`` and ``F``, advances its integrators by ``N dt_s`` and updates ``q_d``;
otherwise ``q_d`` is held (ZOH). ``k ← (k+1) mod N`` with ``N = round(dt_outer/dt_s)``
(5 for 500/100 Hz). The runner and the generated C therefore see a single rate.
Between outer samples the inner loop follows a first-order hold (linear ramp from the
previous to the new ``q_d`` over the ``N`` inner steps, one outer period of delay):
a zero-order-held 100 Hz staircase makes the heavy end-effector ring at 100 Hz, and
the force plate reads that ringing as an inertial force.

**Flow-load compensation** :func:`flow_load_gain` (Eq. (14)). With chamber 1 the cap
side and :math:`n_1 = A_2/A_1`, steady flow continuity through a matched critically
lapped valve gives the cap flow :math:`Q_1 \propto x_v\sqrt{(p_s - P_L)/(1+n_1^3)}`
when extending and :math:`\propto x_v\sqrt{(n_1 p_s + P_L)/(1+n_1^3)}` when retracting
(derivation in the docstring), so

.. math::

    h(P_L, u) = \sqrt{\frac{p_s}{\max(k\,p_s - \operatorname{sign}(u) P_L,\ \delta\,p_s)}},
    \qquad k = \begin{cases} 1 & u \ge 0 \\ n_1 & u < 0 \end{cases}

makes the velocity gain independent of load and direction. The denominator is
clamped at :math:`\delta p_s` (``delta`` = 0.1 by default, so :math:`h \le 3.16`):
near :math:`P_L \to p_s` the exact formula diverges, and a real valve has no flow
left to give. The paper's text calls chamber 1 the rod side; only the cap-side
convention reproduces Eq. (14)'s branch factors, so that is the one used here.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.filters import filter_init, filter_step, highpass_coeffs, lowpass_coeffs
from optctl.protocol import CasadiLaw, Status

__all__ = [
    "flow_load_gain",
    "flow_load_gain_function",
    "load_pressure",
    "ParallelForceGains",
    "HybridImpedanceGains",
    "parallel_force_law",
    "hybrid_impedance_law",
]


def _sat(x: Any, lim: Any) -> Any:
    return ca.fmin(ca.fmax(x, -lim), lim)


def load_pressure(P1: Any, P2: Any, n1: float) -> Any:
    r"""Load pressure :math:`P_L = P_1 - n_1 P_2` [Pa] (002 Eq. (13); chamber 1 = cap side)."""
    return P1 - n1 * P2


def flow_load_gain(P_L: Any, u: Any, p_s: Any, n1: Any, delta: Any = 0.1) -> Any:
    r"""Flow-load compensation gain :math:`h(P_L, u)` of 002 Eq. (14), clamped.

    .. math::

        h = \sqrt{p_s / \max(k p_s - \operatorname{sign}(u) P_L,\ \delta p_s)},
        \quad k = 1\ (u \ge 0),\ n_1\ (u < 0),\ \operatorname{sign}(0) = +1.

    Derivation (matched valve, chamber 1 = cap, :math:`Q_2 = n_1 Q_1` at steady
    velocity): extending, :math:`P_2 = n_1^2 (p_s - P_1)` so
    :math:`p_s - P_1 = (p_s - P_L)/(1 + n_1^3)`; retracting,
    :math:`p_s - P_2 = n_1^2 P_1` so :math:`P_1 = (n_1 p_s + P_L)/(1+n_1^3)`.
    Multiplying the command by ``h`` makes the piston speed per unit command the same
    on both branches and for every load (return pressure neglected).

    Works on floats, numpy arrays (elementwise) and CasADi expressions. Always finite
    for finite inputs: :math:`1 \le h \cdot \sqrt{\delta}` is the bound,
    :math:`h \le 1/\sqrt{\delta}`.
    """
    if isinstance(P_L, (ca.SX, ca.MX, ca.DM)) or isinstance(u, (ca.SX, ca.MX, ca.DM)):
        pos = u >= 0
        k = ca.if_else(pos, 1.0, n1)
        sg = ca.if_else(pos, 1.0, -1.0)
        den = ca.fmax(k * p_s - sg * P_L, delta * p_s)
        return ca.sqrt(p_s / den)
    P_L = np.asarray(P_L, dtype=float)
    u = np.asarray(u, dtype=float)
    pos = u >= 0
    k = np.where(pos, 1.0, n1)
    sg = np.where(pos, 1.0, -1.0)
    den = np.maximum(k * p_s - sg * P_L, delta * p_s)
    out = np.sqrt(p_s / den)
    return float(out) if out.ndim == 0 else out


def flow_load_gain_function(n: int = 6) -> ca.Function:
    """``(P_L[n], u[n], p_s, n1, delta) -> h[n]`` as a ``casadi.Function``."""
    PL = ca.SX.sym("P_L", n)
    u = ca.SX.sym("u", n)
    ps = ca.SX.sym("p_s")
    n1 = ca.SX.sym("n1")
    de = ca.SX.sym("delta")
    return ca.Function("flow_load_gain", [PL, u, ps, n1, de], [flow_load_gain(PL, u, ps, n1, de)],
                       ["P_L", "u", "p_s", "n1", "delta"], ["h"])


def _finite(x: Any) -> Any:
    """1 where every element of ``x`` is finite (NaN and inf compare false)."""
    return ca.mmin(ca.fabs(x) < 1e300)


# -- 002 (a) -------------------------------------------------------------------------------


class ParallelForceGains:
    r"""Gains of :func:`parallel_force_law` (SI; valve commands normalised to [-1, 1]).

    Parameters
    ----------
    k_l_per_m : float or (6,)  position gain :math:`k_l` [1/m]
    k_f_per_N : float or (6,)  force gain :math:`k_f` [1/N] (0 = pure position control)
    kP7_per_m, kI7_per_m_s : 7th-actuator PI [1/m], [1/(m s)]
    k_fp_per_N : high-pass force feedback gain [1/N]
    Tp_s : high-pass time constant [s]
    """

    names = ("k_l_per_m", "k_f_per_N", "kP7_per_m", "kI7_per_m_s", "k_fp_per_N", "Tp_s")

    def __init__(self, k_l_per_m=40.0, k_f_per_N=0.0, kP7_per_m=40.0, kI7_per_m_s=10.0,
                 k_fp_per_N=2e-5, Tp_s=0.05) -> None:
        self.k_l = np.broadcast_to(np.asarray(k_l_per_m, dtype=float), (6,)).copy()
        self.k_f = np.broadcast_to(np.asarray(k_f_per_N, dtype=float), (6,)).copy()
        self.kP7 = float(kP7_per_m)
        self.kI7 = float(kI7_per_m_s)
        self.k_fp = float(k_fp_per_N)
        self.Tp = float(Tp_s)
        if np.any(self.k_l < 0) or np.any(self.k_f < 0) or min(self.kP7, self.kI7, self.k_fp) < 0:
            raise ConfigError("parallel-force gains must be >= 0")
        if not self.Tp > 0:
            raise ConfigError(f"Tp_s must be > 0, got {Tp_s}")

    def vector(self) -> np.ndarray:
        return np.concatenate([self.k_l, self.k_f, [self.kP7, self.kI7, self.k_fp, self.Tp]])

    def as_dict(self) -> dict[str, Any]:
        return {"k_l_per_m": self.k_l.tolist(), "k_f_per_N": self.k_f.tolist(), "kP7_per_m": self.kP7,
                "kI7_per_m_s": self.kI7, "k_fp_per_N": self.k_fp, "Tp_s": self.Tp}


def parallel_force_law(platform, dt_s: float, gains: ParallelForceGains | None = None, *,
                       u_max: float = 1.0, name: str = "parallel-force",
                       filter_method: str = "tustin") -> CasadiLaw:
    r"""002 (a) parallel position/force law for the six legs + the 7th actuator.

    Signals
    -------
    y (26) : ``[l (6) m, f (6) N load cells, l7 m, f7 N, P1 (6), P2 (6) Pa]`` — the
        pressures are not used by this law but are part of the rig's measurement.
    r (13) : ``[X_d (6) pose, f_d (6) N (force change from tare), l7_d m]``
    u (7) : valve commands, legs 1–6 and the 7th actuator, in ``[-u_max, u_max]``
    x (9) : ``[∫e7 (m s), high-pass state (N), f_0 (6) N tare, f7_0 N]``
    p (16) : :class:`ParallelForceGains` vector

    The Tp of the high-pass is a runtime parameter; the discrete coefficients are
    built symbolically from it (:func:`optctl.filters.highpass_coeffs`).
    """
    g = gains or ParallelForceGains()
    x = ca.SX.sym("x", 9)
    y = ca.SX.sym("y", 26)
    r = ca.SX.sym("r", 13)
    p = ca.SX.sym("p", 16)
    l, f, l7, f7 = y[0:6], y[6:12], y[12], y[13]
    Xd, fd, l7d = r[0:6], r[6:12], r[12]
    k_l, k_f, kP7, kI7, k_fp, Tp = p[0:6], p[6:12], p[12], p[13], p[14], p[15]
    i7, hs, f0, f70 = x[0], x[1], x[2:8], x[8]

    l_d = platform.ik(Xd)
    e_l = l_d - l
    e_f = fd - (f - f0)
    u_raw = k_l * e_l + k_f * e_f
    u_leg = _sat(u_raw, u_max)

    c = highpass_coeffs(Tp, dt_s, filter_method)
    u_fp, hs_next = filter_step(c, hs, f7 - f70)
    e7 = l7d - l7
    u7_raw = kP7 * e7 + kI7 * i7 - k_fp * u_fp
    u7 = _sat(u7_raw, u_max)
    # conditional integration: freeze when saturated and the error pushes further out
    wind = ca.logic_and(ca.fabs(u7_raw) >= u_max, e7 * u7_raw > 0)
    i7_next = ca.if_else(wind, i7, i7 + dt_s * e7)

    u = ca.vertcat(u_leg, u7)
    x_next = ca.vertcat(i7_next, hs_next, f0, f70)
    sat = ca.logic_or(ca.mmax(ca.fabs(u_raw)) > u_max, ca.fabs(u7_raw) > u_max)
    ok = ca.logic_and(_finite(u), _finite(x_next))
    status = ca.if_else(ok, ca.if_else(sat, float(Status.SATURATED), float(Status.OK)),
                        float(Status.E_NONFINITE))
    u = ca.if_else(ok, u, ca.DM.zeros(7))
    x_next = ca.if_else(ok, x_next, x)
    diag = ca.vertcat(e_l, e_f, e7, u_fp)
    F = ca.Function(name.replace("-", "_"), [x, y, r, p], [u, x_next, status, diag],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

    def init(y0: np.ndarray) -> np.ndarray:
        # tare the load cells at the start pose; high-pass starts in steady state
        return np.concatenate([[0.0, 0.0], y0[6:12], [y0[13]]])

    return CasadiLaw(
        name, F, dt_s, np.zeros(9), g.vector(), init=init,
        y_names=[f"l{i + 1}" for i in range(6)] + [f"f{i + 1}" for i in range(6)] + ["l7", "f7"]
        + [f"P1_{i + 1}" for i in range(6)] + [f"P2_{i + 1}" for i in range(6)],
        r_names=["x_d", "y_d", "z_d", "phi_d", "theta_d", "psi_d"] + [f"fd{i + 1}" for i in range(6)] + ["l7_d"],
        u_names=[f"u{i + 1}" for i in range(7)],
        diag_names=[f"e_l{i + 1}" for i in range(6)] + [f"e_f{i + 1}" for i in range(6)] + ["e_l7", "u_fp"],
    )


# -- 002 (c) -------------------------------------------------------------------------------


class HybridImpedanceGains:
    r"""Gains of :func:`hybrid_impedance_law` (SI; normalised valve commands).

    Inner loop: ``kP_per_m`` [1/m], ``kI_per_m_s`` [1/(m s)], ``k_fp_per_Pa`` [1/Pa],
    ``Tp_s`` [s], flow-load compensation on/off ``use_h`` (1/0), clamp ``delta``.
    Outer loop: ``k_PI_per_s`` (6,) [1/s] vision integral gain, ``k_FP_m_per_N`` (6,)
    [m/N, rad/(N m)], ``k_FI_m_per_Ns`` (6,) [m/(N s)], selection ``S`` (6,) in {0, 1},
    integral limit ``F_int_max_Ns`` [N s], rate limit of the vision integrator
    ``v_max`` (6,) [m/s, rad/s] (a large relative error commands at most this speed),
    outer-loop force low-pass time constant ``T_F_s`` [s].
    """

    def __init__(self, kP_per_m=60.0, kI_per_m_s=20.0, k_fp_per_Pa=2e-8, Tp_s=0.05, use_h=1.0,
                 delta=0.1, k_PI_per_s=(6.0, 6.0, 6.0, 2.0, 2.0, 2.0),
                 k_FP_m_per_N=(0.0, 2e-5, 2e-5, 0.0, 0.0, 0.0),
                 k_FI_m_per_Ns=(0.0, 4e-4, 4e-4, 0.0, 0.0, 0.0),
                 S=(0.0, 1.0, 1.0, 0.0, 0.0, 0.0), F_int_max_Ns=500.0,
                 v_max=(0.15, 0.15, 0.15, 0.2, 0.2, 0.2), T_F_s=0.02) -> None:
        self.kP = np.broadcast_to(np.asarray(kP_per_m, float), (6,)).copy()
        self.kI = np.broadcast_to(np.asarray(kI_per_m_s, float), (6,)).copy()
        self.k_fp = np.broadcast_to(np.asarray(k_fp_per_Pa, float), (6,)).copy()
        self.Tp = float(Tp_s)
        self.use_h = float(use_h)
        self.delta = float(delta)
        self.k_PI = np.broadcast_to(np.asarray(k_PI_per_s, float), (6,)).copy()
        self.k_FP = np.broadcast_to(np.asarray(k_FP_m_per_N, float), (6,)).copy()
        self.k_FI = np.broadcast_to(np.asarray(k_FI_m_per_Ns, float), (6,)).copy()
        self.S = np.broadcast_to(np.asarray(S, float), (6,)).copy()
        self.F_int_max = float(F_int_max_Ns)
        self.v_max = np.broadcast_to(np.asarray(v_max, float), (6,)).copy()
        self.T_F = float(T_F_s)
        if np.any(self.v_max <= 0) or not self.T_F > 0:
            raise ConfigError(f"hybrid-impedance: v_max and T_F_s must be > 0, got {self.v_max}, {T_F_s}")
        if not self.Tp > 0 or not 0 < self.delta < 1:
            raise ConfigError("hybrid-impedance: need Tp_s > 0 and 0 < delta < 1")
        if np.any(~np.isin(self.S, (0.0, 1.0))):
            raise ConfigError(f"hybrid-impedance: selection S must hold 0/1 entries, got {self.S}")

    def vector(self) -> np.ndarray:
        return np.concatenate([self.kP, self.kI, self.k_fp, [self.Tp, self.use_h, self.delta],
                               self.k_PI, self.k_FP, self.k_FI, self.S, [self.F_int_max], self.v_max, [self.T_F]])

    def as_dict(self) -> dict[str, Any]:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in {
            "kP_per_m": self.kP, "kI_per_m_s": self.kI, "k_fp_per_Pa": self.k_fp, "Tp_s": self.Tp,
            "use_h": self.use_h, "delta": self.delta, "k_PI_per_s": self.k_PI,
            "k_FP_m_per_N": self.k_FP, "k_FI_m_per_Ns": self.k_FI, "S": self.S,
            "F_int_max_Ns": self.F_int_max, "v_max": self.v_max, "T_F_s": self.T_F}.items()}


HI_NP = 6 * 3 + 3 + 6 * 4 + 1 + 6 + 1  # 53 parameters


def hybrid_impedance_law(platform, dt_s: float = 0.002, dt_outer_s: float = 0.01,
                         gains: HybridImpedanceGains | None = None, *, u_max: float = 1.0,
                         name: str = "hybrid-impedance", filter_method: str = "tustin",
                         X_start: np.ndarray | None = None) -> CasadiLaw:
    r"""002 (c) hybrid impedance law, inner 500 Hz / outer 100 Hz in one step.

    Signals
    -------
    y (30) : ``[l (6) m, P1 (6) Pa, P2 (6) Pa, F (6) N/N m force plate (force the
        end-effector exerts on the environment), e_q (6) relative pose target − EE
        (vision, held between frames)]``
    r (18) : ``[e_qd (6) desired relative pose, F_d (6), a (6) per-axis enable of the
        vision integrator (1 track, 0 hold, in between = slowed)]``
    u (6) : leg valve commands in ``[-u_max, u_max]``
    x (37) : ``[k counter, q_d (6) held pose command, q_r (6) vision integrator,
        ∫(F_d − F) (6), ∫e_l (6), high-pass states (6), force low-pass states (6),
        previous outer command (6)]``
    p (53) : :class:`HybridImpedanceGains` vector
    diag (19) : ``[e_l (6), u_2 (6), h (6), outer-update flag]``

    ``X_start`` (pose at start) initialises the vision integrator ``q_r``; without it
    the law's ``init(y0)`` solves FK from the first leg lengths.
    """
    g = gains or HybridImpedanceGains()
    N = int(round(dt_outer_s / dt_s))
    if N < 1 or abs(N * dt_s - dt_outer_s) > 1e-9:
        raise ConfigError(f"dt_outer_s = {dt_outer_s} must be an integer multiple of dt_s = {dt_s}")
    cyl = platform.cylinder
    n1 = cyl.A2_m2 / cyl.A1_m2
    ps = cyl.p_supply_Pa
    Ts = N * dt_s

    x = ca.SX.sym("x", 43)
    y = ca.SX.sym("y", 30)
    r = ca.SX.sym("r", 18)
    p = ca.SX.sym("p", HI_NP)
    l, P1, P2, Fm, eq = y[0:6], y[6:12], y[12:18], y[18:24], y[24:30]
    eqd, Fd, a = r[0:6], r[6:12], r[12:18]
    kP, kI, kfp = p[0:6], p[6:12], p[12:18]
    Tp, use_h, delta = p[18], p[19], p[20]
    kPI, kFP, kFI, S, Fimax, vmax = p[21:27], p[27:33], p[33:39], p[39:45], p[45], p[46:52]
    T_F = p[52]
    k, qd_h, qr, Fi, il, hs, sF, qd_p = (x[0], x[1:7], x[7:13], x[13:19], x[19:25], x[25:31],
                                          x[31:37], x[37:43])

    # ---- outer loop (runs when k == 0): Eq. (20)
    upd = k < 0.5
    # vision integrator, its rate limited to v_max (the trajectory generator's speed limit)
    qr_new = qr + Ts * _sat(a * kPI * (eq - eqd), vmax)
    # force low-pass at the outer rate (Tustin): the plate also reads the heavy
    # end-effector's inertial force m_E * a, which the force loop must not amplify
    cF = lowpass_coeffs(T_F, Ts, filter_method)
    Ff, sF_new = filter_step(cF, sF, Fm)
    eF = Fd - Ff
    Fi_new = ca.fmin(ca.fmax(Fi + Ts * eF, -Fimax), Fimax)
    qd_new = qr_new + S * (kFP * eF + kFI * Fi_new)
    qd = ca.if_else(upd, qd_new, qd_h)
    qd_p_n = ca.if_else(upd, qd_h, qd_p)
    # first-order hold between outer samples: the inner loop ramps from the previous
    # outer command to the new one over the N inner steps (one outer period of delay)
    q_cmd = qd_p_n + (k + 1) / N * (qd - qd_p_n)
    qr_n = ca.if_else(upd, qr_new, qr)
    Fi_n = ca.if_else(upd, Fi_new, Fi)
    sF_n = ca.if_else(upd, sF_new, sF)
    k_n = ca.if_else(k + 1 >= N - 0.5, 0.0, k + 1)

    # ---- inner loop: Eqs. (12)-(15)
    PL = load_pressure(P1, P2, n1)
    c = highpass_coeffs(Tp, dt_s, filter_method)
    hp, hs_n = filter_step(c, hs, PL)
    u2 = kfp * hp
    e_l = platform.ik(q_cmd) - l
    u_pre = kP * e_l + kI * il - u2
    h = flow_load_gain(PL, u_pre, ps, n1, delta)
    h = use_h * h + (1 - use_h)
    u_raw = h * u_pre
    u = _sat(u_raw, u_max)
    il_n = ca.SX.zeros(6)
    for i in range(6):
        wind = ca.logic_and(ca.fabs(u_raw[i]) >= u_max, e_l[i] * u_raw[i] > 0)
        il_n[i] = ca.if_else(wind, il[i], il[i] + dt_s * e_l[i])

    x_next = ca.vertcat(k_n, qd, qr_n, Fi_n, il_n, hs_n, sF_n, qd_p_n)
    ok = ca.logic_and(_finite(u), _finite(x_next))
    sat = ca.mmax(ca.fabs(u_raw)) > u_max
    status = ca.if_else(ok, ca.if_else(sat, float(Status.SATURATED), float(Status.OK)),
                        float(Status.E_NONFINITE))
    u = ca.if_else(ok, u, ca.DM.zeros(6))
    x_next = ca.if_else(ok, x_next, x)
    diag = ca.vertcat(e_l, u2, h, upd)
    F = ca.Function(name.replace("-", "_"), [x, y, r, p], [u, x_next, status, diag],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

    Xs = None if X_start is None else np.asarray(X_start, float).reshape(6)
    cf = highpass_coeffs(g.Tp, dt_s, filter_method)

    def init(y0: np.ndarray) -> np.ndarray:
        if Xs is None:
            X0, _, _ = platform.fk(y0[0:6])
        else:
            X0 = Xs
        PL0 = load_pressure(y0[6:12], y0[12:18], n1)
        hs0 = filter_init(cf, PL0)
        sF0 = filter_init(lowpass_coeffs(g.T_F, Ts, filter_method), y0[18:24])
        return np.concatenate([[0.0], X0, X0, np.zeros(6), np.zeros(6), hs0, sF0, X0])

    x0 = np.zeros(43)
    if Xs is not None:
        x0[1:7] = Xs
        x0[7:13] = Xs
        x0[37:43] = Xs
    return CasadiLaw(
        name, F, dt_s, x0, g.vector(), init=init,
        y_names=[f"l{i + 1}" for i in range(6)] + [f"P1_{i + 1}" for i in range(6)]
        + [f"P2_{i + 1}" for i in range(6)] + ["Fx", "Fy", "Fz", "Mx", "My", "Mz"]
        + ["eq_x", "eq_y", "eq_z", "eq_phi", "eq_theta", "eq_psi"],
        r_names=[f"eqd_{c}" for c in "xyzabc"] + [f"Fd_{c}" for c in "xyzabc"] + [f"a_{c}" for c in "xyzabc"],
        u_names=[f"u{i + 1}" for i in range(6)],
        diag_names=[f"e_l{i + 1}" for i in range(6)] + [f"u2_{i + 1}" for i in range(6)]
        + [f"h{i + 1}" for i in range(6)] + ["outer_update"],
    )
