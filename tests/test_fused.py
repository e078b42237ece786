"""The fused compiled closed loop equals the Python loop sample for sample."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.laws.pid import joint_pid_law, pid_params
from optctl.sim import simulate
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant
from optctl.sim.reference import SineAxis, joint_reference, sine_pose_trajectory


@pytest.fixture(scope="module")
def setup():
    plant = HydraulicPlatformPlant(mismatch=True, mismatch_seed=1, load_cells=True)
    law = joint_pid_law(6, 0.002, ny=plant.ny)
    t = np.arange(700) * 0.002
    X, Xd, Xdd = sine_pose_trajectory(plant.design.X0, [SineAxis(2, 0.03, 1.0), SineAxis(3, 0.03, 0.7)], t, ramp_s=0.3)
    return plant, law, joint_reference(plant.design, X, Xd, Xdd)


@pytest.mark.parametrize("delay", [0, 1])
def test_fused_equals_python_loop(setup, delay):
    plant, law, ref = setup
    p = pid_params(6, 40.0, 30.0, 0.05, 2.0)
    a = simulate(plant, law, ref, seed=5, params=p, fused=False, delay_samples=delay)
    b = simulate(plant, law, ref, seed=5, params=p, fused=True, delay_samples=delay)
    assert a.n == b.n == len(ref)
    assert np.allclose(a.u, b.u, rtol=1e-9, atol=1e-12)
    assert np.allclose(a.y, b.y, rtol=1e-9, atol=1e-9)
    assert np.allclose(a.truth["q"], b.truth["q"], rtol=1e-9, atol=1e-12)
    assert np.array_equal(a.status, b.status)


def test_fused_divergence_same_sample(setup):
    plant, law, ref = setup
    p = pid_params(6, 50.0, 0.0, 0.0, Tt_s=1e3)
    ref2 = ref.copy()
    ref2[:, :6] += 0.4  # demand beyond the stroke: the legs run into their end stops
    a = simulate(plant, law, ref2, seed=2, params=p, fused=False)
    b = simulate(plant, law, ref2, seed=2, params=p, fused=True)
    assert a.diverged and b.diverged
    assert a.n == b.n and a.message == b.message


def test_no_compiler_falls_back_to_casadi_vm(setup, monkeypatch):
    """Without a C compiler everything still runs (CasADi VM), with a warning."""
    import optctl.codegen.build as build
    import optctl.sim.fused as fused
    import optctl.sim.hydraulic_platform as hp

    monkeypatch.setattr(build, "find_compiler", lambda: None)
    monkeypatch.setattr(fused, "_CHUNK_CACHE", {})
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        plant = hp.HydraulicPlatformPlant(mismatch=False)
    _, _, ref = setup
    law = joint_pid_law(6, 0.002, ny=plant.ny)
    p = pid_params(6, 40.0, 30.0, 0.05, 2.0)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        tr = simulate(plant, law, ref[:100], seed=1, params=p, fused=True)
    assert tr.n == 100 and np.all(np.isfinite(tr.u))


def test_generated_code_return_code_as_data():
    import casadi as ca

    from optctl.codegen.build import compile_function
    from optctl.exceptions import CodegenError

    # qrqp returns non-zero from generated code when the QP is infeasible
    x = ca.SX.sym("x", 2)
    qp = {"x": x, "f": ca.sumsqr(x), "g": ca.vertcat(x[0] + x[1], x[0] - x[1])}
    S = ca.qpsol("S", "qrqp", qp, {"error_on_fail": False, "print_iter": False, "print_header": False})
    b = ca.MX.sym("b")
    F = ca.Function("qp_rc", [b], [S(lbg=ca.vertcat(1, b), ubg=ca.vertcat(1, b), lbx=-1, ubx=1)["x"]])
    lax = compile_function(F, check_rc=False)
    assert np.allclose(lax(0.0).ravel(), [0.5, 0.5]) and lax.last_rc == 0
    lax(5.0)  # x0 - x1 = 5 with |x| <= 1: infeasible
    assert lax.last_rc != 0
    strict = compile_function(F)
    with pytest.raises(CodegenError, match="returned"):
        strict(5.0)
