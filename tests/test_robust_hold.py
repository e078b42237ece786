"""``CasadiLaw.step`` follows the generated C wrapper's bad-input policy (issue #14, defect 5).

Before: one huge *finite* measurement (``y[0] = 1e308``) made the Python cascade law
return status 1 with an infinite state, after which every step was E_NONFINITE with
``u = 0`` for ever, while the C package held its last valid command and recovered.
Now both hold the last valid state and command (E_NONFINITE) and recover as soon
as the inputs give a finite result again.
"""

from __future__ import annotations

import tempfile

import casadi as ca
import numpy as np
import pytest

from optctl.protocol import CasadiLaw, Status


def _overflow_law() -> CasadiLaw:
    """x+ = x + y, u = 10 x + y, status = round(r) (a law-reported status), diag = [x+]."""
    x = ca.SX.sym("x", 1)
    y = ca.SX.sym("y", 1)
    r = ca.SX.sym("r", 1)
    p = ca.SX.sym("p", 1)
    xn = x + p[0] * y
    f = ca.Function("ovf", [x, y, r, p], [10 * xn + y, xn, r[0], xn], ["x", "y", "r", "p"],
                    ["u", "x_next", "status", "diag"])
    return CasadiLaw("overflow", f, 1e-3, np.zeros(1), np.ones(1))


def test_hold_policy_statuses_held_values_and_recovery():
    law = _overflow_law()
    x = law.initial_state()
    # before any valid step the hold value is zero (the C's u_hold after init)
    u, xn, info = law.step(x, [np.nan], [0.0])
    assert info.status == Status.E_NONFINITE and u.tolist() == [0.0] and xn.tolist() == [0.0]
    u1, x1, info = law.step(x, [1.0], [0.0])
    assert info.status == Status.OK and u1.tolist() == [11.0] and x1.tolist() == [1.0]
    # huge finite input: the *result* overflows -> state and command held, diag zero
    for bad_y, bad_r in (([1e308], [0.0]), ([np.inf], [0.0]), ([1.0], [np.nan]), ([1.0], [1e9])):
        u, xn, info = law.step(x1, bad_y, bad_r)
        assert info.status == Status.E_NONFINITE, (bad_y, bad_r)
        assert u.tolist() == [11.0] and xn.tolist() == [1.0] and info.diag.tolist() == [0.0]
    # a non-finite parameter is refused the same way
    u, xn, info = law.step(x1, [1.0], [0.0], np.array([np.nan]))
    assert info.status == Status.E_NONFINITE and u.tolist() == [11.0] and xn.tolist() == [1.0]
    # recovery from the last valid state, and the law's own statuses pass through
    u2, x2, info = law.step(x1, [2.0], [1.0])
    assert info.status == Status.SATURATED and u2.tolist() == [32.0] and x2.tolist() == [3.0]
    u3, x3, info = law.step(x2, [1.0], [-3.0])
    assert info.status == Status.E_SOLVER and u3.tolist() == [41.0]  # the law's own error + command
    u, _, info = law.step(x3, [1e308], [0.0])
    assert info.status == Status.E_NONFINITE and u.tolist() == [41.0]  # last command, even a law error's
    # a replay of the same state gives the same hold (looked up by content)
    u, _, _ = law.step(np.array([3.0]), [np.nan], [0.0])
    assert u.tolist() == [32.0]


def test_failing_core_holds_with_e_solver():
    law = _overflow_law()
    u1, x1, _ = law.step(law.initial_state(), [1.0], [0.0])

    def boom(*args):
        raise RuntimeError("core returned 1")

    law._call = boom
    u, xn, info = law.step(x1, [1.0], [0.0])
    assert info.status == Status.E_SOLVER and np.array_equal(u, u1) and np.array_equal(xn, x1)


def test_wrong_argument_size_is_a_config_error():
    from optctl.exceptions import ConfigError

    with pytest.raises(ConfigError, match="entries"):
        _overflow_law().step(np.zeros(1), np.zeros(2), np.zeros(1))


@pytest.fixture(scope="module")
def cascade6():
    """cascade6 law, its recorded closed-loop trajectory and its C package (the build
    cache shared with tests/test_codegen_package.py: generated once per content)."""
    from optctl.codegen import package as pkg
    from optctl.codegen.sil import CController
    from optctl.codegen.targets import targets, trajectory_for

    law = targets()["cascade6"][1]()
    Y, R = trajectory_for("cascade6")(law)
    d = pkg.generate("cascade6", tempfile.mkdtemp(prefix="robust_cascade6_"))
    return law, Y, R, CController(d, law)


def test_cascade6_python_equals_c_on_huge_and_nonfinite_measurements(cascade6):
    law, Y, R, c = cascade6
    x, s = law.initial_state(Y[0]), c.initial_state(Y[0])
    bad = {4: (0, 1e308), 5: (0, np.nan), 6: (7, -np.inf), 7: (12, 1e308)}
    sts = []
    for k in range(14):
        y = Y[k].copy()
        if k in bad:
            y[bad[k][0]] = bad[k][1]
        u, x, ip = law.step(x, y, R[k])
        uc, s, ic = c.step(s, y, R[k])
        assert ip.status == ic.status, k
        assert np.all(np.abs(u - uc) <= 1e-9 * max(1.0, float(np.abs(uc).max()))), k
        assert np.all(np.isfinite(x)) and np.allclose(x, c.law_state(s), rtol=1e-9, atol=1e-12), k
        sts.append(ip.status)
    assert sts[4:7] == [Status.E_NONFINITE] * 3  # 1e308 in q: non-finite result; NaN/Inf: input
    # (1e308 in a chamber pressure saturates the command: finite, the law's own status)
    assert all(st >= 0 for st in sts[8:])  # recovered from the held state
