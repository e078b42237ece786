r"""Task sequencer for auto-docking (seed 002 (c), §IV-B3 and §IV-C): an explicit FSM.

The paper's trajectory generator is a Simulink finite-state machine with seven stages
(Fig. 10(a)): (1) initialisation, (2) retraction, (3) approaching, (4) contacting,
(5) locked and tracking, (6) unlocked and return, (7) finalisation; "the trajectory
generation module will suspend or slow down the moving of end-effector" when the
target leaves the docking range or something obstructs it. Here that is an explicit
eighth stage, SAFETY, entered from the two stages that move forward in x.

Code generation: this numpy FSM is the reference; the same guards and ramps as one
CasADi function (bit-identical on finite inputs, C target ``docking_seq``) are
:func:`optctl.laws.docking_sequencer.sequencer_casadi_law`, and composed with the
hybrid-impedance law (target ``docking_hybrid``)
:func:`optctl.laws.docking_sequencer.docking_controller_law`.

The FSM is a **pure step function** on a numeric state vector:

.. code-block:: text

    (state_next, out, event) = step(state, inp, params)

``inp`` = :class:`SeqInput` (time, measured relative pose target − end-effector from
vision, force-plate force the end-effector exerts, lock sensor); ``out`` =
:class:`SeqOutput` (desired relative pose ``e_qd``, desired force ``F_d``, per-axis
enables ``a`` of the vision integrator, lock command) — exactly the reference of
:func:`optctl.laws.compliant.hybrid_impedance_law` plus the latch command; ``event`` is
``None`` or a :class:`Transition` (from, to, reason), which callers log.

Guards (all thresholds in :class:`SequencerParams`):

- INIT → RETRACT after ``t_init_s`` (platform held: ``a = 0``).
- RETRACT (``e_qd = (x_retract, 0, 0)``) → APPROACH when
  :math:`|e_x - x_{retract}| < tol_x` and :math:`|e_y|, |e_z| <` ``tol_yz_m`` (10 mm).
- APPROACH: the commanded relative x ramps toward 0 at ``v_approach_m_s``; slowed by
  ``slow_factor`` while :math:`F_{slow} < \|F_{yz}\| \le F_{limit}`. → CONTACT when
  :math:`e_x <` ``x_contact_m`` (the guide pins reach the target face).
- CONTACT: the ramp continues to ``-preload_m``; → LOCKED when :math:`e_x <`
  ``x_docked_m`` for ``t_dwell_s`` *and* the lock sensor reports latched (the lock is
  commanded once docked).
- LOCKED (tracking the moving target) → RETURN after ``t_locked_s``.
- RETURN: unlock; once the lock sensor reports open, ramp back to ``x_retract`` at
  ``v_return_m_s``; → FINAL when :math:`e_x > x_{retract} - tol_x`.
- FINAL: hold ``t_final_s``; then ``done`` (``stages_completed = 7``).
- APPROACH/CONTACT → SAFETY when :math:`\max(|e_y|,|e_z|) >` ``tol_out_m`` (target
  out of range) or :math:`\|F_{yz}\| > F_{limit}`. In SAFETY the x ramp is suspended;
  above the force limit it backs off at ``v_approach_m_s``. SAFETY → the interrupted
  stage when :math:`\max(|e_y|,|e_z|) <` ``tol_yz_m`` and :math:`\|F_{yz}\| < F_{resume}`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from optctl.exceptions import ConfigError
from optctl.protocol import Controller, StepInfo, worst_status

__all__ = [
    "Stage",
    "Reason",
    "SequencerParams",
    "SeqInput",
    "SeqOutput",
    "Transition",
    "initial_state",
    "step",
    "stages_completed",
    "SequencedController",
    "STATE_NAMES",
]


class Stage(IntEnum):
    INIT = 1
    RETRACT = 2
    APPROACH = 3
    CONTACT = 4
    LOCKED = 5
    RETURN = 6
    FINAL = 7
    SAFETY = 8
    DONE = 9


class Reason(IntEnum):
    TIMER = 1
    ALIGNED = 2
    PINS_AT_FACE = 3
    LATCHED = 4
    UNLATCHED_HOME = 5
    OUT_OF_RANGE = 6
    FORCE_LIMIT = 7
    RECOVERED = 8


@dataclass(frozen=True)
class SequencerParams:
    """Thresholds and speeds of the docking sequence (SI). Defaults follow §IV-C."""

    dt_s: float = 0.002  # [s] step period
    t_init_s: float = 1.0  # [s] initialisation dwell
    x_retract_m: float = 0.300  # [m] retraction relative x (paper: 300 mm)
    tol_x_m: float = 0.005  # [m] x position reached
    tol_yz_m: float = 0.010  # [m] y/z relative error to advance (paper: 10 mm)
    tol_out_m: float = 0.015  # [m] y/z relative error that suspends x motion (hysteresis > tol_yz)
    v_approach_m_s: float = 0.03  # [m/s] forward speed of the x command
    v_return_m_s: float = 0.05  # [m/s] return speed
    x_contact_m: float = 0.045  # [m] relative x at which the pins reach the face
    x_docked_m: float = 0.0015  # [m] fully in contact
    preload_m: float = 0.002  # [m] x command beyond the face (keeps the faces closed)
    t_dwell_s: float = 0.2  # [s] docked before latching
    t_locked_s: float = 10.0  # [s] locked and tracking (paper: 51 s -> 85 s)
    t_final_s: float = 1.0  # [s] finalisation dwell
    F_slow_N: float = 400.0  # [N] slow the approach above this lateral force
    F_limit_N: float = 1000.0  # [N] contact force limit (paper: 1000 N)
    F_resume_N: float = 300.0  # [N] leave SAFETY below this force
    slow_factor: float = 0.3  # [-] ramp speed factor while slowed

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"SequencerParams.{k} must be a finite number >= 0, got {v!r}")
        if self.dt_s <= 0 or self.tol_out_m <= self.tol_yz_m or not 0 < self.slow_factor <= 1:
            raise ConfigError("SequencerParams: need dt_s > 0, tol_out_m > tol_yz_m, 0 < slow_factor <= 1")
        if not self.F_resume_N < self.F_slow_N <= self.F_limit_N:
            raise ConfigError("SequencerParams: need F_resume_N < F_slow_N <= F_limit_N")


@dataclass(frozen=True)
class SeqInput:
    """What the sequencer sees each step (all measured, never true states)."""

    e_q: np.ndarray  # (6,) relative pose target - end-effector (vision) [m, rad]
    F: np.ndarray  # (6,) force plate: force the end-effector exerts [N, N m]
    latched: bool  # lock sensor


@dataclass(frozen=True)
class SeqOutput:
    e_qd: np.ndarray  # (6,) desired relative pose
    F_d: np.ndarray  # (6,) desired contact force
    a: np.ndarray  # (6,) vision-integrator enables
    lock_cmd: float  # 1 latch, 0 open

    def reference(self) -> np.ndarray:
        """The hybrid-impedance law's reference ``[e_qd, F_d, a]`` (18,)."""
        return np.concatenate([self.e_qd, self.F_d, self.a])


