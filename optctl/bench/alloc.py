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

# the geometry and trajectory makers live in optctl.models.alloc_geometry (codegen uses
# them too, and may not import a benchmark); re-exported here for existing callers
from optctl.models.alloc_geometry import (  # noqa: E402
    _rot,
    leg_jacobian,
    pose_trajectory,
    shaking_table_geometry,
    tight_wrenches,
    wrench_trajectory,
)

__all__ = ["DESCRIPTION", "main", "shaking_table_geometry", "leg_jacobian", "pose_trajectory", "wrench_trajectory", "tight_wrenches"]

DESCRIPTION = "QP force allocation (8x6): time per backend (median, p99) and OSQP warm/cold iterations"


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
