"""The alloc8 package's hand-written C core (optctl.codegen.alloc_fast.fast_core_c): equal to
the Python law (the CasADi graph) on certified and uncertified steps, exact against
quadprog on the 2000 reachable benchmark instances and on random saturating ones."""

import shutil

import numpy as np
import pytest

quadprog = pytest.importorskip("quadprog")

from optctl.codegen.alloc_fast import fast_qp_function  # noqa: E402
from optctl.codegen.alloc_law import AllocationLaw, alloc_trajectory, allocation_law, home_jacobian  # noqa: E402
from _alloc_instances import quadprog_reference, random_instances  # noqa: E402
from optctl.protocol import CasadiLaw, Status  # noqa: E402

N, K = 8, 6
HAVE_CC = shutil.which("gcc") is not None and shutil.which("make") is not None
pytestmark = pytest.mark.skipif(not HAVE_CC, reason="needs gcc and make")


@pytest.fixture(scope="module")
def law():
    return allocation_law()


@pytest.fixture(scope="module")
def cctl(law, tmp_path_factory):
    from optctl.codegen.package import generate
    from optctl.codegen.sil import CController

    pkg = generate("alloc8", tmp_path_factory.mktemp("alloc8core") / "alloc8")
    core = (pkg / "alloc8_core.c").read_text()
    assert "int alloc8_core(" in core and "alloc8_af_track" in core and "alloc8_slow(" in core
    return CController(pkg, law)


_quadprog, _random = quadprog_reference, random_instances


def _y(J, F, lo, hi):
    return np.concatenate([J.T.reshape(-1), F, lo, hi])


def _p(w, rho, fref, smooth=0.0, dfm=1e12):
    return np.concatenate([w, [rho], fref, [smooth, dfm]])


def test_core_is_hand_written_only_with_the_fast_path():
    assert isinstance(allocation_law(), AllocationLaw)
    l0 = allocation_law(n_iter=0)
    assert type(l0) is CasadiLaw and getattr(l0, "codegen_core", None) is None


def test_core_equals_python_on_random_instances(law, cctl):
    """Each instance from its own state (random previous force, rate limit, smoothing, a
    basis that must be re-anchored on every tenth): C == Python to 1e-9 of the bounds,
    same status; both the certified path and the exhaustive one (Python's fast-path
    certificate as the witness) and the fallback run."""
    fast = fast_qp_function(home_jacobian())
    rng = np.random.default_rng(11)
    seen = {"certified": 0, "exhaustive": 0, "fallback": 0}
    for j, (J, F, lo, hi, w, rho, fref) in enumerate(_random(600, 21, (0.3, 1.4))):
        y = _y(J, F, lo, hi)
        x = law.initial_state(y)
        fprev = rng.uniform(lo, hi)
        x[2 * N:] = fprev
        if j % 10 == 9:
            x[: 2 * N] = 0.0  # alignment lost: the home basis is the anchor
        smooth = float(rng.uniform(0, 0.5))
        dfm = float(rng.choice([1e12, rng.uniform(2000, 20000)]))
        p = _p(w, rho, fref, smooth, dfm)
        u, xn, info = law.step(x, y, np.zeros(0), p)
        uc, sc, ic = cctl.step(np.r_[x, np.zeros(N), 0.0], y, np.zeros(0), p)
        assert ic.status == info.status
        tol = 1e-9 * 36400.0
        assert np.max(np.abs(uc - u)) <= tol
        assert np.max(np.abs(cctl.law_state(sc)[2 * N:] - xn[2 * N:])) <= tol
        assert np.max(np.abs(cctl.law_state(sc)[: 2 * N] - xn[: 2 * N])) <= 1e-9
        assert np.max(np.abs(ic.diag - info.diag) / np.r_[1, 1, 36400, 36400, 36400]) <= 1e-9
        lo_r = np.minimum(np.maximum(lo, fprev - dfm), hi)
        hi_r = np.maximum(np.minimum(hi, fprev + dfm), lo)
        _, ok, _ = fast(J, F, lo_r, hi_r, w, rho, (1 - smooth) * fref + smooth * fprev)
        if info.status == Status.FALLBACK:
            seen["fallback"] += 1
        else:
            seen["certified" if float(ok) else "exhaustive"] += 1
    assert seen["certified"] > 200 and seen["fallback"] > 20, seen


