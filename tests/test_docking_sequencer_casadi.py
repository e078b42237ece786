"""CasADi docking sequencer (optctl.laws.docking_sequencer) == the numpy FSM (optctl.sequencer), bit for bit.

Every comparison below is exact (``np.array_equal`` / ``==``): the CasADi graph performs
the numpy FSM's floating-point operations in the same order, so no tolerance is needed.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess

import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.laws.docking_sequencer import (
    CODEGEN_TARGETS,
    DIAG_NAMES,
    P_NAMES,
    X_NAMES,
    params_vector,
    scripted_docking_trajectory,
    sequencer_casadi_law,
)
from optctl.protocol import Status
from optctl.sequencer import Reason, SeqInput, SequencerParams, Stage, initial_state, stages_completed, step

# the shortened timings of tests/test_sequencer.py
P = SequencerParams(dt_s=0.01, t_init_s=0.1, t_locked_s=0.5, t_final_s=0.1, t_dwell_s=0.05)
R0 = np.zeros(0)


@pytest.fixture(scope="module")
def law():
    return sequencer_casadi_law(P)


def flat(out) -> np.ndarray:
    return np.concatenate([out.e_qd, out.F_d, out.a, [out.lock_cmd]])


def y_of(inp: SeqInput) -> np.ndarray:
    return np.concatenate([inp.e_q, inp.F, [1.0 if inp.latched else 0.0]])


class Twin:
    """Steps the numpy FSM and the CasADi law side by side; asserts identity every step."""

    def __init__(self, law, e0, params=P, p=None):
        self.law, self.P = law, params
        self.p = law.default_params() if p is None else p
        self.s = initial_state(e0)
        self.x = law.initial_state(np.r_[e0, np.zeros(7)])
        assert np.array_equal(self.x[:8], self.s) and np.all(self.x[8:] == 0.0)
        self.events: list = []
        self.law_events: list = []
        self.stages: list[int] = []

    def step(self, inp: SeqInput):
        st_before = int(self.s[1])
        self.s, out, ev = step(self.s, inp, self.P)
        u, self.x, info = self.law.step(self.x, y_of(inp), R0, self.p)
        assert np.array_equal(self.x[:8], self.s), (self.x[:8], self.s)
        assert np.array_equal(u, flat(out)), (u, flat(out))
        assert np.array_equal(self.x[8:14], out.e_qd) and self.x[14] == out.a[0]  # hold memory
        d = info.diag
        assert d[0] == self.s[1] and d[3] == st_before and d[2] == stages_completed(self.s)
        assert d[4] == self.s[4] and d[5] == self.s[3]
        if ev is None:
            assert d[1] == 0.0
        else:
            self.events.append((ev.t_s, int(ev.src), int(ev.dst), int(ev.reason)))
        if d[1] > 0:
            self.law_events.append((float(self.x[0]), int(d[3]), int(d[0]), int(d[1])))
        in_safety = st_before == Stage.SAFETY or int(self.s[1]) == Stage.SAFETY
        assert info.status == (Status.HELD if in_safety else Status.OK)
        assert self.events == self.law_events
        self.stages.append(int(self.s[1]))
        return out, ev


# the kinematic plant of tests/test_sequencer.py (relative x follows the command with a lag)
from test_sequencer import Scripted  # noqa: E402


def run(tw, plant, n, stop_done=True):
    out = None
    for _ in range(n):
        out, _ = tw.step(plant.inp())
        plant.follow(out)
        if stop_done and int(tw.s[1]) == Stage.DONE:
            break
    return out


def to_approach(law):
    plant = Scripted()
    tw = Twin(law, plant.e)
    while not tw.events or tw.events[-1][2] != Stage.APPROACH:
        plant.follow(tw.step(plant.inp())[0])
    return plant, tw


# ----------------------------------------------------------------------------- scenarios


def test_full_sequence_seven_stages_identical(law):
    plant = Scripted()
    tw = Twin(law, plant.e)
    out = run(tw, plant, 5000)
    assert [e[2] for e in tw.events] == [Stage.RETRACT, Stage.APPROACH, Stage.CONTACT, Stage.LOCKED,
                                         Stage.RETURN, Stage.FINAL, Stage.DONE]
    assert [e[3] for e in tw.events] == [Reason.TIMER, Reason.ALIGNED, Reason.PINS_AT_FACE, Reason.LATCHED,
                                         Reason.TIMER, Reason.UNLATCHED_HOME, Reason.TIMER]
    assert tw.law_events == tw.events  # same transition times (t_s of x_next), exactly
    assert stages_completed(tw.s) == 7 and out.e_qd[0] == P.x_retract_m
    # DONE holds: a = 0, x at the retraction, no further transitions
    run(tw, plant, 20, stop_done=False)
    assert len(tw.events) == 7 and tw.x[14] == 0.0


def test_retract_waits_for_yz_alignment_identical(law):
    plant = Scripted(y=0.02)
    tw = Twin(law, plant.e)
    out, _ = tw.step(plant.inp())
    assert np.all(out.a == 0.0) and np.array_equal(out.e_qd, plant.e)  # INIT: e_qd = e (6)
    run(tw, plant, 200)
    assert tw.stages[-1] == Stage.RETRACT
    plant.e[1] = 0.009
    run(tw, plant, 5)
    assert tw.events[-1][2:] == (Stage.APPROACH, Reason.ALIGNED)


def test_safety_out_of_range_entry_hysteresis_exit_identical(law):
    plant, tw = to_approach(law)
    run(tw, plant, 100)
    plant.e[2] = -0.02
    tw.step(plant.inp())
    assert tw.events[-1][2:] == (Stage.SAFETY, Reason.OUT_OF_RANGE) and tw.x[2] == Stage.APPROACH
    run(tw, plant, 50)
    plant.e[2] = -0.012  # inside tol_out, outside tol_yz: stays
    tw.step(plant.inp())
    assert tw.stages[-1] == Stage.SAFETY
    plant.e[2] = -0.004
    tw.step(plant.inp())
    assert tw.events[-1][2:] == (Stage.APPROACH, Reason.RECOVERED)
    run(tw, plant, 10)


def test_force_slow_limit_backoff_resume_identical(law):
    plant, tw = to_approach(law)
    run(tw, plant, 3)
    for F_y, n in ((600.0, 5), (1200.0, 20), (1000.0, 3), (350.0, 5), (100.0, 5)):
        plant.F[1] = F_y
        run(tw, plant, n)
    kinds = [e[2:] for e in tw.events[2:]]
    assert kinds == [(Stage.SAFETY, Reason.FORCE_LIMIT), (Stage.APPROACH, Reason.RECOVERED)]


def test_contact_lock_timing_and_safety_from_contact_identical(law):
    """CONTACT: dwell timer, lock command, latch delay; SAFETY from CONTACT resumes CONTACT."""
    plant, tw = to_approach(law)
    while tw.stages[-1] != Stage.CONTACT:
        out, _ = tw.step(plant.inp())
        plant.follow(out)
    plant.F[2] = 1500.0  # over the limit in CONTACT
    run(tw, plant, 4)
    plant.F[2] = 0.0
    run(tw, plant, 2)
    assert [e[2:] for e in tw.events[-2:]] == [(Stage.SAFETY, Reason.FORCE_LIMIT), (Stage.CONTACT, Reason.RECOVERED)]
    # the latch closes only 0.07 s after the command
    k_cmd = None
    for k in range(400):
        inp = plant.inp()
        out, _ = tw.step(SeqInput(inp.e_q, inp.F, k_cmd is not None and k - k_cmd >= 7))
        plant.e[0] += 0.2 * (out.e_qd[0] - plant.e[0])
        if out.lock_cmd > 0.5 and k_cmd is None:
            k_cmd = k
            assert tw.s[5] >= P.t_dwell_s
        if tw.stages[-1] == Stage.LOCKED:
            break
    assert tw.events[-1][2:] == (Stage.LOCKED, Reason.LATCHED) and k - k_cmd == 7


def test_no_latch_feedback_waits_in_contact_identical(law):
    plant = Scripted()
    tw = Twin(law, plant.e)
    for _ in range(3000):
        out, _ = tw.step(SeqInput(plant.e.copy(), plant.F.copy(), False))
        plant.e[0] += 0.2 * (out.e_qd[0] - plant.e[0])
    assert tw.stages[-1] == Stage.CONTACT and out.lock_cmd == 1.0 and stages_completed(tw.s) == 3


# ----------------------------------------------------------------------------- fuzz


def fuzz_inputs(rng, n: int, prm: SequencerParams) -> np.ndarray:
    """Regime-switching random measurements that drive the FSM through every stage, with
    exact threshold values injected (strict vs non-strict comparisons)."""
    Y = np.zeros((n, 13))
    rx = ryz = rF = 0
    lat = False
    for k in range(n):
        if rng.random() < 0.04:
            rx = rng.integers(4)
        if rng.random() < 0.03:
            ryz = rng.choice(3, p=[0.8, 0.1, 0.1])
        if rng.random() < 0.03:
            rF = rng.choice(3, p=[0.7, 0.15, 0.15])
        if rng.random() < 0.05:
            lat = not lat
        ex = (rng.uniform(prm.x_retract_m - 0.01, prm.x_retract_m + 0.01), rng.uniform(-0.004, 0.002),
              rng.uniform(-0.05, 0.4), rng.uniform(prm.x_contact_m - 0.015, prm.x_contact_m + 0.015))[rx]
        if ryz == 0:
            eyz = rng.normal(0, 0.003, 2)
        elif ryz == 1:
            eyz = rng.uniform(-0.03, 0.03, 2)
        else:
            eyz = rng.choice([-1, 1], 2) * rng.uniform(prm.tol_yz_m - 0.002, prm.tol_out_m + 0.002, 2)
        if rF == 0:
            Fyz = rng.normal(0, 100, 2)
        elif rF == 1:
            Fyz = rng.uniform(-1500, 1500, 2)
        else:
            Fyz = np.array([rng.choice([prm.F_resume_N, prm.F_slow_N, prm.F_limit_N]) + rng.normal(0, 30), 0.0])
        # exact threshold values (strict vs non-strict comparisons), each channel independently
        if rng.random() < 0.04:
            ex = rng.choice([prm.x_contact_m, prm.x_docked_m, prm.x_retract_m - prm.tol_x_m,
                             prm.x_retract_m + prm.tol_x_m])
        if rng.random() < 0.04:
            eyz = rng.permutation([rng.choice([-1, 1]) * rng.choice([prm.tol_yz_m, prm.tol_out_m]), 0.0])
        if rng.random() < 0.04:
            Fyz = rng.permutation([rng.choice([-1, 1]) * rng.choice([prm.F_resume_N, prm.F_slow_N,
                                                                     prm.F_limit_N]), 0.0])
        rest = rng.normal(0, [0.01, 0.01, 0.01, 50, 50, 50, 50])
        Y[k] = np.r_[ex, eyz, rest[:3], rng.normal(0, 100), Fyz, rest[3:6], 1.0 if lat else 0.0]
    return Y


def run_fuzz(law, Y, prm, p):
    """Step both FSMs along Y (restart at DONE); returns the law's (u, x, status, diag) log."""
    tw = Twin(law, Y[0, :6], prm, p)
    log = []
    visits = set()
    safety_reasons = set()
    for k in range(len(Y)):
        y = Y[k]
        x_before = tw.x.copy()
        tw.step(SeqInput(y[:6], y[6:12], bool(y[12] > 0.5)))
        u, xn, info = law.step(x_before, y, R0, p)  # replay from the stored state: pure
        assert np.array_equal(xn, tw.x)
        log.append((x_before, u, xn, info.status, info.diag))
        visits.add(tw.stages[-1])
        if tw.events and tw.events[-1][2] == Stage.SAFETY:
            safety_reasons.add(tw.events[-1][3])
        if tw.stages[-1] == Stage.DONE:
            tw.s = initial_state(y[:6])
            tw.x = law.initial_state(y)
    return log, visits, safety_reasons