@dataclass(frozen=True)
class Transition:
    t_s: float
    src: Stage
    dst: Stage
    reason: Reason

    def __str__(self) -> str:
        return f"t = {self.t_s:7.3f} s  {self.src.name} -> {self.dst.name}  ({self.reason.name})"


# state vector layout
STATE_NAMES = ("t_s", "stage", "resume_stage", "t_in_stage_s", "x_cmd_m", "t_docked_s", "lock_cmd", "max_stage")
_T, _ST, _RES, _TIN, _XC, _TD, _LK, _MAX = range(8)


def initial_state(e_q0: np.ndarray | None = None) -> np.ndarray:
    """Start in INIT with the x command at the measured relative x."""
    s = np.zeros(len(STATE_NAMES))
    s[_ST] = Stage.INIT
    s[_RES] = Stage.INIT
    s[_XC] = 0.0 if e_q0 is None else float(e_q0[0])
    s[_MAX] = Stage.INIT
    return s


def stages_completed(state: np.ndarray) -> int:
    """Number of the seven stages finished: 7 once FINAL has run its dwell."""
    if int(state[_ST]) == Stage.DONE:
        return 7
    return max(0, int(state[_MAX]) - 1)


def _toward(x: float, target: float, dx: float) -> float:
    if x > target:
        return max(target, x - dx)
    return min(target, x + dx)