def test_core_exact_vs_quadprog_reachable_benchmark_instances(law, cctl):
    """The 2000 reachable instances of `optctl bench peers` (alloc_trajectory seed 0,
    infeasible_every=0), default parameters: the C command equals quadprog to 1e-9
    (scaled units) on every one, status OK."""
    Y, _ = alloc_trajectory(law, 2000, seed=0, infeasible_every=0)
    s_c = cctl.initial_state(Y[0])
    w, rho, fref = np.ones(N), 0.1, np.zeros(N)
    worst = 0.0
    for yk in Y:
        uc, s_c, ic = cctl.step(s_c, yk, np.zeros(0))
        assert ic.status == Status.OK
        J = yk[: N * K].reshape(K, N).T
        x, s = _quadprog(J, yk[N * K: N * K + K], yk[N * K + K: N * K + K + N], yk[N * K + K + N:], w, rho, fref)
        worst = max(worst, float(np.max(np.abs(uc / s - x))))
    assert worst <= 1e-9, worst


@pytest.mark.parametrize("overshoot,seed", [((0.2, 0.9), 3), ((0.9, 1.3), 4)])
def test_core_exact_vs_quadprog_random_saturating(cctl, law, overshoot, seed):
    """Random reachable and saturating instances (bounds active, some unreachable): the C
    equals quadprog to 1e-9 (scaled) whenever quadprog solves; FALLBACK otherwise."""
    n_sol = n_fb = 0
    for J, F, lo, hi, w, rho, fref in _random(500, seed, overshoot):
        y = _y(J, F, lo, hi)
        uc, _, ic = cctl.step(np.r_[law.initial_state(y), np.zeros(N), 0.0], y, np.zeros(0), _p(w, rho, fref))
        x, s = _quadprog(J, F, lo, hi, w, rho, fref)
        if x is None:
            assert ic.status == Status.FALLBACK
            n_fb += 1
            continue
        assert ic.status == Status.OK
        assert np.max(np.abs(uc / s - x)) <= 1e-9
        n_sol += 1
    assert n_sol >= 300


def test_core_singular_basic_block_and_rank_deficient_J_take_the_exhaustive_path(law, cctl):
    """A singular basic block (two equal basic legs) and a rank-deficient J (no wrench
    component 2): the certificate fails in C, the step is alloc8_slow's, equal to Python."""
    from optctl.codegen.alloc_fast import basic_partition

    J0 = home_jacobian()
    basic, _, _ = basic_partition(J0)
    lo, hi = np.full(N, -36400.0), np.full(N, 36400.0)
    Jd = J0.copy()
    Jd[basic[1]] = Jd[basic[0]]
    Jz = J0.copy()
    Jz[:, 2] = 0.0
    fast = fast_qp_function(J0)
    for J in (Jd, Jz):
        F = J.T @ np.full(N, 1000.0)
        y = _y(J, F, lo, hi)
        _, ok, _ = fast(J, F, lo, hi, np.ones(N), 0.1, np.zeros(N))
        assert float(ok) == 0.0
        x = law.initial_state(_y(J0, F, lo, hi))  # the home basis (init from a rank-deficient J is NaN)
        u, xn, info = law.step(x, y, np.zeros(0))
        uc, sc, ic = cctl.step(np.r_[x, np.zeros(N), 0.0], y, np.zeros(0))
        assert ic.status == info.status and np.all(np.isfinite(u))
        assert np.max(np.abs(uc - u)) <= 1e-9 * 36400.0
        assert np.max(np.abs(cctl.law_state(sc) - xn) / np.r_[np.ones(2 * N), np.full(N, 36400.0)]) <= 1e-9


def test_core_with_one_iteration_takes_the_exhaustive_path_on_reachable_instances(tmp_path):
    """n_iter = 1: reachable instances needing two active-set changes are not certified by
    the hand-written path; the C then runs alloc8_slow (the exhaustive closed form) and
    still equals the Python law, status OK."""
    from optctl.codegen.package import generate_package
    from optctl.codegen.sil import CController

    law1 = allocation_law(n_iter=1, name="alloc8n1")
    Y, R = alloc_trajectory(law1, 40, seed=2, infeasible_every=7)
    pkg = generate_package(law1, tmp_path / "alloc8n1", trajectory=(Y, R))
    c1 = CController(pkg, law1)
    fast1 = fast_qp_function(home_jacobian(), n_iter=1)
    n_exh = 0
    for J, F, lo, hi, w, rho, fref in _random(300, 7, (0.6, 1.0)):
        y = _y(J, F, lo, hi)
        x = law1.initial_state(y)
        p = _p(w, rho, fref)
        u, xn, info = law1.step(x, y, np.zeros(0), p)
        uc, sc, ic = c1.step(np.r_[x, np.zeros(N), 0.0], y, np.zeros(0), p)
        assert ic.status == info.status
        assert np.max(np.abs(uc - u)) <= 1e-9 * 36400.0
        assert np.max(np.abs(ic.diag - info.diag) / np.r_[1, 1, 36400, 36400, 36400]) <= 1e-9
        _, ok, _ = fast1(J, F, lo, hi, w, rho, fref)
        n_exh += info.status == Status.OK and float(ok) == 0.0
    assert n_exh >= 20, n_exh
