r"""Allocation time per QP backend along a shaking-table trajectory.

For an 8-actuator, 6-DOF platform (:func:`shaking_table_geometry`, the HPM-2AR
layout of seed 002(b): four vertical and four horizontal symmetric cylinders,
±36.4 kN from 28 MPa x 0.0013 m²) the benchmark follows a smooth pose trajectory
(``--samples`` control periods at 1 kHz), demands a changing wrench each sample
(gravity + inertia of a 1500 kg table on a 2 Hz sinusoid plus random moments) and
times one allocation per backend:

* ``pinv``: :func:`optctl.allocation.pinv_allocation` (no bounds);
* ``<backend>``: the full :meth:`optctl.allocation.QPAllocator.solve` call
  (problem update + solve + checks), and ``raw`` the backend call alone;
* ``casadi-enum (C)``: :func:`optctl.allocation.null_space_qp_function` compiled
  to C (the exact closed-form QP a ``CasadiLaw`` can embed);
* OSQP native warm-started vs cold (iterations).

Usage: ``optctl bench alloc [--samples 2000] [--seed 0] [--rho 0.1] [--tight]``.
``--tight`` uses feasible wrenches :math:`J^T f` with ``f`` near the bounds, so
that bounds are active in many samples (:func:`tight_wrenches`).
"""

from __future__ import annotations

import argparse
import gc
import time
import warnings

import numpy as np

from optctl.allocation import (
    QPAllocator,
    _QPData,
    available_backends,
    force_bounds,
    pinv_allocation,
)

__all__ = ["DESCRIPTION", "main", "shaking_table_geometry", "leg_jacobian", "pose_trajectory", "wrench_trajectory", "tight_wrenches"]

DESCRIPTION = "QP force allocation (8x6): time per backend (median, p99) and OSQP warm/cold iterations"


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


def _stats(ts_s: np.ndarray) -> tuple[float, float]:
    us = np.asarray(ts_s) * 1e6
    return float(np.median(us)), float(np.percentile(us, 99))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="optctl bench alloc", description=DESCRIPTION)
    ap.add_argument("--samples", type=int, default=2000, help="changing wrenches (>= 2000 for the report)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rho", type=float, default=0.1, help="internal-force penalty")
    ap.add_argument("--tight", action="store_true", help="feasible wrenches that saturate actuators (active bounds)")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # qpsolvers/osqp deprecation chatter

    N = int(a.samples)
    t = np.arange(N) * 1e-3  # [s] 1 kHz
    p_m, b_m = shaking_table_geometry(perturb_m=0.005, seed=a.seed)
    poses = pose_trajectory(t, a.seed)
    Js = [leg_jacobian(q, p_m, b_m) for q in poses]
    f_min, f_max = force_bounds(28e6, 0.0, np.full(8, 0.0013))  # [N] 28 MPa x 0.0013 m^2, symmetric
    if a.tight:
        Fs = tight_wrenches(t, Js, f_max, a.seed)
    else:
        Fs = wrench_trajectory(t, a.seed)
    print(f"# optctl bench alloc: n=8, k=6, {N} samples, seed {a.seed}, rho {a.rho}, "
          f"bounds ±{f_max[0]/1e3:.1f} kN, tight={a.tight}")

    gc_was_enabled = gc.isenabled()
    gc.disable()  # as a real-time loop would; keeps collector pauses out of p99
    try:
        return _run(a, N, Js, Fs, f_min, f_max)
    finally:
        if gc_was_enabled:
            gc.enable()


def _run(a, N, Js, Fs, f_min, f_max) -> int:
    rows: list[tuple[str, float, float, float, float, str]] = []
    # pinv (closed form)
    ts = []
    for J, F in zip(Js, Fs):
        t0 = time.perf_counter()
        pinv_allocation(J, F)
        ts.append(time.perf_counter() - t0)
    rows.append(("pinv", *_stats(ts), float("nan"), float("nan"), "closed form, no bounds"))

    for name in available_backends():
        alloc = QPAllocator(8, f_min, f_max, rho=a.rho, df_max_N=4000.0, backend=name)
        ts, raw, n_fb, n_act, f_prev = [], [], 0, 0, None
        for J, F in zip(Js, Fs):
            t0 = time.perf_counter()
            r = alloc.solve(J, F, f_prev_N=f_prev)
            ts.append(time.perf_counter() - t0)
            n_fb += r.status != 0
            n_act += bool(np.any(r.active != 0))
            f_prev = r.f_N
            # raw backend call on the same data
            P, q = alloc._objective(J, None, None, None)
            lb, ub = alloc.box(f_prev, None)
            s = alloc.scale_N
            d = _QPData(P, q, J.T, F / s, lb / s, ub / s, None, None)
            t0 = time.perf_counter()
            alloc._backend.solve(d)
            raw.append(time.perf_counter() - t0)
        med, p99 = _stats(ts)
        rmed, rp99 = _stats(raw)
        rows.append((name, med, p99, rmed, rp99, f"{n_act} samples with active bounds, {n_fb} fallbacks"))

    # the code-generated closed-form QP (one casadi.Function, C through ctypes)
    try:
        from optctl.allocation import NullSpaceTracker, null_space_qp_function
        from optctl.codegen.build import compile_function

        cf = compile_function(null_space_qp_function(8, 6))
        trk = NullSpaceTracker.from_jacobian(Js[0], mode="reference")
        w1, z8 = np.ones(8), np.zeros(8)
        ts, n_fb = [], 0
        for J, F in zip(Js, Fs):
            E, _, _ = trk.step(trk.E_ref, J)
            t0 = time.perf_counter()
            out = cf(J, F, E, f_min, f_max, w1, z8, a.rho)
            ts.append(time.perf_counter() - t0)
            n_fb += int(np.asarray(out[1]).ravel()[0] != 0)
        rows.append(("casadi-enum (C)", *_stats(ts), float("nan"), float("nan"), f"null_space_qp_function compiled, {n_fb} fallbacks"))
    except Exception as exc:  # noqa: BLE001 - a benchmark reports, it does not crash
        rows.append(("casadi-enum (C)", float("nan"), float("nan"), float("nan"), float("nan"), f"unavailable: {exc}"))

    print(f"{'backend':<20} {'median_us':>10} {'p99_us':>10} {'raw_med_us':>11} {'raw_p99_us':>11}  note")
    for name, med, p99, rmed, rp99, note in rows:
        print(f"{name:<20} {med:10.1f} {p99:10.1f} {rmed:11.1f} {rp99:11.1f}  {note}")

    # OSQP warm vs cold iterations
    # check_termination=1 so that the iteration count is exact (OSQP's default
    # checks every 25 iterations, which hides the warm-start gain)
    for warm in (True, False):
        alloc = QPAllocator(8, f_min, f_max, rho=a.rho, backend="osqp",
                            backend_settings={"check_termination": 1})
        its, ts = [], []
        for J, F in zip(Js, Fs):
            if not warm:
                alloc._backend.cold()
            t0 = time.perf_counter()
            r = alloc.solve(J, F)
            ts.append(time.perf_counter() - t0)
            its.append(r.iterations)
        med, p99 = _stats(ts)
        print(f"osqp {'warm' if warm else 'cold'}: iterations median {np.median(its):.0f}, "
              f"p99 {np.percentile(its, 99):.0f}, max {max(its)}; time median {med:.1f} us, p99 {p99:.1f} us")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
