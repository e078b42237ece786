"""The cascade + QP allocation controller as one CasadiLaw (optctl.laws.cascade_qp_law).

Seeded closed loops on the seed-002(b) experiment's plant (mismatch seed 0, noise seed 0,
0.4 s at 500 Hz): the CasadiLaw against :class:`CascadeQPController` (DAQP from Python),
the CasADi VM against the generated C (compiled step and the full package), bad input.
"""

from __future__ import annotations

import subprocess
import sys
from functools import lru_cache

import numpy as np
import pytest

from optctl.experiments._seed002b_common import DT, FAIL_LEG, make_plant, reference
from optctl.experiments._codegen_targets import cascade_qp_trajectory
from optctl.laws.cascade_qp_law import cascade_qp_law_from_controller
from optctl.laws.shaking_table import CascadeQPController
from optctl.protocol import Status
from optctl.sim.loop import simulate

N_LEG, M_RED = 8, 2
FD = slice(6, 6 + N_LEG)  # f_d [N] in the diagnostics
#: measured on these trajectories: |f_d law - f_d DAQP| <= 5e-10 N (forces up to the
#: 36 kN bounds), |u law - u controller| <= 3e-14 (valve command, |u| <= 0.6)
TOL_F_N, TOL_U = 1e-6, 1e-9


@lru_cache(maxsize=1)
def _setup():
    plant = make_plant()
    ctrl = CascadeQPController(plant.design, DT)
    law = cascade_qp_law_from_controller(ctrl)
    return plant, ctrl, law


def _ctrl_trajectory(exercise: bool, pulse: bool = False):
    _, ctrl, _ = _setup()
    return cascade_qp_trajectory(ctrl, 0.4, 0, exercise=exercise, pulse=pulse)


def test_same_layout_and_defaults():
    _, ctrl, law = _setup()
    assert (law.nx, law.ny, law.nr, law.nu, law.np_) == (ctrl.nx, ctrl.ny, ctrl.nr, ctrl.nu, ctrl.np_)
    assert np.array_equal(law.default_params(), ctrl.default_params())
    assert law.diag_names == ctrl.diag_names
    y0 = _ctrl_trajectory(False)[0][0]
    assert np.array_equal(law.initial_state(y0), ctrl.initial_state(y0))


def test_free_running_replay_matches_controller_on_experiment_loop():
    """The experiment's own reference (F_rd = 0, healthy): both laws along the same
    recorded inputs, each from its own state — commands, forces and states agree."""
    _, ctrl, law = _setup()
    Y, R = _ctrl_trajectory(False)
    p = ctrl.default_params()
    xc, xl = ctrl.initial_state(Y[0]), law.initial_state(Y[0])
    du = df = 0.0
    for k in range(len(Y)):
        uc, xc, ic = ctrl.step(xc, Y[k], R[k], p)
        ul, xl, il = law.step(xl, Y[k], R[k], p)
        assert ic.status == il.status == Status.OK, k
        du = max(du, float(np.abs(uc - ul).max()))
        df = max(df, float(np.abs(ic.diag[FD] - il.diag[FD]).max()))
        assert np.allclose(il.diag[:-2], ic.diag[:-2], rtol=1e-9, atol=1e-6), k  # F, f_d, F_r, qp_status
    assert du <= TOL_U and df <= TOL_F_N, (du, df)
    scale = np.maximum(np.abs(xc), 1.0)
    assert np.all(np.abs(xc - xl) <= 1e-9 * scale)
    assert np.abs(Y[:, :N_LEG]).max() > 0  # a real trajectory