def test_random_fuzz_matches_numpy_step_for_step_and_compiled_c(law):
    rng = np.random.default_rng(20261212)
    Y = fuzz_inputs(rng, 4000, P)
    log, visits, reasons = run_fuzz(law, Y, P, law.default_params())
    assert visits == set(int(s) for s in Stage)  # the fuzz reaches every stage
    assert reasons == {Reason.OUT_OF_RANGE, Reason.FORCE_LIMIT}
    # the generated C (optctl.codegen.build) equals the VM on the same states and inputs
    fast = law.compiled()
    p0 = law.default_params()
    for k, (x, u, xn, st, dg) in enumerate(log):
        uc, xc, ic = fast.step(x, Y[k], R0, p0)
        assert np.array_equal(uc, u) and np.array_equal(xc, xn) and ic.status == st and np.array_equal(ic.diag, dg)


def test_fuzz_with_randomised_parameters_through_p(law):
    """Thresholds travel through ``p`` (no rebuild): random valid SequencerParams, same law."""
    rng = np.random.default_rng(7)
    for _ in range(3):
        kw = {k: float(getattr(P, k)) * rng.uniform(0.7, 1.3) for k in P_NAMES}
        kw["tol_out_m"] = kw["tol_yz_m"] * rng.uniform(1.2, 2.0)
        kw["F_slow_N"] = kw["F_resume_N"] * rng.uniform(1.1, 1.5)
        kw["F_limit_N"] = kw["F_slow_N"] * rng.uniform(1.5, 3.0)
        kw["slow_factor"] = rng.uniform(0.1, 1.0)
        prm = SequencerParams(dt_s=P.dt_s, **kw)
        Y = fuzz_inputs(rng, 1000, prm)
        _, visits, _ = run_fuzz(law, Y, prm, params_vector(prm))
        assert {Stage.APPROACH, Stage.CONTACT, Stage.SAFETY} <= visits


