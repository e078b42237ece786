"""Per-step iteration budget of the dense MPC QP over its decoupled blocks (issue #17).

A block may run ``min(cap, budget - iterations already used by the step)``; a block cut
short by the budget ends the step in the fallback (status FALLBACK, ``diag[2] = 3``,
``diag[0] <= budget``, a finite command within the force bound); the package replays
such steps equal to the Python form; the six-leg target (``mpc20``, DEFAULT_BUDGET) has no
cap or budget hit on its stress run. Seeds: the stress run's load (seeds 0 and 1). No
timing here (``optctl bench mpc --stress``).
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from optctl.codegen.mpc_dense import DEFAULT_BUDGET, DEFAULT_CAP, dense_mpc_law, stress_closed_loop
from optctl.codegen.mpc_osqp import platform_mpc
from optctl.exceptions import ConfigError
from optctl.protocol import Status

F_MAX = 2e4  # [N] force bound of platform_mpc
needs_cc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def test_budget_is_clipped_to_the_blocks_caps_and_validated():
    mpc, _ = platform_mpc(N=20, n=1)
    assert dense_mpc_law(mpc, name="b_leg").budget == DEFAULT_CAP  # one block: the budget never binds
    mpc2, _ = platform_mpc(N=20, n=2)
    assert dense_mpc_law(mpc2, name="b_two", budget=None).budget == 2 * DEFAULT_CAP
    assert dense_mpc_law(mpc2, name="b_two", budget=90).budget == 90
    with pytest.raises(ConfigError):
        dense_mpc_law(mpc2, name="b_two", budget=0)


@needs_cc
def test_six_leg_stress_run_stays_inside_the_budget():
    """The stress run's worst step needs 358 (seed 0) / 364 (seed 1) iterations over the six
    blocks (measured); the default budget leaves it without a cap or budget hit."""
    mpc, mdl = platform_mpc(N=20, n=6)
    law = dense_mpc_law(mpc, name="mpc20_budget_t")
    assert law.budget == min(DEFAULT_BUDGET, 6 * DEFAULT_CAP)
    worst = 0.0
    for seed in (0, 1):
        Y, R = stress_closed_loop(law, mdl, stroke_m=0.22, seed=seed)
        s = law.initial_state(Y[0])
        for k in range(len(Y)):
            u, s, info = law.step(s, Y[k], R[k])
            assert info.diag[2] not in (2.0, 3.0), (seed, k, info.diag)
            assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= F_MAX * (1 + 1e-12))
            worst = max(worst, float(info.diag[0]))
    assert 300 <= worst < law.budget, worst  # the square-wave edges do need most of it


def _two_leg_budget_run(budget: int, steps: int):
    """The budgeted two-leg law, the unbudgeted one and the latter's stress run."""
    mpc, mdl = platform_mpc(N=20, n=2)
    law = dense_mpc_law(mpc, name=f"mpc20_two_b{budget}", budget=budget)
    full = dense_mpc_law(mpc, name="mpc20_two_full", budget=None)
    Y, R = stress_closed_loop(full, mdl, stroke_m=0.22, steps=steps)
    return law, full, Y, R


@needs_cc
def test_budget_hit_falls_back_with_a_valid_command():
    """Along the unbudgeted law's closed loop, from its states: budget 40 over two blocks
    falls back exactly where the unbudgeted solve needs more than 40 iterations, and gives
    the same command elsewhere."""
    law, full, Y, R = _two_leg_budget_run(40, 130)
    s = full.initial_state(Y[0])
    hits = same = 0
    for k in range(len(Y)):
        uf, s_next, inf_f = full.step(s, Y[k], R[k])
        u, _, info = law.step(s, Y[k], R[k])
        assert info.diag[0] <= 40 and np.all(np.isfinite(u)) and np.all(np.abs(u) <= F_MAX * (1 + 1e-12))
        if info.diag[2] == 3.0:
            hits += 1
            assert info.status == Status.FALLBACK
            assert inf_f.diag[0] > 40  # the unbudgeted solve needed more than the budget
        else:
            assert inf_f.diag[0] <= 40 or inf_f.diag[2] == -1.0, (k, inf_f.diag)
            assert info.status == inf_f.status and np.allclose(u, uf, rtol=0, atol=1e-9 * F_MAX), k
            same += 1
        s = s_next
    assert hits >= 5 and same >= 50, (hits, same)  # measured: 7 hits (the square-wave edges)


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make")
def test_budget_hits_package_equals_python(tmp_path, monkeypatch):
    """Two legs, budget 40 on 60 stress-run steps: the package (-O0) replays the budget-hit
    steps (FALLBACK, diag[2] = 3) equal to the Python form (status, u, diag)."""
    from optctl.codegen import package as pkg

    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path / "cache"))
    law, _, Y, R = _two_leg_budget_run(40, 60)
    tr = pkg.record_trajectory(law, Y, R)
    hit = tr["diag"][:, 2] == 3
    assert hit.sum() >= 2, hit.sum()
    assert np.all(tr["status"][hit] == int(Status.FALLBACK)) and np.all(tr["diag"][:, 0] <= 40)
    d = pkg.generate_package(law, tmp_path / "pkg", trajectory=(Y, R))
    r = subprocess.run(["make", "-s", "-j1", "-C", str(d), "test", "OPT=-O0"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0 and r.stdout.count("PASS") == 2, r.stdout[-2000:] + r.stderr[-2000:]
