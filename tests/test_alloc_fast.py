"""The certified 2-D dual active set of the 8x6 allocation QP (optctl.codegen.alloc_fast)
and its use as the first path of the alloc8 law."""

import numpy as np
import pytest

quadprog = pytest.importorskip("quadprog")

from optctl.codegen.alloc_fast import FAST_N_ITER, basic_partition, fast_qp_function  # noqa: E402
from optctl.codegen.alloc_law import alloc_trajectory, allocation_law, home_jacobian  # noqa: E402
from _alloc_instances import quadprog_reference, random_instances  # noqa: E402

N = 8


@pytest.fixture(scope="module")
def fast():
    return fast_qp_function(home_jacobian())


_quadprog, _random_instances = quadprog_reference, random_instances


@pytest.mark.parametrize("overshoot,seed", [((0.2, 0.9), 1), ((0.9, 1.3), 2)])
def test_fast_equals_quadprog(fast, overshoot, seed):
    """Reachable (inner) and saturating instances: certified whenever quadprog finds a
    solution, equal to it to 1e-9 (scaled), and never certified when infeasible."""
    n_feas = n_active = 0
    its = []
    for J, F, lo, hi, w, rho, fref in _random_instances(400, seed, overshoot):
        f, ok, it = fast(J, F, lo, hi, w, rho, fref)
        f = np.asarray(f).ravel()
        x, s = _quadprog(J, F, lo, hi, w, rho, fref)
        if x is None:
            assert float(ok) == 0.0
            continue
        n_feas += 1
        assert float(ok) == 1.0
        assert np.max(np.abs(f / s - x)) <= 1e-9
        n_active += float(it) > 0
        its.append(float(it))
    assert n_feas >= 300 and n_active >= 100  # the active set is exercised
    assert max(its) <= FAST_N_ITER


def test_unreachable_and_rank_deficient_are_not_certified(fast):
    J0 = home_jacobian()
    lo, hi = np.full(N, -36400.0), np.full(N, 36400.0)
    w, fref = np.ones(N), np.zeros(N)
    F = J0.T @ np.full(N, 30000.0)
    _, ok, _ = fast(J0, 3.0 * F, lo, hi, w, 0.1, fref)  # unreachable: empty polygon
    assert float(ok) == 0.0
    basic, free, _ = basic_partition(J0)
    Jd = J0.copy()
    Jd[basic[1]] = Jd[basic[0]]  # two equal basic legs: singular basic block
    f, ok, _ = fast(Jd, Jd.T @ np.full(N, 1000.0), lo, hi, w, 0.1, fref)
    assert float(ok) == 0.0
    Jz = J0.copy()
    Jz[:, 2] = 0.0  # rank-deficient J: no wrench component 2
    _, ok, _ = fast(Jz, Jz.T @ np.full(N, 1000.0), lo, hi, w, 0.1, fref)
    assert float(ok) == 0.0


def test_basic_partition_rejects_wrong_shape():
    from optctl.exceptions import ConfigError

    with pytest.raises(ConfigError, match="n - k must be 2"):
        basic_partition(np.ones((8, 5)))


def test_law_fast_path_equals_exhaustive_closed_form():
    """alloc8 with the certified path (default) equals the exhaustive closed form alone
    (n_iter = 0) along a rate-limited, smoothed trajectory with unreachable demands."""
    kw = dict(df_max_N=4000.0, smooth=0.2)
    lf, l0 = allocation_law(**kw), allocation_law(n_iter=0, **kw)
    Y, R = alloc_trajectory(lf, 120, seed=3, infeasible_every=7)
    xf, x0 = lf.initial_state(Y[0]), l0.initial_state(Y[0])
    seen = set()
    for yk, rk in zip(Y, R):
        uf, xf, a = lf.step(xf, yk, rk)
        u0, x0, b = l0.step(x0, yk, rk)
        assert a.status == b.status
        seen.add(a.status)
        assert np.max(np.abs(uf - u0)) <= 1e-6  # [N], of bounds 36.4 kN
        assert np.allclose(a.diag, b.diag, rtol=0, atol=1e-6)
    assert seen == {0, 4}  # both the certified/exhaustive and the fallback branches ran


def test_fast_c_equals_python(fast):
    """The generated C of the solver equals the CasADi VM (the alloc8 package replay in
    tests/test_codegen_qp.py covers the whole law)."""
    from optctl.codegen.build import compile_function

    cf = compile_function(fast)
    if cf is fast:
        pytest.skip("no C compiler")
    for args in _random_instances(50, 5, (0.8, 1.2)):
        a, b = fast(*args), cf(*args)
        assert float(a[1]) == float(np.asarray(b[1]).ravel()[0])
        assert np.max(np.abs(np.asarray(a[0]).ravel() - np.asarray(b[0]).ravel())) <= 1e-9