def test_fuzz_dyadic_timers_hit_timer_thresholds_exactly():
    """dt = 2^-7 s and timers that are exact multiples: ``t_in >= t_init`` etc. meet with equality."""
    prm = dataclasses.replace(P, dt_s=2.0**-7, t_init_s=8 * 2.0**-7, t_dwell_s=4 * 2.0**-7,
                              t_locked_s=32 * 2.0**-7, t_final_s=8 * 2.0**-7)
    dlaw = sequencer_casadi_law(prm)
    rng = np.random.default_rng(11)
    _, visits, _ = run_fuzz(dlaw, fuzz_inputs(rng, 2500, prm), prm, dlaw.default_params())
    assert visits == set(int(s) for s in Stage)


# ----------------------------------------------------------------------------- bad input


def test_nonfinite_input_holds_output_e_nonfinite_and_resumes_identically(law):
    plant, tw = to_approach(law)
    out = run(tw, plant, 30)
    fast = law.compiled()
    u_last = flat(out)
    for ch in (0, 2, 7, 12):
        for bad in (np.nan, np.inf, -np.inf):
            y = y_of(plant.inp())
            y[ch] = bad
            for f in (law, fast):
                u, xn, info = f.step(tw.x, y, R0)
                assert info.status == Status.E_NONFINITE
                assert np.all(np.isfinite(u)) and np.array_equal(u, u_last)
                assert np.array_equal(xn, tw.x) and np.all(info.diag == 0.0)  # not advanced
    # a NaN parameter is refused the same way; the numpy FSM never saw those steps
    p_bad = law.default_params()
    p_bad[P_NAMES.index("F_limit_N")] = np.nan
    u, xn, info = law.step(tw.x, y_of(plant.inp()), R0, p_bad)
    assert info.status == Status.E_NONFINITE and np.array_equal(u, u_last) and np.array_equal(xn, tw.x)
    run(tw, plant, 50)  # identical continuation