def step(state: np.ndarray, inp: SeqInput, p: SequencerParams) -> tuple[np.ndarray, SeqOutput, Transition | None]:
    """One sequencer step; returns a new state (the input state is not modified)."""
    s = np.array(state, dtype=float)
    dt = p.dt_s
    t = s[_T]
    st = Stage(int(s[_ST]))
    e = np.asarray(inp.e_q, dtype=float)
    Fyz = float(np.hypot(inp.F[1], inp.F[2]))
    err_yz = float(max(abs(e[1]), abs(e[2])))
    x_cmd = s[_XC]
    lock = s[_LK]
    new: Stage | None = None
    reason: Reason | None = None
    a = np.ones(6)

    if st == Stage.INIT:
        a[:] = 0.0
        x_cmd = e[0]
        if s[_TIN] >= p.t_init_s:
            new, reason = Stage.RETRACT, Reason.TIMER
    elif st == Stage.RETRACT:
        x_cmd = p.x_retract_m
        if abs(e[0] - p.x_retract_m) < p.tol_x_m and err_yz < p.tol_yz_m:
            new, reason = Stage.APPROACH, Reason.ALIGNED
    elif st in (Stage.APPROACH, Stage.CONTACT):
        if err_yz > p.tol_out_m:
            new, reason = Stage.SAFETY, Reason.OUT_OF_RANGE
        elif Fyz > p.F_limit_N:
            new, reason = Stage.SAFETY, Reason.FORCE_LIMIT
        else:
            v = p.v_approach_m_s * (p.slow_factor if Fyz > p.F_slow_N else 1.0)
            x_cmd = _toward(x_cmd, -p.preload_m, v * dt)
            if st == Stage.APPROACH and e[0] < p.x_contact_m:
                new, reason = Stage.CONTACT, Reason.PINS_AT_FACE
            elif st == Stage.CONTACT:
                s[_TD] = s[_TD] + dt if e[0] < p.x_docked_m else 0.0
                if s[_TD] >= p.t_dwell_s:
                    lock = 1.0
                if lock > 0.5 and inp.latched:
                    new, reason = Stage.LOCKED, Reason.LATCHED
    elif st == Stage.SAFETY:
        if Fyz > p.F_limit_N:
            x_cmd = _toward(x_cmd, p.x_retract_m, p.v_approach_m_s * dt)
        if err_yz < p.tol_yz_m and Fyz < p.F_resume_N:
            new, reason = Stage(int(s[_RES])), Reason.RECOVERED
    elif st == Stage.LOCKED:
        lock = 1.0
        if s[_TIN] >= p.t_locked_s:
            new, reason = Stage.RETURN, Reason.TIMER
    elif st == Stage.RETURN:
        lock = 0.0
        if not inp.latched:
            x_cmd = _toward(x_cmd, p.x_retract_m, p.v_return_m_s * dt)
        if e[0] > p.x_retract_m - p.tol_x_m and not inp.latched:
            new, reason = Stage.FINAL, Reason.UNLATCHED_HOME
    elif st == Stage.FINAL:
        x_cmd = p.x_retract_m
        if s[_TIN] >= p.t_final_s:
            new, reason = Stage.DONE, Reason.TIMER
    if st == Stage.DONE:
        x_cmd = p.x_retract_m
        a[:] = 0.0

    event = None
    if new is not None and new != st:
        if new == Stage.SAFETY:
            s[_RES] = st
        event = Transition(float(t + dt), st, new, reason)  # type: ignore[arg-type]
        s[_ST] = new
        s[_TIN] = 0.0
        s[_TD] = 0.0
        if new <= Stage.FINAL:
            s[_MAX] = max(s[_MAX], float(new))
    else:
        s[_TIN] += dt
    s[_T] = t + dt
    s[_XC] = x_cmd
    s[_LK] = lock
    e_qd = np.array([x_cmd, 0.0, 0.0, 0.0, 0.0, 0.0])
    if st == Stage.INIT:
        e_qd = e.copy()
    return s, SeqOutput(e_qd, np.zeros(6), a, float(lock)), event


class SequencedController(Controller):
    r"""The docking FSM composed with a hybrid-impedance law: one step-protocol controller.

    ``y = [law y (30), lock sensor]``, ``u = [law u (6), lock command]``,
    ``state = [FSM state (8), law state]``, ``params`` = the law's parameters. The
    reference input is ignored (the FSM generates the reference). ``diag`` = law diag
    + ``[stage, x_cmd]``. :attr:`last_transition` is *not* state; transitions are
    recovered from the logged stage sequence by :func:`transitions_from_stages`.
    """

    def __init__(self, law: Controller, params: SequencerParams, name: str | None = None) -> None:
        if abs(law.dt_s - params.dt_s) > 1e-12:
            raise ConfigError(f"sequencer dt_s {params.dt_s} != law dt_s {law.dt_s}")
        self.law = law
        self.params = params
        self.name = name or law.name
        self.dt_s = law.dt_s
        self.ns = len(STATE_NAMES)
        self.nx = self.ns + law.nx
        self.ny = law.ny + 1
        self.nr = 0
        self.nu = law.nu + 1
        self.np_ = law.np_
        self.y_names = (*law.y_names, "latched")
        self.u_names = (*law.u_names, "lock_cmd")
        self.diag_names = (*law.diag_names, "stage", "x_cmd_m")

    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        e0 = None if y0 is None else y0[24:30]
        xl = self.law.initial_state(None if y0 is None else y0[: self.law.ny])
        return np.concatenate([initial_state(e0), xl])

    def default_params(self) -> np.ndarray:
        return self.law.default_params()

    def step(self, state, y, ref, params=None):
        ns = self.ns
        ny = self.law.ny
        inp = SeqInput(e_q=y[24:30], F=y[18:24], latched=bool(y[ny] > 0.5))
        sq, out, _ = step(state[:ns], inp, self.params)
        u, xl, info = self.law.step(state[ns:], y[:ny], out.reference(), params)
        diag = np.concatenate([info.diag, [sq[_ST], sq[_XC]]])
        return (np.concatenate([u, [out.lock_cmd]]), np.concatenate([sq, xl]),
                StepInfo(worst_status(info.status, 0), diag))


def transitions_from_stages(t_s: np.ndarray, stage: np.ndarray) -> list[tuple[float, int, int]]:
    """``[(t, from, to), ...]`` from a logged stage sequence."""
    stage = np.asarray(stage).astype(int)
    idx = np.nonzero(np.diff(stage))[0] + 1
    return [(float(t_s[i]), int(stage[i - 1]), int(stage[i])) for i in idx]


__all__.append("transitions_from_stages")
