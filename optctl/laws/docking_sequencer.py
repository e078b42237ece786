r"""The seed-002(c) docking task sequencer as a :class:`~optctl.protocol.CasadiLaw` (code-generatable).

:mod:`optctl.sequencer` is the reference: a numpy finite-state machine (seed 002 §IV-B3,
Fig. 10(a): initialisation, retraction, approaching, contacting, locked and tracking,
unlocked and return, finalisation, plus the explicit SAFETY stage of §IV-C). Its
Python branching cannot be emitted as C. :func:`sequencer_casadi_law` builds the *same*
guards, transitions and ramps as one SX ``casadi.Function``

.. math::

    (u_k,\; x_{k+1},\; s_k,\; d_k) = f(x_k,\; y_k,\; r_k,\; p)

with every branch a ``casadi.if_else`` on comparisons of SX values (no Python branch
on a value), so the step is differentiable where it is smooth, runs in the CasADi VM
and is generated to branch-free C (``optctl codegen docking_seq``). The arithmetic is
the numpy FSM's, operation for operation (same operands, same order), so the two
agree *bit for bit* on every finite input (``tests/test_docking_sequencer_casadi.py``).

:func:`docking_controller_law` composes it with
:func:`optctl.laws.compliant.hybrid_impedance_law` into the complete docking controller
(one function, the counterpart of :class:`optctl.sequencer.SequencedController`) that
``experiments/seed002c_docking.py`` runs with ``sequencer="casadi"`` or ``--backend c``.
Code-generation targets (:data:`CODEGEN_TARGETS`): ``docking_seq`` (this FSM; C test
data = :func:`scripted_docking_trajectory`, all seven stages and both SAFETY causes at
500 Hz, 15 133 steps). The complete controller's target ``docking_hybrid`` (the
experiment's law and gains, C test data = the first 2 s of the experiment's closed
loop) is registered by the experiments layer (``experiments/_codegen_targets.py``): a
law never imports an experiment.

Layout
------
``x`` (15): the numpy FSM state :data:`optctl.sequencer.STATE_NAMES` (8: ``t_s``,
``stage`` as a float :class:`~optctl.sequencer.Stage` index, ``resume_stage`` = the
stage SAFETY interrupted, ``t_in_stage_s``, ``x_cmd_m`` = the ramp value,
``t_docked_s``, ``lock_cmd``, ``max_stage``) followed by the hold memory of the last
valid output: ``e_qd_prev`` (6) and ``a_prev`` (the axis-enable value, 0 or 1). The
first 8 entries are exactly :func:`optctl.sequencer.step`'s state.

``y`` (13): the :class:`~optctl.sequencer.SeqInput` fields flat: relative pose
target − end-effector from vision ``e_q`` (6) [m, rad], force-plate force ``F`` (6)
[N, N m], lock sensor ``latched`` (> 0.5 = latched). There is no time input: time is
the state ``t_s`` (advanced by ``dt_s`` each step), as in the numpy FSM, so a C
caller needs no clock.

``r``: empty (the FSM generates the reference).

``u`` (19): the :class:`~optctl.sequencer.SeqOutput` fields flat: desired relative
pose ``e_qd`` (6), desired contact force ``F_d`` (6, zero), vision-integrator axis
enables ``a`` (6), lock command (1 latch, 0 open). ``u[:18]`` is the reference of
:func:`optctl.laws.compliant.hybrid_impedance_law`.

``p`` (17): the tunable thresholds and speeds of :class:`~optctl.sequencer.SequencerParams`
(:data:`P_NAMES`, every field except ``dt_s``, which is the law's baked sample period).
The C setters accept any finite value; the invariants ``tol_out > tol_yz`` and
``F_resume < F_slow <= F_limit`` are the caller's (the FSM stays deterministic and
finite without them).

``diag`` (6): :data:`DIAG_NAMES` = ``stage`` (after the step), ``reason`` (a
:class:`~optctl.sequencer.Reason` code when the step made a transition, else 0),
``stages_completed`` (as :func:`optctl.sequencer.stages_completed`), ``stage_prev``
(the stage the step ran in), ``x_cmd_m``, ``t_in_stage_s``. A
transition ``stage_prev -> stage`` happened at ``t_s`` of ``x_next`` iff ``reason > 0``.

Guards (as :mod:`optctl.sequencer`; :math:`e` vision error, :math:`F_{yz} =
\operatorname{hypot}(F_y, F_z)`, :math:`\epsilon_{yz} = \max(|e_y|, |e_z|)`,
:math:`\operatorname{tw}(x, g, \delta) = \max(g, x - \delta)` if :math:`x > g` else
:math:`\min(g, x + \delta)`):

.. math::

    \text{INIT}\to\text{RETRACT}&:\ t_{in} \ge t_{init} \\
    \text{RETRACT}\to\text{APPROACH}&:\ |e_x - x_{retract}| < tol_x \wedge \epsilon_{yz} < tol_{yz} \\
    \text{APPROACH/CONTACT}\to\text{SAFETY}&:\ \epsilon_{yz} > tol_{out} \vee F_{yz} > F_{limit} \\
    \text{else}\quad x_{cmd} &\leftarrow \operatorname{tw}(x_{cmd}, -preload,\ v_{approach}\,
        (F_{yz} > F_{slow}\ ?\ slow : 1)\, h) \\
    \text{APPROACH}\to\text{CONTACT}&:\ e_x < x_{contact} \\
    \text{CONTACT}\to\text{LOCKED}&:\ lock > 0.5 \wedge latched,\quad
        lock \leftarrow 1 \text{ once } e_x < x_{docked} \text{ for } t_{dwell} \\
    \text{SAFETY}\to\text{resume}&:\ \epsilon_{yz} < tol_{yz} \wedge F_{yz} < F_{resume}
        \quad(x_{cmd} \leftarrow \operatorname{tw}(x_{cmd}, x_{retract}, v_{approach} h)
        \text{ while } F_{yz} > F_{limit}) \\
    \text{LOCKED}\to\text{RETURN}&:\ t_{in} \ge t_{locked} \\
    \text{RETURN}\to\text{FINAL}&:\ e_x > x_{retract} - tol_x \wedge \neg latched \\
    \text{FINAL}\to\text{DONE}&:\ t_{in} \ge t_{final}

Status (:class:`optctl.protocol.Status`)
----------------------------------------
- ``OK`` (0): the sequence runs.
- ``HELD`` (2, degraded, output valid): the step ran in SAFETY or entered it — the x
  ramp is suspended (held, or backing off above the force limit), the docking
  sequence is interrupted until the target is back in range and the lateral force
  below ``F_resume_N``.
- ``E_NONFINITE`` (−1): a non-finite measurement, parameter or state entry; the
  output is the last valid output (``e_qd_prev``, ``F_d = 0``, ``a_prev``,
  ``lock_cmd`` of the state; zero where that is non-finite, so never NaN out), the
  state is not advanced (timers stop), ``diag = 0`` — what the generated C wrapper
  does for a non-finite ``y`` before it calls the core.
- ``E_NOT_INIT`` (−2): the state's stage is not one of the nine
  :class:`~optctl.sequencer.Stage` indices (a corrupted or unset state); held as above.

The numpy FSM has no such policy (a NaN propagates into ``x_cmd``; an unknown stage
raises); on every finite input with a valid stage the two are identical.

Paper: seed 002 (J. Zhang et al., hybrid impedance control for auto-docking of a
hydraulic parallel manipulator), §IV-B3 trajectory-generation FSM and §IV-C
thresholds (10 mm alignment, 300 mm retraction, 1000 N force limit).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.protocol import CasadiLaw, Status
from optctl.sequencer import STATE_NAMES, Reason, SequencerParams, Stage, initial_state

__all__ = [
    "P_NAMES",
    "X_NAMES",
    "Y_NAMES",
    "U_NAMES",
    "DIAG_NAMES",
    "sequencer_casadi_law",
    "docking_controller_law",
    "params_vector",
    "scripted_docking_trajectory",
    "CODEGEN_TARGETS",
]

#: Parameter vector layout: every :class:`SequencerParams` field but ``dt_s``.
P_NAMES: tuple[str, ...] = (
    "t_init_s", "x_retract_m", "tol_x_m", "tol_yz_m", "tol_out_m", "v_approach_m_s", "v_return_m_s",
    "x_contact_m", "x_docked_m", "preload_m", "t_dwell_s", "t_locked_s", "t_final_s", "F_slow_N",
    "F_limit_N", "F_resume_N", "slow_factor",
)
_AX = ("x", "y", "z", "rx", "ry", "rz")
X_NAMES: tuple[str, ...] = (*STATE_NAMES, *(f"e_qd_prev_{a}" for a in _AX), "a_prev")
Y_NAMES: tuple[str, ...] = (
    "e_x_m", "e_y_m", "e_z_m", "e_rx_rad", "e_ry_rad", "e_rz_rad",
    "F_x_N", "F_y_N", "F_z_N", "M_x_Nm", "M_y_Nm", "M_z_Nm", "latched",
)
U_NAMES: tuple[str, ...] = (
    *(f"e_qd_{a}" for a in _AX), *(f"F_d_{a}" for a in _AX), *(f"a_{a}" for a in _AX), "lock_cmd",
)
DIAG_NAMES: tuple[str, ...] = ("stage", "reason", "stages_completed", "stage_prev", "x_cmd_m", "t_in_stage_s")

_NS = len(STATE_NAMES)
_T, _ST, _RES, _TIN, _XC, _TD, _LK, _MAX = range(_NS)
_DBL_MAX = float(np.finfo(float).max)


def params_vector(params: SequencerParams) -> np.ndarray:
    """The law's parameter vector ``p`` (layout :data:`P_NAMES`) from ``params``."""
    return np.array([float(getattr(params, k)) for k in P_NAMES])