def test_hold_before_first_step_is_zero_and_bad_stage_is_not_init(law):
    x0 = law.initial_state()
    y = np.full(13, np.nan)
    u, xn, info = law.step(x0, y, R0)
    assert info.status == Status.E_NONFINITE and np.all(u == 0.0) and np.array_equal(xn, x0)
    x_bad = x0.copy()
    x_bad[X_NAMES.index("stage")] = 4.5
    u, xn, info = law.step(x_bad, np.zeros(13), R0)
    assert info.status == Status.E_NOT_INIT and np.all(np.isfinite(u)) and np.array_equal(xn, x_bad)
    x_bad[X_NAMES.index("e_qd_prev_y")] = np.inf  # corrupt hold memory: zero, never Inf out
    u, _, info = law.step(x_bad, np.zeros(13), R0)
    assert info.status == Status.E_NONFINITE and np.all(np.isfinite(u))


def test_layout_and_dt_check(law):
    assert (law.nx, law.ny, law.nr, law.nu, law.np_) == (15, 13, 0, 19, 17)
    assert law.diag_names == DIAG_NAMES and law.p_names == P_NAMES
    assert set(P_NAMES) == {f.name for f in dataclasses.fields(SequencerParams)} - {"dt_s"}
    assert np.array_equal(law.default_params(), params_vector(P))
    with pytest.raises(ConfigError):
        sequencer_casadi_law(P, 0.002)


