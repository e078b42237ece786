"""The dense condensed QP (optctl.codegen.mpc_dense) on the MPCs still served by OSQP
(issue #17 item 1): ``ofmpc20_leg`` (offset-free, internal estimator), ``ccmpc20``
(cross-coupled, 6 legs, one coupled block) and ``mpc_alloc8`` (allocation-aware, 8
actuators, N = 15), each built from the same MPC object as its OSQP target
(optctl.bench.mpc_dense_vs_osqp).

Python forms only (the generated C solver through ctypes; pre/post in the CasADi VM): the
dense solution equals DAQP's on the same sparse QPs, the two agree on which QPs are
infeasible, and the dense command stays within OSQP's tolerance of the OSQP law's along the
target's replay run. Packages and timing: ``python -m optctl.bench.mpc_dense_vs_osqp``.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from optctl.bench import mpc_dense_vs_osqp as dvo
from optctl.codegen.mpc_dense import DenseMPCLaw

pytest.importorskip("qpsolvers")
pytest.importorskip("daqp")
needs_cc = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler")


def test_design_is_the_targets_mpc():
    """The bench's MPC objects give the registered OSQP targets' QPs (same P, A, pre)."""
    from optctl.codegen.targets import targets

    reg = targets()
    for which, target in (("ofmpc20_leg", "ofmpc20_leg_osqp"), ("mpc_alloc8", "mpc_alloc8_osqp")):
        _, osqp, _, _ = dvo.laws(which)  # ccmpc20: test_ccmpc20_target_is_the_dense_law_and_osqp_kept
        tgt = reg[target][1]()
        assert (osqp.P != tgt.P).nnz == 0 and (osqp.A != tgt.A).nnz == 0
        np.testing.assert_array_equal(osqp.setup_qp[0], tgt.setup_qp[0])


@needs_cc
@pytest.mark.parametrize("which,blocks", [("ofmpc20_leg", 1), ("ccmpc20", 1), ("mpc_alloc8", 2)])
def test_dense_equals_exact_qp_on_the_stress_run(which, blocks):
    """Along the saturating stress run (closed by the dense law) every 4th QP: dense z equals
    DAQP's; dense reports infeasible exactly where DAQP finds no solution; constraints active."""
    dense, _, mdl, tkw = dvo.laws(which)
    assert isinstance(dense, DenseMPCLaw) and len(dense.cq.blocks) == blocks
    Y, R = dvo.inputs(which, dense, mdl, tkw, "stress", steps=120)
    s = dense.initial_state(Y[0])
    n_checked = n_active = 0
    for k in range(len(Y)):
        if k % 4 == 0:
            q, l, u, _, y0 = (np.asarray(v, float).ravel() for v in dense.pre(s, Y[k], R[k], dense._p0))
            z, y, code, _ = dense.solve_qp(q, l, u, y0)
            ze = dvo._exact(dense.P, q, dense.A, l, u)
            assert (code == 0) == (ze is not None), (k, code)
            if code == 0:
                np.testing.assert_allclose(z, ze, rtol=0, atol=1e-7 * max(1.0, np.abs(ze).max()))
                n_checked += 1
                n_active += int(np.count_nonzero(y))
        _, s, _ = dense.step(s, Y[k], R[k])
    assert n_checked >= 15 and n_active > 0


@needs_cc
@pytest.mark.parametrize("which,tol_rel", [("ofmpc20_leg", 1e-3), ("ccmpc20", 5e-3), ("mpc_alloc8", 0.1)])
def test_dense_vs_osqp_along_the_replay_run(which, tol_rel):
    """Commands of the dense and OSQP laws on the OSQP target's replay inputs, relative to
    the largest |u|: OSQP's tolerance (measured 4.8e-7, 1.5e-3; mpc_alloc8 3.3e-2, OSQP's
    inexact ADMM iterate on its 120-input coupled QP, while dense vs DAQP is 3e-10); dense
    never falls back there."""
    acc = dvo.accuracy(which, steps=60, exact_every=3)
    assert acc["dense_vs_exact_max_rel"] <= 1e-8
    assert acc["dense_failed_exact_solved"] == 0 and acc["dense_solved_exact_failed"] == 0
    assert acc["dense_vs_osqp_max_rel"] <= tol_rel, acc
    assert set(acc["dense_status"]) == {0}, acc["dense_status"]