def test_per_step_match_with_active_bounds_and_failure():
    """Exercised loop (F_rd = (100, 100) kN drives legs onto their bounds; leg 5 fails):
    each step from the controller's own state, the same QP solution as DAQP's."""
    _, ctrl, law = _setup()
    Y, R = _ctrl_trajectory(True)
    p = ctrl.default_params()
    f_max = ctrl.allocator.f_max_N
    x = ctrl.initial_state(Y[0])
    n_active = n_failed = 0
    du = df = 0.0
    for k in range(len(Y)):
        uc, xn, ic = ctrl.step(x, Y[k], R[k], p)
        ul, xl, il = law.step(x, Y[k], R[k], p)
        assert ic.status == il.status, k
        assert ic.status in (Status.OK, Status.SATURATED), k
        du = max(du, float(np.abs(uc - ul).max()))
        df = max(df, float(np.abs(ic.diag[FD] - il.diag[FD]).max()))
        assert np.allclose(xl, xn, rtol=1e-9, atol=1e-6), k
        n_active += int(np.sum(np.abs(np.abs(ic.diag[FD]) - f_max) < 1e-6))
        if R[k, 18 + M_RED + FAIL_LEG] < 0.5:
            n_failed += 1
            assert abs(il.diag[FD][FAIL_LEG]) <= 1e-6  # reallocated: failed leg carries no force
        x = xn
    assert n_active > 30 and n_failed > 20, (n_active, n_failed)  # the QP's bounds really bind
    assert du <= TOL_U and df <= TOL_F_N, (du, df)


def test_unreachable_demand_is_a_different_fallback_by_design():
    """On an unreachable wrench both report FALLBACK, but they solve different fallback
    problems: QPAllocator the saturated least squares (box_qp), the closed form the
    direction-preserving J^T f = alpha F. Checked: same steps flagged, the law's force
    is within the bounds and exactly along F, DAQP's is not."""
    _, ctrl, law = _setup()
    Y, R = _ctrl_trajectory(True, pulse=True)
    p = ctrl.default_params()
    lo, hi = ctrl.allocator.f_min_N, ctrl.allocator.f_max_N
    x = ctrl.initial_state(Y[0])
    n_fb = 0
    for k in range(len(Y)):
        _, xn, ic = ctrl.step(x, Y[k], R[k], p)
        _, _, il = law.step(x, Y[k], R[k], p)
        assert ic.status == il.status, k
        if il.status == Status.FALLBACK:
            n_fb += 1
            F, J = (np.asarray(v) for v in ctrl._outer_f(x[:18 + N_LEG * M_RED], Y[k], R[k, :18], p)[:2])
            F = F.reshape(-1)
            h = R[k, 18 + M_RED:] > 0.5
            f_l, f_c = il.diag[FD], ic.diag[FD]
            assert np.all(f_l >= np.where(h, lo, 0) - 1e-6) and np.all(f_l <= np.where(h, hi, 0) + 1e-6)
            w_l, w_c = J.T @ f_l, J.T @ f_c
            alpha = float(F @ w_l / (F @ F))
            assert 0.0 < alpha < 1.0
            assert np.abs(w_l - alpha * F).max() <= 1e-6 * np.abs(F).max()
            resid_c = np.abs(w_c - (F @ w_c / (F @ F)) * F).max() / np.abs(F).max()
            assert resid_c > 1e-4  # box_qp trades direction for magnitude: another problem
        x = xn
    assert n_fb >= 2, n_fb


def test_compiled_c_equals_casadi_vm():
    _, _, law = _setup()
    Y, R = cascade_qp_trajectory(law, 0.4, 0, exercise=True, pulse=True)
    lc = law.compiled()
    p = law.default_params()
    x1 = law.initial_state(Y[0])
    x2 = x1.copy()
    statuses = set()
    for k in range(len(Y)):
        u1, x1, i1 = law.step(x1, Y[k], R[k], p)
        u2, x2, i2 = lc.step(x2, Y[k], R[k], p)
        assert i1.status == i2.status, k
        statuses.add(i1.status)
        assert np.all(np.abs(u1 - u2) <= 1e-9 * max(1.0, float(np.abs(u1).max()))), k
        assert np.all(np.abs(x1 - x2) <= 1e-9 * np.maximum(np.abs(x1), 1.0)), k
        assert np.allclose(i1.diag, i2.diag, rtol=1e-9, atol=1e-9), k
    assert Status.FALLBACK in statuses  # the fallback branch ran in both


def test_nonfinite_input_holds_command():
    _, _, law = _setup()
    Y, R = cascade_qp_trajectory(law, 0.1, 0, exercise=False)
    x = law.initial_state(Y[0])
    for k in range(len(Y) - 1):
        u_last, x, _ = law.step(x, Y[k], R[k])
    for bad_y, bad_r in ((np.nan, None), (None, np.inf)):
        y, r = Y[-1].copy(), R[-1].copy()
        if bad_y is not None:
            y[3] = bad_y
        else:
            r[2] = bad_r
        u, xn, info = law.step(x, y, r)
        assert info.status == Status.E_NONFINITE  # the C wrapper's policy: last valid command held
        assert np.array_equal(u, u_last) and np.array_equal(xn, x) and np.all(info.diag == 0.0)


