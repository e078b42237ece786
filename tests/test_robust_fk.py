"""Forward kinematics never returns a wrong pose with ``FK_OK`` (issue #14, defect 7).

Before: from 240 poor initial guesses on ``zju6dof`` (seed 240 below), 114 ``FK_OK``
answers were not the true pose (85 mirrored below the base or flipped, 29 with Euler
angles outside the principal range), and a damped step that increased the residual
was kept.  Now ``FK_OK`` means: residual below tolerance, angles in the principal
range, platform above the base and not flipped, the neutral pose's assembly mode,
inside the declared workspace; other solutions are ``FK_OTHER_MODE`` / ``FK_OUTSIDE``.
"""

from __future__ import annotations

import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.models import stewart
from optctl.models.stewart import load_platform

AMP = np.array([0.12, 0.12, 0.10, 0.12, 0.12, 0.15])  # true poses: box around neutral
POOR = np.array([1.5, 1.5, 3.0, 3.0, 1.5, 3.0])  # guesses: up to metres and radians off


@pytest.fixture(scope="module")
def plat():
    return load_platform("zju6dof")


def _tries(plat, seed: int, n: int):
    rng = np.random.default_rng(seed)
    lo, hi = plat.params.q_min_m, plat.params.q_min_m + plat.params.stroke_m
    out = []
    while len(out) < n:
        X = plat.X0 + rng.uniform(-1, 1, 6) * AMP
        q = plat.lengths(X)
        if np.all((q > lo) & (q < hi)):
            out.append((X, q, plat.X0 + rng.uniform(-1, 1, 6) * POOR))
    return out


def test_240_poor_guesses_give_no_wrong_ok(plat):
    """Each attempt alone (no retry): every FK_OK is the true pose; the others say why."""
    counts: dict[int, int] = {}
    for X, q, G in _tries(plat, 240, 240):
        Xf, st, _ = plat.fk(q, G, retry_neutral=False)
        counts[st] = counts.get(st, 0) + 1
        if st == stewart.FK_OK:
            np.testing.assert_allclose(Xf, X, atol=1e-8)
        assert np.all(np.abs(Xf[3:]) <= np.pi) and abs(Xf[4]) <= np.pi / 2
    # measured: OK 20, OTHER_MODE 139, OUTSIDE 12, MAX_ITER 69 (before: 119 "OK", 114 wrong)
    assert counts.get(stewart.FK_OTHER_MODE, 0) > 50 and counts.get(stewart.FK_OK, 0) > 0


def test_poor_guesses_recover_the_true_pose_by_the_neutral_retry(plat):
    for X, q, G in _tries(plat, 240, 30):
        Xf, st, _ = plat.fk(q, G)
        assert st == stewart.FK_OK
        np.testing.assert_allclose(Xf, X, atol=1e-8)


def test_classify_mirrored_flipped_wrapped_and_outside(plat):
    X = plat.X0 + np.array([0.03, -0.02, 0.05, 0.04, -0.03, 0.06])
    q = plat.lengths(X)
    assert plat.fk_classify(X)[1] == stewart.FK_OK
    # mirror through the base joint plane: same leg lengths, platform below the base
    M = np.diag([1.0, 1.0, -1.0])
    Rm = M @ np.asarray(stewart.rotation_zyx(*X[3:])) @ M
    Xm = np.r_[X[0], X[1], -X[2], np.asarray(stewart.rot_to_euler_zyx(Rm)).ravel()]
    np.testing.assert_allclose(plat.lengths(Xm), q, atol=1e-12)
    assert plat.fk_classify(Xm)[1] == stewart.FK_OTHER_MODE
    # the mirror as a guess: the attempt lands on it, reported, then the retry fixes it
    assert plat.fk(q, Xm, retry_neutral=False)[1] == stewart.FK_OTHER_MODE
    Xf, st, _ = plat.fk(q, Xm)
    assert st == stewart.FK_OK and np.allclose(Xf, X, atol=1e-9)
    # flipped upside down
    assert plat.fk_classify(X + np.r_[0, 0, 0, np.pi, 0, 0])[1] == stewart.FK_OTHER_MODE
    # the same pose with angles off by 2 pi: OK, returned wrapped
    Xw, st = plat.fk_classify(X + np.r_[0, 0, 0, 2 * np.pi, -2 * np.pi, 4 * np.pi])
    assert st == stewart.FK_OK and np.allclose(Xw, X, atol=1e-12)
    # outside the declared box
    Xo = plat.X0.copy()
    Xo[0] = plat.workspace_hi[0] + 0.01
    assert plat.fk_classify(Xo)[1] == stewart.FK_OUTSIDE


def test_workspace_declaration_default_and_override(plat):
    lo, hi = plat.workspace_lo, plat.workspace_hi
    assert np.all(lo < plat.X0) and np.all(plat.X0 < hi)
    assert np.all(hi[3:] <= 1.4) and hi[4] < np.pi / 2
    tight = load_platform("zju6dof", workspace__x_max_m=0.05, workspace__yaw_max_rad=0.2)
    assert tight.workspace_hi[0] == 0.05 and tight.workspace_lo[5] == -0.2
    X = tight.X0 + np.r_[0.08, 0, 0, 0, 0, 0]
    Xf, st, _ = tight.fk(tight.lengths(X))
    assert st == stewart.FK_OUTSIDE and np.allclose(Xf, X, atol=1e-9)  # the pose, flagged
    with pytest.raises(ConfigError, match=r"\[workspace\] z_min_m"):
        load_platform("zju6dof", workspace__z_min_m=2.0)
    with pytest.raises(ConfigError, match=r"\[workspace\] pitch_max_rad"):
        load_platform("zju6dof", workspace__pitch_max_rad=1.6)


def test_best_iterate_is_kept(plat):
    """A rejected (residual-increasing) step is never returned: the answer is at least
    as good as the guess (before: 11 of these 60 returned a worse pose)."""
    rng = np.random.default_rng(3)
    q0 = plat.lengths(plat.X0)
    for _ in range(60):
        q = q0 + rng.uniform(-1, 1, 6) * 0.6  # many are unreachable
        G = plat.X0 + rng.uniform(-1, 1, 6) * np.array([0.3, 0.3, 0.3, 0.5, 0.5, 0.5])
        Xf, st, _ = plat.fk(q, G, max_iter=15, retry_neutral=False)
        r0 = np.max(np.abs(plat.lengths(G) - q))
        assert np.max(np.abs(plat.lengths(Xf) - q)) <= r0 + 1e-12
