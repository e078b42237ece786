"""Hardware imperfections of the hydraulic platform plant (issue 15, ``[imperfections]``).

Off (the section absent, ``enabled = false`` or ``imperfections=False``) the plant is
the ideal plant bit for bit; on with every level zero it gives the same trajectory;
each imperfection does what its model says; the fused compiled loop equals the
Python loop with everything on; the section is validated and part of the rig hash.
"""

from __future__ import annotations

import numpy as np
import pytest

import casadi as ca

from optctl.exceptions import ConfigError
from optctl.models import imperfections as im
from optctl.models.hydraulics import friction_force, load_cylinder
from optctl.rig import Rig
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

ZERO = dict(computation_delay_samples=0, dac_bits=0, null_bias_sd=0.0, null_drift_amplitude=0.0,
            valve_hysteresis=0.0, spool_overlap=0.0, flow_gain_asymmetry_sd=0.0, flow_gain_nonlinearity=0.0,
            friction_breakaway_ratio=1.0, line_V_m3=0.0, pump_flow_m3_s=0.0, pump_ripple_fraction=0.0,
            q_offset_sd_m=0.0, q_scale_sd=0.0, p_offset_sd_Pa=0.0, p_scale_sd=0.0, joint_position_sd_m=0.0)


def _rig(**levels):
    return Rig.builtin("zju6dof").with_(**{f"imperfections__{k}": v for k, v in levels.items()})


def _run(plant, U, x=None):
    x = plant.initial_state(np.random.default_rng(0)) if x is None else x
    Q = []
    for u in U:
        x = plant.advance(x, u, np.zeros(6))
        Q.append(plant.truth(x)["q"])
    return np.array(Q), x


U_SINE = 0.3 * np.sin(2 * np.pi * 2.0 * 0.002 * np.arange(60)[:, None] + np.arange(6))


@pytest.fixture(scope="module")
def ideal():
    # explicitly ideal: the built-in rig's own switch may be on
    return HydraulicPlatformPlant(mismatch=True, mismatch_seed=2, compiled=False, imperfections=False)


def test_off_is_the_ideal_plant_bit_for_bit(ideal):
    """``enabled = false`` with non-zero levels, and ``imperfections=False``, build the ideal plant."""
    off = HydraulicPlatformPlant(_rig(enabled=False, spool_overlap=0.05).platform(), mismatch=True,
                                 mismatch_seed=2, compiled=False)
    forced = HydraulicPlatformPlant(_rig(enabled=True).platform(), mismatch=True, mismatch_seed=2,
                                    compiled=False, imperfections=False)
    assert off.imperfections is None and forced.imperfections is None and off.nx == 13 + 4 * 6
    qa, xa = _run(ideal, U_SINE)
    qb, xb = _run(off, U_SINE)
    qc, xc = _run(forced, U_SINE)
    assert np.array_equal(qa, qb) and np.array_equal(xa, xb) and np.array_equal(xa, xc)
    assert "imperfections" not in ideal.mismatch_report


def test_on_with_zero_levels_is_the_ideal_trajectory(ideal):
    z = HydraulicPlatformPlant(_rig(enabled=True, **ZERO).platform(), mismatch=True, mismatch_seed=2, compiled=False)
    assert z.nx == 13 + 4 * 6 + 2 + 2 * 6
    qa, xa = _run(ideal, U_SINE)
    qz, xz = _run(z, U_SINE)
    assert np.allclose(qa, qz, rtol=0, atol=1e-12)
    assert np.allclose(xz[:37], xa, rtol=1e-12, atol=1e-6)
    assert xz[38] == pytest.approx(60 * 0.002)  # the time state
    assert xz[37] == z.cylinders[0].p_supply_Pa  # stiff supply