def test_stress_inputs_of_the_internal_estimator_law_are_states_only():
    """The offset-free law measures x only: its stress inputs drop the load columns."""
    dense, _, mdl, tkw = dvo.laws("ofmpc20_leg")
    Y, R = dvo.inputs("ofmpc20_leg", dense, mdl, tkw, "stress", steps=20)
    assert Y.shape == (20, 3) and R.shape == (20, dense.nr)
    assert np.max(np.abs(R)) == pytest.approx(0.9 * dvo.STRESS_STROKE["ofmpc20_leg"])


def test_ccmpc20_target_is_the_dense_law_and_osqp_kept():
    """By the measurement (docs/codegen.md) ccmpc20 is now the dense law (cap = budget =
    CC_CAP), the OSQP law kept as ccmpc20_osqp; both of the same QP, and the dense target's
    command equals the bench's dense law's on a replay step."""
    from optctl.codegen.mpc_law import CC_CAP, OSQPMPCLaw
    from optctl.codegen.targets import targets

    reg = targets()
    dense, osqp = reg["ccmpc20"][1](), reg["ccmpc20_osqp"][1]()
    assert isinstance(dense, DenseMPCLaw) and isinstance(osqp, OSQPMPCLaw)
    assert dense.cap == dense.budget == CC_CAP >= dvo.CAPS["ccmpc20"]
    assert (dense.P != osqp.P).nnz == 0 and (dense.A != osqp.A).nnz == 0
    ref, _, _, _ = dvo.laws("ccmpc20")
    _same_commands_on_replay("ccmpc20", dense, ref)


def test_mpc_alloc8_target_is_the_dense_law_and_osqp_kept():
    from optctl.codegen.mpc_law import ALLOC_CAP, OSQPMPCLaw
    from optctl.codegen.targets import targets

    reg = targets()
    dense, osqp = reg["mpc_alloc8"][1](), reg["mpc_alloc8_osqp"][1]()
    assert isinstance(dense, DenseMPCLaw) and isinstance(osqp, OSQPMPCLaw)
    assert dense.cap == ALLOC_CAP == dvo.CAPS["mpc_alloc8"] and dense.budget == 2 * ALLOC_CAP
    assert (dense.P != osqp.P).nnz == 0 and (dense.A != osqp.A).nnz == 0


def test_ofmpc20_leg_target_is_the_dense_law_and_osqp_kept():
    """By the measurement (docs/codegen.md: exact, 11-53x faster) ofmpc20_leg is the dense
    law, the OSQP law kept as ofmpc20_leg_osqp; both of the same QP, and the dense target's
    commands equal the bench's dense law's on replay steps."""
    from optctl.codegen.mpc_law import OSQPMPCLaw
    from optctl.codegen.targets import targets

    reg = targets()
    dense, osqp = reg["ofmpc20_leg"][1](), reg["ofmpc20_leg_osqp"][1]()
    assert isinstance(dense, DenseMPCLaw) and isinstance(osqp, OSQPMPCLaw)
    assert (dense.P != osqp.P).nnz == 0 and (dense.A != osqp.A).nnz == 0
    ref, _, _, _ = dvo.laws("ofmpc20_leg")
    _same_commands_on_replay("ofmpc20_leg", dense, ref)


def _same_commands_on_replay(name, dense, ref, steps=5):
    """The target's dense law and the bench's give the same commands on replay steps."""
    from optctl.codegen.targets import trajectory_for

    Y, R = trajectory_for(name)(dense)
    s = dense.initial_state(Y[0])
    for k in range(steps):
        u, s_next, _ = dense.step(s, Y[k], R[k])
        np.testing.assert_allclose(u, ref.step(s, Y[k], R[k])[0], rtol=0, atol=1e-6)
        s = s_next