# ----------------------------------------------------------------------------- codegen


def test_codegen_target_and_scripted_trajectory_cover_the_sequence():
    desc, factory, maker = CODEGEN_TARGETS["docking_seq"]
    from optctl.codegen.targets import targets

    assert "docking_seq" in targets()
    tlaw = factory()
    assert tlaw.dt_s == SequencerParams().dt_s and np.array_equal(tlaw.default_params(),
                                                                   params_vector(SequencerParams()))
    Y, R = maker(tlaw)
    assert R.shape == (len(Y), 0) and np.all(np.isfinite(Y))
    x = tlaw.initial_state(Y[0])
    s = initial_state(Y[0, :6])
    prm = SequencerParams()
    seen = []
    for y in Y:  # the codegen replay data is itself a numpy-equivalence run at 500 Hz
        s, out, ev = step(s, SeqInput(y[:6], y[6:12], bool(y[12] > 0.5)), prm)
        u, x, info = tlaw.step(x, y, R0)
        assert np.array_equal(u, flat(out)) and np.array_equal(x[:8], s)
        if ev:
            seen.append((ev.dst, ev.reason))
    assert (Stage.SAFETY, Reason.OUT_OF_RANGE) in seen and (Stage.SAFETY, Reason.FORCE_LIMIT) in seen
    assert seen[-1] == (Stage.DONE, Reason.TIMER)


@pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None, reason="needs make and cc")
def test_generated_package_replays_a_short_trajectory(tmp_path):
    """The package generator on this law (short trajectory: INIT, RETRACT, APPROACH, SAFETY)."""
    from optctl.codegen.package import generate_package

    tlaw = sequencer_casadi_law(SequencerParams())
    Y, R = scripted_docking_trajectory(tlaw, seconds=4.0)
    generate_package(tlaw, tmp_path, trajectory=(Y, R), use_cache=False)
    res = subprocess.run(["make", "-s", "-C", str(tmp_path), "test"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "PASS" in res.stdout, res.stdout + res.stderr


# ----------------------------------------------------------------------------- the docking experiment


def test_docking_controller_law_layout_and_checks():
    from optctl.laws.docking_sequencer import docking_controller_law

    with pytest.raises(ConfigError):
        docking_controller_law(sequencer_casadi_law(P))  # not a hybrid-impedance law
    from optctl.codegen.targets import targets
    from optctl.experiments._codegen_targets import docking_closed_loop_inputs

    assert {"docking_seq", "docking_hybrid"} <= set(targets())
    ctl = targets()["docking_hybrid"][1]()
    Y, _ = docking_closed_loop_inputs(ctl, seconds=1.2)  # INIT -> RETRACT at 1 s
    seq = sequencer_casadi_law(SequencerParams(dt_s=ctl.dt_s))
    assert ctl.nu == 7 and len(ctl.diag_names) == ctl.function.nnz_out(3) and ctl.x_names[:15] == X_NAMES
    x, xs = ctl.initial_state(Y[0]), seq.initial_state(np.r_[Y[0, 24:30], Y[0, 18:24], Y[0, 30]])
    p_seq = ctl.default_params()[-17:]
    for y in Y:
        u, x, info = ctl.step(x, y, R0)
        us, xs, infos = seq.step(xs, np.r_[y[24:30], y[18:24], y[30]], R0, p_seq)
        assert u[6] == us[18] and np.array_equal(x[:15], xs)
        named = dict(zip(ctl.diag_names[-6:], info.diag[-6:]))
        assert named == dict(zip(DIAG_NAMES, infos.diag))
    assert x[1] == Stage.RETRACT


def test_seed002c_experiment_casadi_sequencer_and_c_backend_reproduce_the_numpy_run():
    """The CI-length docking experiment (30 s, seed 0): the numpy SequencedController, the
    one-function CasADi controller (compiled) and the generated C package in the loop
    (``--backend c``) give the same series, metrics and transitions."""
    from optctl.experiments.seed002c_docking import EXPERIMENT, Docking002c
    import optctl.codegen.sil  # noqa: F401  (provides the "c" controller backend)
    from optctl.runner import Progress
    from optctl.sim.loop import CONTROLLER_BACKEND

    d = EXPERIMENT.ci_duration_s
    ref = EXPERIMENT.run(d, 0, Progress(False))
    cas = Docking002c("casadi").run(d, 0, Progress(False))
    token = CONTROLLER_BACKEND.set("c")
    try:
        sil = EXPERIMENT.run(d, 0, Progress(False))
    finally:
        CONTROLLER_BACKEND.reset(token)
    assert ref.run("hybrid-impedance").metrics["stages_completed"] == 7
    for a, b, c in zip(ref.runs, cas.runs, sil.runs):
        assert a.metrics == b.metrics
        for k in a.series:
            x = np.asarray(a.series[k], dtype=float)
            assert np.array_equal(x, np.asarray(b.series[k], dtype=float)), k
            scale = max(float(np.max(np.abs(x))), 1e-300)
            assert np.max(np.abs(x - np.asarray(c.series[k], dtype=float))) <= 1e-9 * scale, k
        assert ref.extra[f"transitions_{a.name}"] == cas.extra[f"transitions_{a.name}"] == \
            sil.extra[f"transitions_{a.name}"]
    assert {k: v for k, v in ref.extra.items() if k != "mismatch"} == \
        {k: v for k, v in cas.extra.items() if k != "mismatch"}
    with pytest.raises(ConfigError):
        Docking002c("matlab")


def test_jacobians_match_finite_differences_away_from_guards(law):
    """Where the FSM is smooth (inside a stage, away from every threshold) the CasADi
    Jacobians of (u, x_next) w.r.t. (x, y) equal central differences."""
    import casadi as ca

    f = law.function
    xs, ys = ca.SX.sym("x", law.nx), ca.SX.sym("y", law.ny)
    out = f(xs, ys, ca.SX(0, 1), law.default_params())
    J = ca.Function("J", [xs, ys], [ca.jacobian(ca.vertcat(out[0], out[1]), ca.vertcat(xs, ys))])
    g = ca.Function("g", [xs, ys], [ca.vertcat(out[0], out[1])])
    plant, tw = to_approach(law)
    run(tw, plant, 20)
    pts = [(law.initial_state(np.r_[0.133, 0.001, -0.002, 0, 0, 0, np.zeros(7)]),
            np.r_[0.133, 0.001, -0.002, 0.01, 0.0, 0.0, np.zeros(7)]),  # INIT: e_qd = e
           (tw.x.copy(), y_of(plant.inp()))]  # APPROACH mid-ramp: x_cmd' = x_cmd - v h
    x_s = tw.x.copy()
    x_s[1], x_s[2] = Stage.SAFETY, Stage.APPROACH
    y_s = y_of(plant.inp())
    y_s[7] = 1100.0  # SAFETY above the force limit: backs off at v_approach
    pts.append((x_s, y_s))
    h = 1e-7
    for x0, y0 in pts:
        z0 = np.r_[x0, y0]
        discrete = [X_NAMES.index(k) for k in ("stage", "resume_stage", "max_stage")]
        cols = [i for i in range(z0.size) if i not in discrete]  # stage indices are not perturbed
        Jn = np.zeros((law.nu + law.nx, z0.size))
        for i in cols:
            zp, zm = z0.copy(), z0.copy()
            zp[i] += h
            zm[i] -= h
            Jn[:, i] = (np.asarray(g(zp[: law.nx], zp[law.nx :])).ravel()
                        - np.asarray(g(zm[: law.nx], zm[law.nx :])).ravel()) / (2 * h)
        Ja = np.asarray(J(x0, y0))
        Ja[:, discrete] = 0.0
        assert np.allclose(Ja, Jn, atol=1e-6), np.argwhere(~np.isclose(Ja, Jn, atol=1e-6))[:5]
        assert np.abs(Ja).sum() > 0