def test_computation_delay_shifts_the_response_by_one_sample():
    base = dict(ZERO)
    a = HydraulicPlatformPlant(_rig(enabled=True, **base).platform(), mismatch=False, compiled=False)
    b = HydraulicPlatformPlant(_rig(enabled=True, **{**base, "computation_delay_samples": 1}).platform(),
                               mismatch=False, compiled=False)
    U = np.zeros((12, 6))
    U[2:] = 0.3
    qa, _ = _run(a, np.vstack([np.zeros((1, 6)), U[:-1]]))  # the command one sample late
    qb, _ = _run(b, U)
    assert np.allclose(qb, qa, rtol=0, atol=1e-12)
    q_now, _ = _run(a, U)
    assert np.max(np.abs(q_now - qb)) > 1e-5


def test_command_path_dac_and_play_operator():
    u = ca.DM([0.123456789, 1.7, -3.0])
    d = np.asarray(im.dac(u, 1.0, 16, 1.0)).ravel()
    q = 2.0 / 2**16
    assert d[0] == pytest.approx(round(0.123456789 / q) * q, abs=1e-15) and d[1] == 1.0 and d[2] == -1.0
    assert np.asarray(im.dac(u, 1.0, 0, 0.8)).ravel().tolist() == pytest.approx([0.123456789, 0.8, -0.8])
    # play of width 0.1: rising to 0.5 the output trails by 0.05, a reversal by < 0.1 leaves it still
    y = 0.0
    for v in (0.2, 0.5):
        y = float(im.play_operator(y, v, 0.1))
    assert y == pytest.approx(0.45)
    assert float(im.play_operator(y, 0.42, 0.1)) == pytest.approx(0.45)
    assert float(im.play_operator(y, 0.30, 0.1)) == pytest.approx(0.35)


def test_flow_opening_dead_band_asymmetry_nonlinearity():
    f = ca.Function("f", [x := ca.SX.sym("x")], [im.shaped_opening(x, 0.02, 0.05, 0.1)])
    assert float(f(0.015)) == 0.0 and float(f(-0.02)) == 0.0  # inside the lap: no flow
    assert float(f(1.0)) == pytest.approx(1.05) and float(f(-1.0)) == pytest.approx(-0.95)  # full opening kept
    lin = ca.Function("g", [x], [im.shaped_opening(x, 0.0, 0.0, 0.1)])
    assert float(lin(0.1)) == pytest.approx(0.1 * (1 - 0.1 * 0.9))  # 10 % lower gain near null


def test_stribeck_breakaway_above_coulomb():
    c = load_cylinder("zju6dof")
    v = np.array([1e-3, 0.004, 0.01, 0.2])
    F = im.stribeck_friction(v, c.F_coulomb_N, c.b_viscous_Ns_per_m, c.v_coulomb_m_s, 1.5, 0.01)
    F1 = im.stribeck_friction(v, c.F_coulomb_N, c.b_viscous_Ns_per_m, c.v_coulomb_m_s, 1.0, 0.01)
    assert np.allclose(F1, friction_force(v, c), rtol=1e-12)
    assert F[1] > 1.3 * F1[1]  # near breakaway: up to 1.5 x Coulomb
    assert F[3] == pytest.approx(F1[3], rel=1e-6)  # well above the Stribeck velocity: Coulomb + viscous


def test_supply_droops_under_flow_and_recovers():
    lv = {**ZERO, "pump_flow_m3_s": 1.0e-3, "accumulator_gas_V_m3": 1.0e-3}
    p = HydraulicPlatformPlant(_rig(enabled=True, **lv).platform(), mismatch=False, compiled=False)
    x = p.initial_state(np.random.default_rng(0))
    ps0 = p.truth(x)["p_s"][0]
    for _ in range(25):  # 50 ms fully open: 6 legs draw far more than the 60 L/min pump
        x = p.advance(x, np.full(6, 1.0), np.zeros(6))
    ps_low = p.truth(x)["p_s"][0]
    for _ in range(300):
        x = p.advance(x, np.zeros(6), np.zeros(6))
    ps_back = p.truth(x)["p_s"][0]
    assert ps0 == p.cylinders[0].p_supply_Pa
    assert ps_low < ps0 - 2e6
    assert ps_back > ps_low + 1e6 and ps_back <= ps0 + 1.0