def _finite(v: ca.SX) -> ca.SX:
    """1 where every entry of ``v`` is finite (NaN and ±Inf fail ``|v| <= DBL_MAX``)."""
    ok = ca.SX(1)
    for i in range(v.numel()):
        ok = ca.logic_and(ok, ca.fabs(v[i]) <= _DBL_MAX)
    return ok


def _toward(x: ca.SX, target: ca.SX, dx: ca.SX) -> ca.SX:
    """:func:`optctl.sequencer._toward`: ``max(target, x - dx)`` above, ``min(target, x + dx)`` else."""
    return ca.if_else(x > target, ca.fmax(target, x - dx), ca.fmin(target, x + dx))


def _select(cases: list[tuple[ca.SX, ca.SX]], default: ca.SX) -> ca.SX:
    """``cases[0][1] if cases[0][0] else cases[1][1] if ... else default`` (exclusive flags)."""
    out = default
    for cond, val in reversed(cases):
        out = ca.if_else(cond, val, out)
    return out


def sequencer_casadi_law(params: SequencerParams | None = None, dt_s: float | None = None, *,
                         name: str = "docking_seq") -> CasadiLaw:
    """Build the docking FSM of :mod:`optctl.sequencer` as a code-generatable :class:`CasadiLaw`.

    Parameters
    ----------
    params : SequencerParams, optional
        Thresholds (default parameter vector ``p0``, see :func:`params_vector`) and
        the sample period ``dt_s``; default ``SequencerParams()`` (§IV-C values).
    dt_s : float, optional
        Sample period [s]; must equal ``params.dt_s`` (the numpy FSM's period) so the
        timers advance identically. Default ``params.dt_s``.
    name : str
        Law name (also the C prefix).

    Returns
    -------
    CasadiLaw
        ``(x 15, y 13, r 0, p 17) -> (u 19, x_next 15, status, diag 6)``; layout and
        status policy in the module docstring. ``initial_state(y0)`` is
        :func:`optctl.sequencer.initial_state` of ``y0[:6]`` with a zero hold memory.

    Raises
    ------
    ConfigError
        If ``dt_s`` differs from ``params.dt_s``.
    """
    prm = SequencerParams() if params is None else params
    h = float(prm.dt_s if dt_s is None else dt_s)
    if h != prm.dt_s:
        raise ConfigError(f"sequencer_casadi_law: dt_s {h} != SequencerParams.dt_s {prm.dt_s}")
    x = ca.SX.sym("x", len(X_NAMES))
    y = ca.SX.sym("y", len(Y_NAMES))
    r = ca.SX.sym("r", 0)
    p = ca.SX.sym("p", len(P_NAMES))
    P = {k: p[i] for i, k in enumerate(P_NAMES)}
    dt = ca.SX(h)

    t, st, res, tin, xc0, td0, lk0, mx = (x[i] for i in range(_NS))
    e_qd_prev, a_prev = x[_NS : _NS + 6], x[_NS + 6]
    e, F, latched = y[0:6], y[6:12], y[12] > 0.5
    Fyz = ca.hypot(F[1], F[2])
    err_yz = ca.fmax(ca.fabs(e[1]), ca.fabs(e[2]))
    is_ = {s: st == int(s) for s in Stage}
    S = Stage

    # --- per-stage guards and updates (numpy FSM: optctl.sequencer.step) -------------
    # INIT: hold the platform, follow the measured x
    init_go = tin >= P["t_init_s"]
    # RETRACT
    retract_go = ca.logic_and(ca.fabs(e[0] - P["x_retract_m"]) < P["tol_x_m"], err_yz < P["tol_yz_m"])
    # APPROACH / CONTACT: safety first, else ramp toward -preload
    out_range = err_yz > P["tol_out_m"]
    over_force = ca.logic_and(ca.logic_not(out_range), Fyz > P["F_limit_N"])
    normal = ca.logic_and(ca.logic_not(out_range), ca.logic_not(over_force))
    v = P["v_approach_m_s"] * ca.if_else(Fyz > P["F_slow_N"], P["slow_factor"], 1.0)
    xc_ramp = _toward(xc0, -P["preload_m"], v * dt)
    pins_go = ca.logic_and(normal, e[0] < P["x_contact_m"])  # APPROACH -> CONTACT
    td_contact = ca.if_else(e[0] < P["x_docked_m"], td0 + dt, 0.0)
    lk_contact = ca.if_else(td_contact >= P["t_dwell_s"], 1.0, lk0)
    latch_go = ca.logic_and(normal, ca.logic_and(lk_contact > 0.5, latched))  # CONTACT -> LOCKED
    # SAFETY: back off above the force limit, resume when in range and unloaded
    xc_safety = ca.if_else(Fyz > P["F_limit_N"], _toward(xc0, P["x_retract_m"], P["v_approach_m_s"] * dt), xc0)
    safety_go = ca.logic_and(err_yz < P["tol_yz_m"], Fyz < P["F_resume_N"])
    # LOCKED / RETURN / FINAL
    locked_go = tin >= P["t_locked_s"]
    xc_return = ca.if_else(ca.logic_not(latched), _toward(xc0, P["x_retract_m"], P["v_return_m_s"] * dt), xc0)
    return_go = ca.logic_and(e[0] > P["x_retract_m"] - P["tol_x_m"], ca.logic_not(latched))
    final_go = tin >= P["t_final_s"]

    ac = ca.logic_or(is_[S.APPROACH], is_[S.CONTACT])
    x_cmd = _select([
        (is_[S.INIT], e[0]),
        (is_[S.RETRACT], P["x_retract_m"]),
        (ac, ca.if_else(normal, xc_ramp, xc0)),
        (is_[S.SAFETY], xc_safety),
        (is_[S.RETURN], xc_return),
        (ca.logic_or(is_[S.FINAL], is_[S.DONE]), P["x_retract_m"]),
    ], xc0)
    lock = _select([
        (ca.logic_and(is_[S.CONTACT], normal), lk_contact),
        (is_[S.LOCKED], 1.0),
        (is_[S.RETURN], 0.0),
    ], lk0)
    td = ca.if_else(ca.logic_and(is_[S.CONTACT], normal), td_contact, td0)
    # (new stage, reason); 0 = no transition requested
    new, reason = (_select([
        (ca.logic_and(is_[S.INIT], init_go), (int(S.RETRACT), int(Reason.TIMER))[j]),
        (ca.logic_and(is_[S.RETRACT], retract_go), (int(S.APPROACH), int(Reason.ALIGNED))[j]),
        (ca.logic_and(ac, out_range), (int(S.SAFETY), int(Reason.OUT_OF_RANGE))[j]),
        (ca.logic_and(ac, over_force), (int(S.SAFETY), int(Reason.FORCE_LIMIT))[j]),
        (ca.logic_and(is_[S.APPROACH], pins_go), (int(S.CONTACT), int(Reason.PINS_AT_FACE))[j]),
        (ca.logic_and(is_[S.CONTACT], latch_go), (int(S.LOCKED), int(Reason.LATCHED))[j]),
        (ca.logic_and(is_[S.SAFETY], safety_go), (res, ca.SX(int(Reason.RECOVERED)))[j]),
        (ca.logic_and(is_[S.LOCKED], locked_go), (int(S.RETURN), int(Reason.TIMER))[j]),
        (ca.logic_and(is_[S.RETURN], return_go), (int(S.FINAL), int(Reason.UNLATCHED_HOME))[j]),
        (ca.logic_and(is_[S.FINAL], final_go), (int(S.DONE), int(Reason.TIMER))[j]),
    ], ca.SX(0)) for j in range(2))
    moved = ca.logic_and(reason > 0, new != st)

    x_fsm = ca.vertcat(
        t + dt,
        ca.if_else(moved, new, st),
        ca.if_else(ca.logic_and(moved, new == int(S.SAFETY)), st, res),
        ca.if_else(moved, 0.0, tin + dt),
        x_cmd,
        ca.if_else(moved, 0.0, td),
        lock,
        ca.if_else(ca.logic_and(moved, new <= int(S.FINAL)), ca.fmax(mx, new), mx),
    )
    e_qd = ca.if_else(is_[S.INIT], e, ca.vertcat(x_cmd, ca.SX.zeros(5)))
    a_val = ca.if_else(ca.logic_or(is_[S.INIT], is_[S.DONE]), 0.0, 1.0)
    u_ok = ca.vertcat(e_qd, ca.SX.zeros(6), ca.repmat(a_val, 6, 1), lock)
    x_ok = ca.vertcat(x_fsm, e_qd, a_val)
    st_next = x_fsm[_ST]
    completed = ca.if_else(st_next == int(S.DONE), 7.0, ca.fmax(0.0, x_fsm[_MAX] - 1.0))
    diag_ok = ca.vertcat(st_next, ca.if_else(moved, reason, 0.0), completed, st, x_cmd, x_fsm[_TIN])
    status_ok = ca.if_else(ca.logic_or(is_[S.SAFETY], ca.logic_and(moved, new == int(S.SAFETY))),
                           int(Status.HELD), int(Status.OK))

    # --- bad input / state policy: hold the last valid output, do not advance ----------
    finite = ca.logic_and(_finite(y), ca.logic_and(_finite(p), _finite(x)))
    valid_stage = ca.SX(0)
    for s in Stage:
        valid_stage = ca.logic_or(valid_stage, is_[s])
    ok = ca.logic_and(finite, valid_stage)

    def safe(v: ca.SX) -> ca.SX:
        return ca.if_else(ca.fabs(v) <= _DBL_MAX, v, 0.0)

    u_hold = ca.vertcat(*[safe(e_qd_prev[i]) for i in range(6)], ca.SX.zeros(6),
                        ca.repmat(safe(a_prev), 6, 1), safe(lk0))
    u = ca.if_else(ok, u_ok, u_hold)
    x_next = ca.if_else(ok, x_ok, x)
    diag = ca.if_else(ok, diag_ok, ca.SX.zeros(len(DIAG_NAMES)))
    status = ca.if_else(ok, status_ok, ca.if_else(finite, int(Status.E_NOT_INIT), int(Status.E_NONFINITE)))
    f = ca.Function(name, [x, y, r, p], [u, x_next, status, diag],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

    def init(y0: np.ndarray) -> np.ndarray:
        return np.concatenate([initial_state(np.asarray(y0, dtype=float)[:6]), np.zeros(7)])

    return CasadiLaw(name, f, h, np.concatenate([initial_state(None), np.zeros(7)]), params_vector(prm),
                     init=init, y_names=Y_NAMES, r_names=(), u_names=U_NAMES, diag_names=DIAG_NAMES,
                     p_names=P_NAMES, x_names=X_NAMES)


def scripted_docking_trajectory(law: CasadiLaw, *, seconds: float | None = None, seed: int = 0,
                                params: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""Inputs ``(Y, R)`` the sequencer saw closing the loop on a scripted kinematic docking plant.

    The plant (sample period ``law.dt_s``, all seeded) stands in for the platform under
    :func:`optctl.laws.compliant.hybrid_impedance_law` (the real closed loop of
    ``experiments/seed002c_docking.py`` is 29 000 steps of a 5 kHz contact
    simulation, too long for a generated test-data file):

    - relative x follows the commanded ``e_qd[0]`` with a first-order lag,
      :math:`\tau_x = 0.1` s; y/z errors decay with :math:`\tau_{yz} = 0.2` s while the
      axis enables are on (vision integrator), starting at (133, −6, −9) mm;
    - vision: 50 Hz sample-and-hold of the true error plus N(0, 0.3 mm) noise;
    - scripted events: at 2.0 s into APPROACH the target jumps 20 mm in z (SAFETY,
      out of range, recovers as the error decays); at 5.0 s a 1200 N lateral force
      pulse (0.3 s, SAFETY at the force limit, x backs off, recovers below
      ``F_resume``); 600 N (slowed ramp) for 0.5 s at 6.5 s; in CONTACT a lateral
      force of 150 N + 20 N noise;
    - latch: closes 0.1 s after the lock command with :math:`e_x < 1` mm, opens
      0.2 s after the lock command is withdrawn (RETURN waits for it).

    The loop runs through all seven stages to DONE (or ``seconds``, default: until
    0.2 s after DONE) with the law's default parameters (or ``params``).
    """
    h = float(law.dt_s)
    rng = np.random.default_rng(seed)
    p = law.default_params() if params is None else np.asarray(params, dtype=float)
    true_e = np.array([0.133, -0.006, -0.009, 0.0, 0.0, 0.0])  # [m, rad]
    meas_e = true_e.copy()
    x = law.initial_state(np.r_[meas_e, np.zeros(6), 0.0])
    latched, t_lock_on, t_lock_off = False, None, None
    n_max = int(round((seconds if seconds is not None else 120.0) / h))
    Y: list[np.ndarray] = []
    t_app = None
    t_done = None
    for k in range(n_max):
        t = k * h
        stage = int(x[_ST])
        if stage == Stage.APPROACH and t_app is None:
            t_app = t
        ta = -1.0 if t_app is None else t - t_app
        F = np.zeros(6)
        if 5.0 <= ta < 5.3:
            F[1] = 1200.0
        elif 6.5 <= ta < 7.0:
            F[1] = 600.0
        if stage in (Stage.CONTACT, Stage.LOCKED):
            F[1] += 150.0 + 20.0 * rng.standard_normal()
            F[2] += 20.0 * rng.standard_normal()
        if abs(ta - 2.0) < 0.5 * h:
            true_e[2] -= 0.020  # target jumps in z
        if k % max(1, int(round(0.02 / h))) == 0:  # 50 Hz vision, held
            meas_e = true_e + np.r_[0.0003 * rng.standard_normal(3), 0.0001 * rng.standard_normal(3)]
        y = np.r_[meas_e, F, 1.0 if latched else 0.0]
        Y.append(y)
        u, x, _ = law.step(x, y, np.zeros(0), p)
        if t_done is None and int(x[_ST]) == Stage.DONE:
            t_done = t
        if seconds is None and t_done is not None and t - t_done >= 0.2:
            break
        true_e[0] += h / 0.1 * (u[0] - true_e[0])
        if u[6 + 6 + 1] > 0.5:  # a_y: vision integrator on
            true_e[1:3] -= h / 0.2 * true_e[1:3]
        lock_on = u[18] > 0.5
        if lock_on and true_e[0] < 0.001:
            t_lock_on = t if t_lock_on is None else t_lock_on
            latched = latched or t - t_lock_on >= 0.1
        else:
            t_lock_on = None
        if not lock_on and latched:
            t_lock_off = t if t_lock_off is None else t_lock_off
            if t - t_lock_off >= 0.2:
                latched, t_lock_off = False, None
    return np.array(Y), np.zeros((len(Y), 0))


def docking_controller_law(law: CasadiLaw, params: SequencerParams | None = None, *,
                           name: str = "docking_hybrid") -> CasadiLaw:
    r"""The complete docking controller as one ``casadi.Function``: this FSM feeding a hybrid-impedance law.

    The code-generatable counterpart of :class:`optctl.sequencer.SequencedController`
    (same ``y``, ``u`` and ``diag[-2:]``), for
    :func:`optctl.laws.compliant.hybrid_impedance_law` (``y`` 30 = legs, pressures,
    force plate ``y[18:24]``, vision ``y[24:30]``; ``r`` 18 = ``[e_qd, F_d, a]``):

    .. math::

        (u^{seq}, x^{seq}_+, s^{seq}, d^{seq}) &= f_{seq}(x^{seq}, [y_{24:30}, y_{18:24}, y_{30}], -, p^{seq}) \\
        (u^{law}, x^{law}_+, s^{law}, d^{law}) &= f_{law}(x^{law}, y_{0:30}, u^{seq}_{0:18}, p^{law}) \\
        u &= [u^{law}, u^{seq}_{18}] \quad(\text{lock command})

    built as an MX graph that *calls* the two SX functions, so the compiled step runs
    the very arithmetic of the separately compiled law (bit-identical closed loops).

    Layout: ``y = [law y (30), latched]``, ``r`` empty, ``u = [law u (6), lock_cmd]``,
    ``x = [sequencer x (15), law x]``, ``p = [law p, sequencer p (17)]``, ``diag = law
    diag + [stage_prev, reason, stages_completed, t_in_stage_s, stage, x_cmd_m]`` (the
    last two as ``SequencedController``). Status: the law's; a sequencer *error*
    (non-finite input, bad stage) wins by :func:`optctl.protocol.worst_status`; the
    sequencer's HELD (SAFETY) is not merged (the stage is in ``diag``), so the law's
    SATURATED stays visible.
    """
    if law.ny != 30 or law.nr != 18:
        raise ConfigError(f"docking_controller_law needs a hybrid-impedance law (ny 30, nr 18), "
                          f"got ny {law.ny}, nr {law.nr}")
    prm = SequencerParams(dt_s=law.dt_s) if params is None else params
    seq = sequencer_casadi_law(prm, law.dt_s)
    nxs, nxl, npl = seq.nx, law.nx, law.np_
    x = ca.MX.sym("x", nxs + nxl)
    y = ca.MX.sym("y", law.ny + 1)
    r = ca.MX.sym("r", 0)
    p = ca.MX.sym("p", npl + seq.np_)
    y_seq = ca.vertcat(y[24:30], y[18:24], y[law.ny])
    us, xs, ss, ds = seq.function(x[:nxs], y_seq, ca.MX(0, 1), p[npl:])
    ul, xl, sl, dl = law.function(x[nxs:], y[: law.ny], us[:18], p[:npl])
    status = ca.if_else(ss < 0, ca.fmin(sl, ss), sl)
    diag = ca.vertcat(dl, ds[3], ds[1], ds[2], ds[5], ds[0], ds[4])  # diag_names order below
    f = ca.Function(name, [x, y, r, p], [ca.vertcat(ul, us[18]), ca.vertcat(xs, xl), status, diag],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

    def init(y0: np.ndarray) -> np.ndarray:
        y0 = np.asarray(y0, dtype=float)
        ys0 = np.r_[y0[24:30], y0[18:24], y0[law.ny] if y0.size > law.ny else 0.0]
        return np.concatenate([seq.initial_state(ys0), law.initial_state(y0[: law.ny])])

    return CasadiLaw(
        name, f, law.dt_s, np.concatenate([seq.initial_state(), law.initial_state()]),
        np.concatenate([law.default_params(), seq.default_params()]), init=init,
        y_names=(*law.y_names, "latched"), r_names=(), u_names=(*law.u_names, "lock_cmd"),
        diag_names=(*law.diag_names, "stage_prev", "reason", "stages_completed", "t_in_stage_s", "stage",
                    "x_cmd_m"),
        p_names=(*law.p_names, *P_NAMES), x_names=(*X_NAMES, *law.x_names),
    )


def _target_law() -> CasadiLaw:
    return sequencer_casadi_law(SequencerParams())  # §IV-C defaults, 500 Hz as seed002c-docking


#: Discovered by :mod:`optctl.codegen.targets` (``optctl codegen --list``).
CODEGEN_TARGETS = {
    "docking_seq": (
        "seed-002c docking task sequencer: 7-stage FSM + SAFETY (guards, timers, x ramp, latch command) "
        "as branch-free if_else, reference of the hybrid impedance law, 500 Hz",
        _target_law,
        scripted_docking_trajectory,
    ),
}
