"""Seed 002 (a)/(c): environments, contact plant, and both experiments shortened (paper directions)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.models.environment import (
    ArticulatedLink,
    DockingTarget,
    SpringDamperConstraint,
    load_environment_params,
    rounded_triangle,
)
from optctl.models.hydraulics import load_cylinder


@pytest.fixture(scope="module")
def ep():
    return load_environment_params()


def env_function(env):
    p = ca.SX.sym("p", 3)
    R = ca.SX.sym("R", 3, 3)
    v = ca.SX.sym("v", 3)
    w = ca.SX.sym("w", 3)
    xe = ca.SX.sym("xe", env.nx)
    ue = ca.SX.sym("ue", env.nu)
    d = ca.SX.sym("d", max(env.nd, 1))
    xd, wr, sig = env.rates(p, R, v, w, xe, ue, d)
    f = ca.Function("env", [p, R, v, w, xe, ue, d], [xd, wr, sig])

    def call(p0, v0=np.zeros(3), w0=np.zeros(3), R0=np.eye(3), xe0=None, ue0=None, d0=None):
        xe0 = env.initial_state() if xe0 is None else xe0
        ue0 = np.zeros(env.nu) if ue0 is None else ue0
        d0 = np.zeros(max(env.nd, 1)) if d0 is None else d0
        out = f(p0, R0, v0, w0, xe0, ue0, d0)
        return [np.array(o).ravel() for o in out]

    return f, call


def test_spring_damper_constraint_force_moment_and_jacobian():
    env = SpringDamperConstraint(P0_m=[0, 0, 1.9], directions=[[0, 0, 1], [0, 1, 0]], k_N_per_m=[2e6, 1e6],
                                 c_Ns_per_m=[1e3, 0.0], r_c_m=[0.1, 0, 0.3])
    f, call = env_function(env)
    # contact point 1 mm above the anchor plane in z, 2 mm in +y, moving up at 0.01 m/s
    p = np.array([-0.1, 0.002, 1.601])
    _, wr, sig = call(p, v0=np.array([0, 0, 0.01]))
    assert wr[2] == pytest.approx(-(2e6 * 1e-3 + 1e3 * 0.01))
    assert wr[1] == pytest.approx(-1e6 * 2e-3)
    arm = np.array([0.1, 0, 0.3])
    assert np.allclose(wr[3:], np.cross(arm, wr[:3]))
    # d(wrench)/d(position) against finite differences
    P = ca.SX.sym("P", 3)
    J = ca.Function("J", [P], [ca.jacobian(f(P, np.eye(3), np.zeros(3), np.zeros(3), np.zeros(0), np.zeros(0), 0)[1], P)])
    Jn = np.array(J(p))
    h = 1e-7
    fd = np.column_stack([(call(p + h * e)[1] - call(p - h * e)[1]) / (2 * h) for e in np.eye(3)])
    assert np.allclose(Jn, fd, rtol=1e-6, atol=1e-3)
    # unilateral: no pull when separated
    env_u = SpringDamperConstraint([0, 0, 1.9], [[0, 0, 1]], 2e6, 1e3, [0.1, 0, 0.3], unilateral=True)
    _, cu = env_function(env_u)
    assert np.allclose(cu(np.array([-0.1, 0, 1.59]))[1], 0.0)
    assert cu(np.array([-0.1, 0, 1.601]))[1][2] < 0
    with pytest.raises(ConfigError, match="unit"):
        SpringDamperConstraint([0, 0, 0], [[0, 0, 2]], 1.0, 0.0, [0, 0, 0])


def test_articulated_link_tension_swing_and_seventh_actuator(ep):
    sec = ep["test_rig"]
    A0 = np.array([0.0, 0.0, 2.0])
    env = ArticulatedLink(sec, load_cylinder("testrig6dof"), A0)  # the rig [test_rig] is sized for
    _, call = env_function(env)
    rA = np.asarray(sec["r_A_m"])
    p0 = A0 - rA
    xd, wr, sig = call(p0)
    names = dict(zip(env.sig_names, sig))
    assert abs(names["tension_N"]) < 1e-6 and names["swing_rad"] == pytest.approx(0.0)
    # platform 1 mm down: the link is stretched, it pulls A up (+z) and B's actuator sees no y force
    xd, wr, sig = call(p0 - np.array([0, 0, 1e-3]))
    names = dict(zip(env.sig_names, sig))
    assert names["tension_N"] == pytest.approx(sec["k_axial_N_per_m"] * 1e-3, rel=1e-6)
    assert wr[2] == pytest.approx(names["tension_N"]) and xd[1] == pytest.approx(0.0, abs=1e-6)
    # geometry of the 35 deg swing: A displaced to y = L sin 35, z = L (1 - cos 35) closer to B
    L = sec["link_length_m"]
    th = np.radians(35.0)
    dA = np.array([0.0, L * np.sin(th), L * (1 - np.cos(th))])
    xd, wr, sig = call(p0 + dA)
    names = dict(zip(env.sig_names, sig))
    assert names["swing_rad"] == pytest.approx(th, rel=1e-9)
    assert abs(names["tension_N"]) < 1e-3  # the geometry is compatible: no force
    # B pushed +y by 0.1 mm with A at the 35 deg pose: link shortened by 0.1 sin(35) mm, pushes A in -n
    x7 = env.initial_state()
    x7[0] += 1e-4
    xd, wr, sig = call(p0 + dA, xe0=x7)
    names = dict(zip(env.sig_names, sig))
    assert names["tension_N"] == pytest.approx(-sec["k_axial_N_per_m"] * 1e-4 * np.sin(th), rel=1e-3)
    assert wr[1] / wr[2] == pytest.approx(-np.tan(th), rel=1e-3)  # force along the link (B - A): y/z = -tan(swing)
    # 7th actuator at rest, valve closed: its equilibrium pressures hold zero force
    assert names["f7_N"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ConfigError, match="x7_mid_m"):
        ArticulatedLink({**sec, "x7_mid_m": 1.2}, load_cylinder("testrig6dof"), A0)
    with pytest.raises(ConfigError, match="x7_mid_m"):  # the full-scale section does not fit zju6dof's 0.5 m stroke
        ArticulatedLink(sec, load_cylinder("zju6dof"), A0)


def _dock_call(ep):
    sec = ep["docking"]
    E0 = np.array([0.0, 0.0, 1.9])
    env = DockingTarget(sec, E0)
    _, call = env_function(env)
    rE = np.asarray(sec["r_E_m"])
    pT0 = env.pT0

    def at(e, t=0.0, latched=0.0, v=None):
        """Wrench and signals with the relative position target - EE = e (target at its t-position);
        the EE moves with the target unless ``v`` is given (no relative velocity: no damping force)."""
        pT, vT = (np.asarray(a).ravel() for a in env.target(t))
        v = vT if v is None else v
        E = pT - np.asarray(e)
        _, wr, sig = call(E - rE, v0=v, xe0=np.array([t]), d0=np.array([latched]))
        return wr, dict(zip(env.sig_names, sig))

    return env, sec, at, pT0


def test_docking_pin_engages_only_when_aligned(ep):
    env, sec, at, _ = _dock_call(ep)
    L, c, ch = sec["pin_length_m"], sec["clearance_m"], sec["chamfer_m"]
    # free space: no force
    wr, s = at([0.1, 0.02, 0.0])
    assert np.allclose(wr, 0.0)
    # pin inserted 20 mm, aligned within the clearance: no force
    wr, s = at([L - 0.02, 0.5 * c, 0.0])
    assert np.allclose(wr[:3], 0.0)
    # inserted 20 mm, 3 mm off: straight wall pushes the EE toward the hole axis (+y here)
    wr, s = at([L - 0.02, 0.003, 0.0])
    assert wr[1] == pytest.approx(sec["k_wall_N_per_m"] * (0.003 - c), rel=1e-6)
    assert abs(wr[0]) < 1e-9
    # in the chamfer (2 mm deep, 7 mm of room), 8 mm off: 45 deg normal, radial and axial (pushing back) parts equal
    wr, s = at([L - 0.002, 0.008, 0.0])
    assert wr[1] > 0 and wr[0] == pytest.approx(-wr[1], rel=1e-6)
    # misaligned beyond the lead-in (15 mm off) at 2 mm depth: pin tip hits the face, pure -x force
    wr, s = at([L - 0.002, 0.015, 0.0])
    assert wr[0] == pytest.approx(-sec["k_face_N_per_m"] * 0.002, rel=1e-6) and abs(wr[1]) < 1e-9
    # fully home: face contact at e_x < 0
    wr, s = at([-0.001, 0.0, 0.0])
    assert wr[0] == pytest.approx(-sec["k_face_N_per_m"] * 0.001, rel=1e-6)
    # latched: 3-axis spring toward e = 0
    wr, s = at([0.001, 0.002, -0.001], latched=1.0)
    assert np.allclose(wr[:3], sec["k_lock_N_per_m"] * np.array([0.001, 0.002, -0.001]), rtol=1e-9)


def test_docking_latch_logic_and_target_motion(ep):
    env, sec, at, pT0 = _dock_call(ep)
    d = np.zeros(1)
    sig = {"e_x_m": 0.001, "rho_m": 0.002}
    assert env.discrete_update(d, np.array([0.0]), sig)[0] == 0.0  # not commanded
    assert env.discrete_update(d, np.array([1.0]), sig)[0] == 1.0  # commanded and captured
    far = {"e_x_m": 0.01, "rho_m": 0.002}
    assert env.discrete_update(d, np.array([1.0]), far)[0] == 0.0  # not home: cannot latch
    assert env.discrete_update(np.ones(1), np.array([1.0]), far)[0] == 1.0  # stays latched
    assert env.discrete_update(np.ones(1), np.array([0.0]), far)[0] == 0.0  # opens on command
    # target: starts at the paper's offset, +-100 mm, peak speeds 50 and 40 mm/s
    t = np.linspace(0.0, 20.0, 4001)
    P = env.target_numeric(t)
    assert np.allclose(P[0], pT0)
    assert np.allclose(pT0 - env.E0, [0.133, -0.026, -0.093])
    assert np.ptp(P[:, 1]) == pytest.approx(0.2, rel=1e-3) and np.ptp(P[:, 2]) == pytest.approx(0.2, rel=1e-3)
    v = np.diff(P, axis=0) / np.diff(t)[:, None]
    assert np.max(np.abs(v[:, 1])) == pytest.approx(0.05, rel=0.01)
    assert np.max(np.abs(v[:, 2])) == pytest.approx(0.04, rel=0.01)
    assert np.all(P[:, 0] == P[0, 0])
    ts = ca.SX.sym("t")
    tri = ca.Function("tri", [ts], [rounded_triangle(ts, 0.1, 0.05, 0.98)])
    assert float(tri(0.0)) == 0.0


def test_environment_file_validation(tmp_path):
    import shutil

    from optctl.models.config import params_path

    src = params_path("environment")
    bad = tmp_path / "env.toml"
    shutil.copy(src, bad)
    text = bad.read_text().replace("corner_rho = 0.98", "corner_rho = 1.5")
    bad.write_text(text)
    with pytest.raises(ConfigError, match="corner_rho"):
        load_environment_params(bad)
    bad.write_text(src.read_text().replace("k_lock_N_per_m = 1.0e5", "k_lock_N_per_m = -1.0"))
    with pytest.raises(ConfigError, match="k_lock_N_per_m"):
        load_environment_params(bad)


# -- contact plant ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dock_plant(ep):
    from optctl.sim.contact_plant import DockingPlant

    Xs = np.array([0.0, 0.0, 1.63, 0.0, 0.0, 0.0])
    return DockingPlant(env_params=ep, X_init=Xs, mismatch=True, noise=False)


def test_docking_plant_vision_latency_rate_and_plate(dock_plant, ep):
    pl = dock_plant
    rng = np.random.default_rng(0)
    x = pl.initial_state(rng)
    s = pl.initial_sensor_state(x)
    truths, ys = [], []
    u = np.zeros(7)
    for k in range(60):
        y, s = pl.measure(x, s, rng)
        truths.append(pl.relative_pose(pl.outputs(x)))
        ys.append(y)
        x = pl.advance(x, u, np.zeros(6))
    truths, ys = np.array(truths), np.array(ys)
    D = pl.delay
    M = pl.frame_every
    assert D == round(ep["vision"]["latency_s"] / pl.dt_s) and M == round(1 / (ep["vision"]["rate_Hz"] * pl.dt_s))
    # a frame at k = 20 shows the pose of k - D, held for M samples
    k = 2 * M
    assert np.allclose(ys[k, 24:30], truths[k - D], atol=1e-12)
    assert np.allclose(ys[k:k + M, 24:30], ys[k, 24:30])
    assert not np.allclose(ys[k + M, 24:30], ys[k, 24:30])
    # no contact: the plate reads only the end-effector's inertial force m_E a
    o = pl.outputs(x)
    raw = pl._raw(o)
    assert np.allclose(raw[18:21], pl.m_E * o["a_com"])
    assert ys[-1, 30] == 0.0  # not latched


def test_docking_plant_contact_inside_integration_is_passive(ep):
    """EE pressed on a stiff face with closed valves: bounded, no energy gain (coupling inside RK4)."""
    from optctl.sim.contact_plant import DockingPlant

    ep2 = {k: dict(v) for k, v in ep.items()}
    ep2["docking"]["target_start_m"] = [0.0, 0.0, 0.0]  # target face at the EE: e_x = 0
    ep2["docking"]["target_amp_m"] = [0.0, 0.0, 0.0]
    ep2["docking"]["k_face_N_per_m"] = 5e7  # far stiffer than the control period can hold
    Xs = np.array([0.0, 0.0, 1.63, 0.0, 0.0, 0.0])
    pl = DockingPlant(env_params=ep2, X_init=Xs, mismatch=False, noise=False)
    x = pl.initial_state(np.random.default_rng(0))
    x[7] = 0.05  # COM moving at 5 cm/s into the face
    fx = []
    for _ in range(300):
        x = pl.advance(x, np.zeros(7), np.zeros(6))
        assert pl.check(x) is None
        fx.append(float(pl.outputs(x)["fc_x_N"]))
    fx = np.array(fx)
    assert fx.min() < -1e3  # the face was hit
    assert np.all(np.isfinite(fx)) and np.abs(fx).max() < 5e5  # no numerical blow-up
    assert abs(pl.outputs(x)["twist"][0]) < 0.05  # rebounds slower than it came in


# -- experiments, shortened (paper directions) ------------------------------------------------


def test_seed002a_parallel_force_reduces_contact_forces():
    """Issue 15 item 002a on its CI length: the test rig sized for the paper's workspace,
    no motion scaling, contact force cut >= 2x in y and z (noise seed 0; measured 2.14 /
    2.14 at 21 s and at the default 41 s), and the link-stiffness sweep."""
    from optctl.experiments.seed002a_test_rig import EXPERIMENT, LINK_STIFFNESS_SWEEP_N_PER_M, default_rig
    from optctl.models.environment import load_environment_params
    from optctl.runner import Progress

    # the rig file through the public rig API: validates, checks ok without warnings, and
    # environment.toml [test_rig] is sized for it (7th actuator = a leg cylinder, mid-stroke)
    rig = default_rig()
    chk = rig.check()
    assert rig.n_legs == 6 and chk.ok and not chk.warnings, chk.text
    sec = load_environment_params()["test_rig"]
    assert sec["x7_mid_m"] == pytest.approx(0.5 * rig.stroke_m) and sec["workspace_scale"] == 1.0

    res = EXPERIMENT.run(EXPERIMENT.ci_duration_s, 0, Progress(False))
    assert res.extra["workspace_scale"] == 1.0  # the paper's motion, unscaled
    fit = res.extra["rig_fit"]
    assert min(fit["leg_margin_retracted_m"], fit["leg_margin_extended_m"], fit["seventh_margin_m"]) >= 0.04
    assert res.extra["link_length_m"] == pytest.approx(0.30 / (1.0 - np.cos(np.radians(35.0))), rel=1e-3)
    assert res.extra["tuning"]["source"] == "package"
    po, pf = res.run("position-only"), res.run("parallel-force")
    assert not po.diverged and not pf.diverged
    for r in (po, pf):
        assert r.metrics["max_swing_deg"] > 34.0  # the paper's 35 deg swing reached
        assert r.metrics["max_task_mm"] < 20.0  # P-loop lag at the paper's 0.08 m/s: ~12 mm (measured 11.7 / 13.0)
        assert r.metrics["sat_fraction"] == 0.0
    # paper: y 6.5 -> 2.5 kN, z 9.6 -> 5.0 kN; issue 15: a cut of at least 2x in y and z
    cut_y = po.metrics["peak_contact_y_kN"] / pf.metrics["peak_contact_y_kN"]
    cut_z = po.metrics["peak_contact_z_kN"] / pf.metrics["peak_contact_z_kN"]
    assert cut_y >= 2.0 and cut_z >= 2.0, (cut_y, cut_z)
    assert pf.metrics["contact_cut_y"] == pytest.approx(cut_y) and res.extra["contact_cut_z"] == pytest.approx(cut_z)
    # link-stiffness sweep: every stiffness run, none diverges, the force loop lowers both
    # peaks everywhere, and on the stiffest link the cut exceeds 2x by far (measured 5.4 / 5.7)
    rows = res.extra["link_stiffness_sweep"]
    assert [r["k_axial_N_per_m"] for r in rows] == list(LINK_STIFFNESS_SWEEP_N_PER_M)
    for r in rows:
        assert not r["diverged"]
        assert r["contact_cut_y"] > 1.0 and r["contact_cut_z"] > 1.0, r
    nominal = next(r for r in rows if r["k_axial_N_per_m"] == sec["k_axial_N_per_m"])
    assert nominal["contact_cut_y"] == pytest.approx(cut_y) and nominal["contact_cut_z"] == pytest.approx(cut_z)
    assert min(rows[-1]["contact_cut_y"], rows[-1]["contact_cut_z"]) > 4.0
    assert "link-stiffness sweep" in pf.message


def test_seed002c_docking_completes_under_force_limit_and_compliance_helps(tmp_path):
    from optctl.experiments.seed002c_docking import EXPERIMENT
    from optctl.runner import Progress

    res = EXPERIMENT.run(EXPERIMENT.ci_duration_s, 0, Progress(False))
    hi, po = res.run("hybrid-impedance"), res.run("position-only")
    assert not hi.diverged
    m = hi.metrics
    assert m["stages_completed"] == 7
    assert m["max_rel_err_approach_mm"] < 10.0  # paper: < 10 mm while approaching
    assert m["peak_contact_N"] < 1000.0  # paper: limit 1000 N (result < 300 N)
    assert m["peak_contact_N"] < po.metrics["peak_contact_N"]  # compliance lowers the contact force
    assert np.isfinite(m["time_to_lock_s"])
    # transitions logged in order (SAFETY may interleave)
    order = [d["to"] for d in res.extra["transitions_hybrid-impedance"] if d["to"] != "SAFETY"]
    assert order == ["RETRACT", "APPROACH", "CONTACT", "LOCKED", "RETURN", "FINAL", "DONE"]
    paths = EXPERIMENT.plot(res, tmp_path)
    assert len(paths) == 2 and all(p.stat().st_size > 10_000 for p in paths)
    # the paper's criteria (issue 15, 002c), CI length, noise seed 0. Measured: hybrid-impedance
    # 7 stages, 227 N, 4.99 mm (meets all); position-only 7 stages, 4.31 mm, 397 N: misses 300 N
    # by 97 N, peak at 14.53 s in LOCKED, first above 300 N at 11.85 s (CONTACT), 5.45 s above
    assert m["meets_stages"] and m["meets_contact_300N"] and m["meets_approach_10mm"] and m["meets_paper_criteria"]
    p = po.metrics
    assert p["meets_stages"] and p["meets_approach_10mm"]
    assert not p["meets_contact_300N"] and not p["meets_paper_criteria"]
    crit = res.extra["paper_criteria"]
    assert crit["hybrid-impedance"]["failed"] == [] and crit["position-only"]["failed"] == ["contact_300N"]
    c = crit["position-only"]["contact"]
    assert c["peak_N"] == pytest.approx(p["peak_contact_N"]) and c["margin_N"] == pytest.approx(300.0 - c["peak_N"])
    assert c["peak_stage"] == "LOCKED"  # the latched interface tracking the moving target
    assert c["first_above_stage"] in ("CONTACT", "LOCKED") and c["first_above_t_s"] <= c["peak_t_s"]
    assert c["time_above_s"] == pytest.approx(sum(i["duration_s"] for i in c["intervals_above"]))
    assert "contact" in po.message and "LOCKED" in po.message and "meets the paper's criteria" in hi.message


def test_seed002c_paper_criteria_locate_each_miss():
    """:func:`paper_criteria` on a made-up run: which criterion, when, in which stage, by how much."""
    from types import SimpleNamespace

    from optctl.experiments.seed002c_docking import criteria_note, paper_criteria
    from optctl.sequencer import Stage

    dt = 0.002
    t = np.arange(5000) * dt  # 10 s
    stage = np.full(t.size, int(Stage.INIT))
    for t0, st in ((1.0, Stage.RETRACT), (2.0, Stage.APPROACH), (4.0, Stage.CONTACT), (5.0, Stage.LOCKED),
                   (8.0, Stage.RETURN), (9.0, Stage.FINAL), (9.5, Stage.DONE)):
        stage[t >= t0] = int(st)
    z = np.zeros(t.size)
    fy, fz, ey, ez = z.copy(), z.copy(), z.copy(), z.copy()
    fy[(t >= 6.0) & (t < 6.5)] = 450.0  # 0.5 s above 300 N in LOCKED, 150 N over
    fz[(t >= 4.5) & (t < 4.6)] = -320.0  # first above at 4.5 s, CONTACT, in z
    ez[(t >= 3.0) & (t < 3.2)] = -0.012  # 12 mm while approaching
    ey[t < 2.0] = 0.05  # retracting far off: not the approach criterion
    diag = np.zeros((t.size, 2))
    diag[:, 0] = stage
    tr = SimpleNamespace(t_s=t, diag=diag, status=np.zeros(t.size), diverged=False, message="",
                         truth={"fc_x_N": z, "fc_y_N": fy, "fc_z_N": fz, "e_x_m": z, "e_y_m": ey, "e_z_m": ez})
    flags, d = paper_criteria(tr)
    assert flags == {"meets_stages": True, "meets_contact_300N": False, "meets_approach_10mm": False,
                     "meets_paper_criteria": False}
    c, a = d["contact"], d["approach"]
    assert c["peak_N"] == 450.0 and c["margin_N"] == -150.0 and c["peak_stage"] == "LOCKED" and c["peak_axis"] == "y"
    assert c["first_above_t_s"] == pytest.approx(4.5) and c["first_above_stage"] == "CONTACT"
    assert c["time_above_s"] == pytest.approx(0.6) and c["time_above_by_stage_s"]["LOCKED"] == pytest.approx(0.5)
    assert [(round(i["t_start_s"], 3), round(i["t_end_s"], 3)) for i in c["intervals_above"]] == [(4.5, 4.6), (6.0, 6.5)]
    assert a["max_mm"] == pytest.approx(12.0) and a["margin_mm"] == pytest.approx(-2.0) and a["max_axis"] == "z"
    assert a["max_t_s"] == pytest.approx(3.0) and a["time_above_s"] == pytest.approx(0.2)
    assert d["failed"] == ["contact_300N", "approach_10mm"]
    note = criteria_note(flags, d)
    assert "450 N > 300 N by 150 N" in note and "12.00 mm > 10 mm by 2.00 mm" in note
    # stopped before the end: the stage criterion names where it stuck
    stage2 = np.where(stage >= int(Stage.RETURN), int(Stage.LOCKED), stage)
    tr.diag = np.column_stack([stage2, np.zeros(t.size)])
    flags, d = paper_criteria(tr)
    assert not flags["meets_stages"] and d["stages"]["final_stage"] == "LOCKED"
    assert d["stages"]["final_stage_since_s"] == pytest.approx(5.0) and d["stages"]["completed"] < 7
    fy[:] = 0.0
    fz[:] = 0.0
    ez[:] = 0.0
    tr.diag = diag
    flags, d = paper_criteria(tr)
    assert flags["meets_paper_criteria"] and d["failed"] == []
