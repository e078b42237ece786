"""Docking FSM (seed 002c): transitions on scripted inputs, including the safety stage."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.sequencer import (
    Reason,
    SeqInput,
    SequencedController,
    SequencerParams,
    Stage,
    initial_state,
    stages_completed,
    step,
    transitions_from_stages,
)

P = SequencerParams(dt_s=0.01, t_init_s=0.1, t_locked_s=0.5, t_final_s=0.1, t_dwell_s=0.05)


class Scripted:
    """A kinematic 'plant': the relative x follows the command with a first-order lag."""

    def __init__(self, x0=0.133, y=0.0, z=0.0):
        self.e = np.array([x0, y, z, 0, 0, 0], dtype=float)
        self.F = np.zeros(6)
        self.latched = False

    def inp(self):
        return SeqInput(self.e.copy(), self.F.copy(), self.latched)

    def follow(self, out, tau=0.05, dt=0.01):
        self.e[0] += dt / tau * (out.e_qd[0] - self.e[0])
        self.latched = out.lock_cmd > 0.5 and self.e[0] < 0.001


def run(plant, s, n, events, script=None):
    for k in range(n):
        if script:
            script(k, plant)
        s, out, ev = step(s, plant.inp(), P)
        if ev:
            events.append(ev)
        plant.follow(out)
        if int(s[1]) == Stage.DONE:
            break
    return s, out


def test_full_sequence_visits_the_seven_stages_in_order():
    plant = Scripted()
    s = initial_state(plant.e)
    events = []
    s, out = run(plant, s, 5000, events)
    assert [ev.dst for ev in events] == [Stage.RETRACT, Stage.APPROACH, Stage.CONTACT, Stage.LOCKED,
                                         Stage.RETURN, Stage.FINAL, Stage.DONE]
    assert [ev.reason for ev in events] == [Reason.TIMER, Reason.ALIGNED, Reason.PINS_AT_FACE, Reason.LATCHED,
                                            Reason.TIMER, Reason.UNLATCHED_HOME, Reason.TIMER]
    assert stages_completed(s) == 7
    # retraction went to 300 mm and the approach ramp never exceeds v_approach
    t = {ev.dst: ev.t_s for ev in events}
    assert t[Stage.CONTACT] - t[Stage.APPROACH] >= (0.3 - P.x_contact_m) / P.v_approach_m_s - 0.1
    assert out.lock_cmd == 0.0 and out.e_qd[0] == pytest.approx(P.x_retract_m)


def test_init_holds_platform_and_retract_waits_for_yz_alignment():
    plant = Scripted(y=0.02)  # 20 mm lateral error: must not approach
    s = initial_state(plant.e)
    s, out, ev = step(s, plant.inp(), P)
    assert np.all(out.a == 0.0) and np.allclose(out.e_qd, plant.e)  # INIT holds
    events = []
    s, out = run(plant, s, 200, events)
    assert int(s[1]) == Stage.RETRACT and np.all(out.a == 1.0)
    plant.e[1] = 0.009  # within 10 mm
    s, out = run(plant, s, 5, events)
    assert events[-1].dst == Stage.APPROACH and events[-1].reason == Reason.ALIGNED


def _to_approach():
    plant = Scripted()
    s = initial_state(plant.e)
    events = []
    while not events or events[-1].dst != Stage.APPROACH:
        s, out, ev = step(s, plant.inp(), P)
        plant.follow(out)
        if ev:
            events.append(ev)
    return plant, s, events


def test_safety_suspends_x_when_target_leaves_range_and_resumes():
    plant, s, events = _to_approach()
    for _ in range(100):
        s, out, ev = step(s, plant.inp(), P)
        plant.follow(out)
    x_before = out.e_qd[0]
    plant.e[2] = -0.02  # target jumps 20 mm in z: out of range
    s, out, ev = step(s, plant.inp(), P)
    assert ev.dst == Stage.SAFETY and ev.reason == Reason.OUT_OF_RANGE
    xs = []
    for _ in range(50):
        s, out, ev = step(s, plant.inp(), P)
        plant.follow(out)
        xs.append(out.e_qd[0])
        assert ev is None
    assert np.ptp(xs) == 0.0 and xs[0] <= x_before  # x motion suspended
    plant.e[2] = -0.012  # back inside tol_out but not yet inside tol_yz: hysteresis keeps SAFETY
    s, out, ev = step(s, plant.inp(), P)
    assert ev is None and int(s[1]) == Stage.SAFETY
    plant.e[2] = -0.004
    s, out, ev = step(s, plant.inp(), P)
    assert ev.dst == Stage.APPROACH and ev.reason == Reason.RECOVERED
    s, out2, _ = step(s, plant.inp(), P)
    assert out2.e_qd[0] < xs[-1]  # moving forward again


def test_force_limit_backs_off_and_force_slows_the_ramp():
    plant, s, events = _to_approach()
    s1, o1, _ = step(s, plant.inp(), P)
    plant.F[1] = 600.0  # above F_slow: the ramp slows
    s2, o2, _ = step(s1, plant.inp(), P)
    d_fast = o1.e_qd[0] - step(s1, SeqInput(plant.e, np.zeros(6), False), P)[1].e_qd[0]
    d_slow = o1.e_qd[0] - o2.e_qd[0]
    assert d_slow == pytest.approx(P.slow_factor * d_fast)
    plant.F[1] = 1200.0  # above the limit
    s3, o3, ev = step(s2, plant.inp(), P)
    assert ev.dst == Stage.SAFETY and ev.reason == Reason.FORCE_LIMIT
    s4, o4, _ = step(s3, plant.inp(), P)
    assert o4.e_qd[0] > o3.e_qd[0]  # backs off while the force is over the limit
    plant.F[1] = 350.0  # below the limit but above F_resume: stays, x held
    s5, o5, ev = step(s4, plant.inp(), P)
    assert ev is None and o5.e_qd[0] == o4.e_qd[0]
    plant.F[1] = 100.0
    s6, o6, ev = step(s5, plant.inp(), P)
    assert ev.dst == Stage.APPROACH


def test_no_lock_without_latch_feedback_and_step_is_pure():
    plant = Scripted()
    s = initial_state(plant.e)
    events = []

    def never_latch(k, pl):
        pl.latched = False

    for _ in range(3000):
        never_latch(0, plant)
        s, out, ev = step(s, plant.inp(), P)
        plant.e[0] += 0.2 * (out.e_qd[0] - plant.e[0])
        if ev:
            events.append(ev)
    assert int(s[1]) == Stage.CONTACT and out.lock_cmd == 1.0  # commanded, waiting for the latch
    assert stages_completed(s) == 3
    s_copy = s.copy()
    a = step(s, plant.inp(), P)
    b = step(s, plant.inp(), P)
    assert np.array_equal(s, s_copy) and np.array_equal(a[0], b[0])


def test_transitions_from_logged_stages_and_params_validation():
    t = np.arange(6) * 0.1
    st = np.array([1, 1, 2, 2, 8, 2])
    assert transitions_from_stages(t, st) == [(0.2, 1, 2), (0.4, 2, 8), (0.5, 8, 2)]
    with pytest.raises(ConfigError):
        SequencerParams(tol_out_m=0.005)
    with pytest.raises(ConfigError):
        SequencerParams(F_resume_N=2000.0)


def test_sequenced_controller_composes_fsm_and_law():
    from optctl.laws.compliant import hybrid_impedance_law
    from optctl.models.stewart import load_platform

    plat = load_platform()
    law = hybrid_impedance_law(plat, 0.002, 0.01, X_start=plat.X0)
    ctl = SequencedController(law, SequencerParams(dt_s=0.002, t_init_s=0.01))
    y = np.zeros(31)
    y[0:6] = plat.lengths(plat.X0)
    y[6:18] = 5e6
    y[24:30] = [0.133, 0, 0, 0, 0, 0]
    x = ctl.initial_state(y)
    stages = []
    for _ in range(10):
        u, x, info = ctl.step(x, y, np.zeros(0))
        stages.append(info.diag[-2])
    assert u.shape == (7,) and stages[0] == Stage.INIT and stages[-1] == Stage.RETRACT
    # in RETRACT the desired relative x is 300 mm: target is 133 mm ahead, so the EE moves -x
    for _ in range(5):
        u, x, info = ctl.step(x, y, np.zeros(0))
    assert x[8 + 1] < plat.X0[0]