def test_null_bias_drift_is_seeded_and_moves():
    lv = {**ZERO, "null_bias_sd": 0.01, "null_drift_amplitude": 0.005, "null_drift_period_min_s": 0.5}
    r = _rig(enabled=True, **lv).platform()
    a = HydraulicPlatformPlant(r, mismatch=True, mismatch_seed=3, compiled=False)
    b = HydraulicPlatformPlant(r, mismatch=True, mismatch_seed=3, compiled=False)
    c = HydraulicPlatformPlant(r, mismatch=True, mismatch_seed=4, compiled=False)
    ra, rb, rc = (p.mismatch_report["imperfections"] for p in (a, b, c))
    assert ra["null_bias"] == rb["null_bias"] and ra["null_bias"] != rc["null_bias"]
    # the mismatch draws themselves are unchanged by the imperfections stream
    ideal = HydraulicPlatformPlant(mismatch=True, mismatch_seed=3, compiled=False)
    assert a.mismatch_report["kq_rel"] == ideal.mismatch_report["kq_rel"]
    # open loop, valves commanded to null: the biased, drifting spools move the legs
    q, _ = _run(a, np.zeros((40, 6)))
    assert np.max(np.abs(q[-1] - q[0])) > 1e-4


def test_joint_position_error_moves_the_true_geometry_only():
    """Kinematic calibration error: the true joint centres are off the design file by a
    seeded draw of the stated size; the design (the controllers' model) is untouched, and
    the same leg lengths put the true platform somewhere else than the design kinematics say."""
    sd = 3.0e-4
    r = _rig(enabled=True, **{**ZERO, "joint_position_sd_m": sd}).platform()
    a = HydraulicPlatformPlant(r, mismatch=True, mismatch_seed=3, compiled=False)
    b = HydraulicPlatformPlant(r, mismatch=True, mismatch_seed=3, compiled=False)
    c = HydraulicPlatformPlant(r, mismatch=True, mismatch_seed=4, compiled=False)
    da = a.true_platform.params.a - a.design.params.a
    db = a.true_platform.params.b - a.design.params.b
    off = np.concatenate([da.ravel(), db.ravel()])
    assert 0.6 * sd < np.std(off) < 1.4 * sd and np.max(np.abs(off)) < 5 * sd
    assert np.array_equal(a.true_platform.params.a, b.true_platform.params.a)
    assert not np.allclose(a.true_platform.params.a, c.true_platform.params.a)
    rep = a.mismatch_report["imperfections"]
    assert np.allclose(rep["base_joint_offsets_m"], da) and np.allclose(rep["platform_joint_offsets_m"], db)
    # the design file is what load_platform gives: the controllers keep the nominal geometry
    assert np.array_equal(a.design.params.a, Rig.builtin("zju6dof").platform().params.a)
    # a pose off neutral: design and true kinematics disagree on the leg lengths by ~ the offsets
    X = a.design.X0 + np.array([0.03, -0.02, 0.04, 0.02, -0.01, 0.03])
    dq = a.true_platform.lengths(X) - a.design.lengths(X)
    assert 0.3 * sd < np.sqrt(np.mean(dq**2)) < 4 * sd
    # zero level: the ideal geometry exactly
    z = HydraulicPlatformPlant(_rig(enabled=True, **ZERO).platform(), mismatch=True, mismatch_seed=3, compiled=False)
    assert np.array_equal(z.true_platform.params.a, z.design.params.a) and "base_joint_offsets_m" not in \
        z.mismatch_report["imperfections"]


