r"""Allocation test geometry: an HPM-2AR-like 8-cylinder shaking table and its trajectories.

Pure numpy data makers shared by the allocation benchmark (``optctl bench alloc``),
the allocation code-generation target (:mod:`optctl.codegen.alloc_law`) and the
tests: the joint layout (:func:`shaking_table_geometry`), its actuator Jacobian
(:func:`leg_jacobian`), seeded pose and wrench trajectories inside the seed-002(b)
workspace and reachable-but-saturating wrenches (:func:`tight_wrenches`). They sit in
the models layer so that code generation (above) and benchmarks (top) both import
them downward.
"""

from __future__ import annotations

import numpy as np

__all__ = ["shaking_table_geometry", "leg_jacobian", "pose_trajectory", "wrench_trajectory", "tight_wrenches"]


def shaking_table_geometry(
    perturb_m: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    r"""Joint positions of an HPM-2AR-like 8-cylinder shaking table.

    Platform 1.0 m x 1.0 m (frame at its centre, z up). Vertical legs 1..4 at the
    corners ``(±0.4, ±0.4)`` m, base joints 1.2 m below; horizontal legs 5, 6 along
    x at ``y = ±0.3`` m, 7, 8 along y at ``x = ±0.3`` m, base joints 1.2 m out. So
    ``J`` is 8x6 with rank 6 (vertical legs: F_z, M_x, M_y; horizontal legs: F_x,
    F_y, M_z), one redundant DOF in each group.

    Parameters
    ----------
    perturb_m : float
        Standard deviation of a random offset added to every joint [m] (to make
        "random but real-looking" geometries).
    seed : int
        RNG seed of the offsets.

    Returns
    -------
    p_m, b_m : numpy.ndarray
        ``8 x 3`` platform joints (platform frame) and base joints (world) [m].
    """
    p = [[0.4 * sx, 0.4 * sy, 0.0] for sx in (1, -1) for sy in (1, -1)]
    b = [[0.4 * sx, 0.4 * sy, -1.2] for sx in (1, -1) for sy in (1, -1)]
    p += [[0.5, 0.3, 0.0], [0.5, -0.3, 0.0], [0.3, 0.5, 0.0], [-0.3, 0.5, 0.0]]
    b += [[1.7, 0.3, 0.0], [1.7, -0.3, 0.0], [0.3, 1.7, 0.0], [-0.3, 1.7, 0.0]]
    p_m, b_m = np.array(p), np.array(b)
    if perturb_m > 0:
        rng = np.random.default_rng(seed)
        p_m = p_m + perturb_m * rng.standard_normal(p_m.shape)
        b_m = b_m + perturb_m * rng.standard_normal(b_m.shape)
    return p_m, b_m


def _rot(rpy: np.ndarray) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def leg_jacobian(pose: np.ndarray, p_m: np.ndarray, b_m: np.ndarray) -> np.ndarray:
    r"""Actuator Jacobian ``J`` (``n x 6``) at ``pose = [x, y, z, roll, pitch, yaw]``.

    .. math::

        l_i = x + R p_i - b_i,\quad u_i = l_i / \lVert l_i\rVert,\quad
        J_i = \bigl[u_i^T,\ ((R p_i) \times u_i)^T\bigr],

    so :math:`\dot l = J [\dot x; \omega]` and :math:`J^T f` is the wrench (force,
    moment about the platform centre) of the leg forces.
    """
    x = np.asarray(pose[:3], float)
    R = _rot(np.asarray(pose[3:6], float))
    rp = p_m @ R.T
    L = x + rp - b_m
    u = L / np.linalg.norm(L, axis=1, keepdims=True)
    return np.hstack([u, np.cross(rp, u)])


def pose_trajectory(t_s: np.ndarray, seed: int = 0) -> np.ndarray:
    r"""Smooth random pose trajectory inside the HPM-2AR workspace.

    Each coordinate is a sum of three sinusoids (0.05..2 Hz, random phases);
    amplitudes ±0.2 m horizontal, ±0.12 m vertical, ±0.08 rad rotations, within the
    ±0.28 m / ±0.18 m workspace of seed 002(b).
    """
    rng = np.random.default_rng(seed)
    amp = np.array([0.2, 0.2, 0.12, 0.08, 0.08, 0.08]) / 3
    out = np.zeros((t_s.size, 6))
    for j in range(6):
        for _ in range(3):
            w = 2 * np.pi * rng.uniform(0.05, 2.0)
            out[:, j] += amp[j] * np.sin(w * t_s + rng.uniform(0, 2 * np.pi))
    return out


def wrench_trajectory(t_s: np.ndarray, seed: int = 0, mass_kg: float = 1500.0) -> np.ndarray:
    """Changing wrench [N, N·m]: gravity + 2 Hz, 60 mm z motion inertia + random moments."""
    rng = np.random.default_rng(seed + 1)
    g = 9.81
    az = -0.06 * (2 * np.pi * 2.0) ** 2 * np.sin(2 * np.pi * 2.0 * t_s)
    F = np.zeros((t_s.size, 6))
    F[:, 2] = mass_kg * (g + az)
    F[:, 0] = 2000 * np.sin(2 * np.pi * 0.7 * t_s)
    F[:, 1] = 1500 * np.cos(2 * np.pi * 1.1 * t_s)
    F[:, 3:] = 800 * rng.standard_normal((t_s.size, 3)).cumsum(axis=0) / np.sqrt(t_s.size)
    return F


def tight_wrenches(t_s: np.ndarray, Js: list[np.ndarray], f_max_N: np.ndarray, seed: int = 0) -> np.ndarray:
    r"""Feasible but saturating wrenches :math:`F_k = J_k^T f_k`, :math:`f_{k,i} =
    0.95\,\overline f_i \sin(2\pi\nu_i t + \varphi_i)` (random 0.2..2 Hz, phases):
    reachable by construction, while the minimum-norm force often hits a bound."""
    rng = np.random.default_rng(seed + 2)
    nu = rng.uniform(0.2, 2.0, f_max_N.size)
    ph = rng.uniform(0, 2 * np.pi, f_max_N.size)
    f = 0.95 * f_max_N * np.sin(2 * np.pi * np.outer(t_s, nu) + ph)
    return np.array([J.T @ fk for J, fk in zip(Js, f)])