def test_package_builds_and_replays(tmp_path):
    """``optctl codegen cascade_qp8 --out DIR && make -C DIR test`` (the C replay of the
    exercised trajectory: bounds, failure, fallback), then the package through ctypes:
    a NaN measurement gives the held (last valid) command and E_NONFINITE."""
    out = tmp_path / "cqp8"
    cli = [sys.executable, "-m", "optctl.cli", "codegen", "cascade_qp8", "--out", str(out)]
    # cwd outside the checkout: ``python -m`` puts the cwd first on sys.path, and the source
    # tree's optctl/ lacks the package-dir mapped optctl.models / optctl.estimators
    r = subprocess.run(cli, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    mk = subprocess.run(["make", "-C", str(out), "test"], capture_output=True, text=True, timeout=300)
    assert mk.returncode == 0 and "PASS" in mk.stdout, mk.stdout + mk.stderr
    from optctl.codegen.sil import CController
    from optctl.codegen.targets import targets

    law = targets()["cascade_qp8"].factory()
    c = CController(out, law)
    Y, R = cascade_qp_trajectory(law, 0.1, 0, exercise=False)
    s = c.initial_state(Y[0])
    x = law.initial_state(Y[0])
    for k in range(len(Y)):
        u, s, info = c.step(s, Y[k], R[k])
        up, x, ip = law.step(x, Y[k], R[k])
        assert info.status == ip.status
        assert np.all(np.abs(u - up) <= 1e-9 * max(1.0, float(np.abs(up).max())))
    assert np.abs(u).max() > 0
    y = Y[-1].copy()
    y[0] = np.nan
    u_h, s_h, info = c.step(s, y, R[-1])
    assert info.status == Status.E_NONFINITE
    assert np.all(np.isfinite(u_h)) and np.array_equal(u_h, u)
    assert np.array_equal(c.law_state(s_h), c.law_state(s))


def test_experiment_sil_closes_the_loop_with_the_generated_c(monkeypatch):
    """``seed002b-shaking-table`` under ``--backend c``: ``cascade-qp`` becomes the
    CasadiLaw form and ``simulate`` swaps in its C package; the closed loop (experiment
    plant and reference, 0.4 s, noise seed 0, tuned-like gains) matches the Python
    controller's. Under the default backend the experiment keeps the Python controller."""
    import optctl.codegen.sil as sil
    from optctl.experiments._seed002b_common import cascade_params
    from optctl.experiments.seed002b_shaking_table import ShakingTable
    from optctl.protocol import CasadiLaw
    from optctl.sim.loop import CONTROLLER_BACKEND

    plant, ctrl, _ = _setup()
    exp = ShakingTable()
    assert exp.cascade_qp_form == "auto" and exp._cascade_qp_law(plant.design) is None
    _, _, r = reference(plant, 0.4)
    p = cascade_params(ctrl, {"kp_per_s2": 8960.0, "kd_per_s": 112.0, "ki_per_s3": 62.5, "ki_force_per_s": 336.0})
    made = []
    real = sil.sil_controller

    def spy(law_, *a, **kw):
        made.append(real(law_, *a, **kw))
        return made[-1]

    monkeypatch.setattr(sil, "sil_controller", spy)
    tok = CONTROLLER_BACKEND.set("c")
    try:
        law = exp._cascade_qp_law(plant.design)
        assert isinstance(law, CasadiLaw)
        tr_c = simulate(plant, law, r, seed=0, params=p, fused=False)
    finally:
        CONTROLLER_BACKEND.reset(tok)
    tr_py = simulate(plant, ctrl, r, seed=0, params=p, fused=False)
    assert not tr_c.diverged and tr_c.n == tr_py.n == len(r)
    assert np.array_equal(tr_c.status, tr_py.status)
    assert np.abs(tr_c.u - tr_py.u).max() <= TOL_U
    assert np.abs(tr_c.truth["X"] - tr_py.truth["X"]).max() <= 1e-9
    assert len(made) == 1 and isinstance(made[0], sil.CController)  # the generated C closed the loop
    assert made[0].prefix == "cascade_qp8"


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