def test_fused_loop_equals_python_loop_with_imperfections_on():
    from optctl.laws.pid import joint_pid_law, pid_params
    from optctl.sim import simulate
    from optctl.sim.reference import SineAxis, joint_reference, sine_pose_trajectory

    rig = _rig(enabled=True, pump_flow_m3_s=1.0e-3, pump_ripple_fraction=0.01, q_offset_sd_m=5e-5,
               q_scale_sd=1e-4, p_offset_sd_Pa=6e4, p_scale_sd=2.5e-3, line_V_m3=1.4e-4)
    plant = HydraulicPlatformPlant(rig.platform(), mismatch=True, mismatch_seed=1, compiled=False)
    g = plant.mismatch_report["imperfections"]
    assert np.std(g["sensor_offset"]) > 0 and np.std(g["sensor_gain"]) > 0
    law = joint_pid_law(6, 0.002, ny=plant.ny)
    t = np.arange(300) * 0.002
    X, Xd, Xdd = sine_pose_trajectory(plant.design.X0, [SineAxis(2, 0.03, 1.0)], t, ramp_s=0.2)
    ref = joint_reference(plant.design, X, Xd, Xdd)
    p = pid_params(6, 20.0, 30.0, 0.02, 2.0)
    a = simulate(plant, law, ref, seed=5, params=p, fused=False)
    b = simulate(plant, law, ref, seed=5, params=p, fused=True)
    assert np.allclose(a.u, b.u, rtol=1e-9, atol=1e-12)
    assert np.allclose(a.y, b.y, rtol=1e-9, atol=1e-9)
    assert np.allclose(a.truth["q"], b.truth["q"], rtol=1e-9, atol=1e-12)
    # the controller sees calibrated-wrong sensors: measured lengths differ from the truth by the offsets
    assert np.max(np.abs(a.y[-1, :6] - a.truth["q"][-1])) > 2e-5


def test_schema_validated_and_in_the_rig_hash():
    with pytest.raises(ConfigError, match=r"\[imperfections\] dead_band: unknown key"):
        Rig.builtin("zju6dof").with_(imperfections__dead_band=0.1)
    with pytest.raises(ConfigError, match=r"computation_delay_samples"):
        Rig.builtin("zju6dof").with_(imperfections__computation_delay_samples=2)
    with pytest.raises(ConfigError, match=r"spool_overlap"):
        Rig.builtin("zju6dof").with_(imperfections__spool_overlap=-0.01)
    r0 = Rig.builtin("zju6dof")
    assert r0.with_(imperfections__spool_overlap=0.02).content_hash != r0.content_hash
    with pytest.raises(ConfigError, match="imperfections must be"):
        HydraulicPlatformPlant(mismatch=False, compiled=False, imperfections="yes")


def test_plant_fault_inputs_work_on_an_imperfect_plant():
    """optctl.sim.faults builds its period map with the plant's imperfections: the healthy
    fault vector reproduces the plant's own step, a supply loss changes it."""
    from optctl.sim.hydraulic_platform import build_plant_functions

    p = HydraulicPlatformPlant(_rig(enabled=True, pump_flow_m3_s=1.0e-3, computation_delay_samples=0).platform(),
                               mismatch=True,
                               mismatch_seed=1, compiled=False)
    step_f, _ = build_plant_functions(p.true_platform, p.cylinders, p.u_bias, p.dt_s, p.n_sub, name="hpp_fault",
                                      fault_inputs=True, imperfections=p.imperfections)
    x = p.initial_state(np.random.default_rng(0))
    u = np.full(6, 0.2)
    healthy = np.r_[1.0, np.ones(6), np.zeros(6)]
    a = np.asarray(step_f(x, u, np.zeros(6), healthy)).ravel()
    assert np.allclose(a, p.advance(x, u, np.zeros(6)), rtol=1e-12, atol=1e-9)
    b = np.asarray(step_f(x, u, np.zeros(6), np.r_[0.5, np.ones(6), np.zeros(6)])).ravel()
    assert not np.allclose(a[13:19], b[13:19])
