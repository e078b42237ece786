"""Dense condensed active-set QP vs embedded OSQP for the remaining OSQP MPC targets.

For ``ofmpc20_leg`` (offset-free, one leg, internal estimator), ``ccmpc20``
(cross-coupled, 6 legs) and ``mpc_alloc8`` (allocation-aware, 8 actuators, N = 15) the
*same* MPC object (:func:`design`, built as :func:`optctl.codegen.mpc_law.mpc_targets`
builds it) gives

* the OSQP law (:func:`optctl.codegen.mpc_law.osqp_mpc_law`, the target's settings) and
* the dense law (:func:`optctl.codegen.mpc_dense.dense_mpc_law`).

:func:`accuracy` records the OSQP target's replay trajectory (its own closed loop), then
replays both laws on those inputs (each with its own state) and, at every step of the dense
replay, solves the dense law's QP exactly with DAQP (via ``qpsolvers``, dense form of the
sparse QP): command differences dense-vs-exact and dense-vs-OSQP relative to the force
bound, iterations and fallbacks.

:func:`timing` generates both packages (``-O2``) on the same recorded inputs and times
them interleaved in one C process (the harness of ``optctl bench mpc --stress``).

Usage: ``optctl bench mpc_dense_vs_osqp [--which ofmpc20_leg ccmpc20 mpc_alloc8]
[--kind replay|stress] [--steps N] [--passes K] [--cap K] [--no-timing] [--out DIR] [--json PATH]``
(the packages' -O2 builds take 1-6 min each on 2 shared cores). Results of 2026-12-24 and the
decision taken from them: ``docs/codegen.md`` ("Dense vs OSQP for the other MPC targets").
Numbers depend on the machine load; only the ratios within one C process compare.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

__all__ = ["DESCRIPTION", "WHICH", "CAPS", "design", "laws", "inputs", "accuracy", "timing", "main"]

DESCRIPTION = ("dense condensed QP vs embedded OSQP for ofmpc20_leg / ccmpc20 / mpc_alloc8: accuracy vs DAQP, "
               "interleaved C timing of both packages")

WHICH = ("ofmpc20_leg", "ccmpc20", "mpc_alloc8")


def design(which: str):
    """``(mpc, model, setup, traj_kw)`` of target ``which`` (as ``mpc_targets`` builds it):
    ``setup`` OSQP's scaling point, ``traj_kw`` the keywords of its replay trajectory
    (:func:`optctl.codegen.trajectories.masked_mpc_closed_loop`)."""
    from optctl.codegen.mpc_law import _alloc_mpc, _leg_setup
    from optctl.codegen.mpc_osqp import platform_mpc_kwargs

    if which == "ofmpc20_leg":
        from optctl.mpc.offset_free import OffsetFreeMPC

        mdl, kw = platform_mpc_kwargs(20, 1)
        of = OffsetFreeMPC(mdl["A"], mdl["B"], estimator="internal", ell=0.2, name="ofmpc20_leg", **kw)
        x_s = of.initial_state(np.zeros(3))
        x_s[of._sl_d] = 2000.0
        return of, mdl, (np.zeros(3), np.zeros(of.nr), x_s), {"internal_d": True}
    if which == "ccmpc20":
        from optctl.models.stewart import load_platform
        from optctl.mpc.crosscoupled import CrossCoupledMPC

        pf = load_platform("zju6dof")
        q0 = np.asarray(pf.ik(pf.X0), float).ravel()
        mdl, kw = platform_mpc_kwargs(20, 6)
        cc = CrossCoupledMPC(mdl["A"], mdl["B"], W_sync=1e6 * float(np.mean(q0)) ** 2 / 4.0, q0_m=q0,
                             T_update="nominal", name="ccmpc20", **kw)
        return cc, mdl, _leg_setup(6, cc.nr), {}
    if which == "mpc_alloc8":
        mpc, mdl = _alloc_mpc()
        wg = np.array([0, 0, 700 * 9.81, 0, 0, 0])
        return mpc, mdl, (np.r_[np.zeros(20), wg], np.zeros(mpc.nr)), {"d_max": 2000.0}
    raise ValueError(f"unknown target {which!r}; one of {WHICH}")


#: Dense-QP iteration cap per target (default :data:`optctl.codegen.mpc_dense.DEFAULT_CAP`):
#: mpc_alloc8's 8-actuator blocks need up to 136 iterations on its replay run (223 in all on
#: the stress run, cap 200); ccmpc20's one coupled 120-input block up to 351 on the stress run
#: (at cap 70 every stress step caps and falls back).
CAPS = {"mpc_alloc8": 200, "ccmpc20": 400}  # = optctl.codegen.mpc_law.ALLOC_CAP / CC_CAP


def laws(which: str, dense_name: str | None = None, osqp_name: str | None = None, cap: int | None = None):
    """``(dense_law, osqp_law, model, traj_kw)`` of the same MPC object (``cap``: the dense
    law's iteration cap, default :data:`CAPS` / ``DEFAULT_CAP``; the step budget equals it
    for a one-block law)."""
    from optctl.codegen.mpc_dense import DEFAULT_BUDGET, DEFAULT_CAP

    from optctl.codegen.mpc_dense import dense_mpc_law
    from optctl.codegen.mpc_law import osqp_mpc_law

    mpc, mdl, setup, tkw = design(which)
    osqp = osqp_mpc_law(mpc, name=osqp_name or which, setup=setup)
    cap = int(cap or CAPS.get(which, DEFAULT_CAP))
    dense = dense_mpc_law(mpc, name=dense_name or f"{which}_dense", cap=cap, budget=max(cap, DEFAULT_BUDGET))
    return dense, osqp, mdl, tkw


#: Stress-run stroke amplitude [m] per target (square wave at 0.9 x this): the legs' 0.22 m
#: stroke bound for the leg MPCs (as mpc20_leg's stress run), 0.05 m pose amplitude for the
#: 8-actuator table (its model has no stroke bound; 0.05 m drives force and rate bounds).
STRESS_STROKE = {"ofmpc20_leg": 0.22, "ccmpc20": 0.22, "mpc_alloc8": 0.05}


def inputs(which: str, law, mdl, tkw: dict, kind: str = "replay", steps: int = 150):
    """``(Y, R)``: the target's replay run (``kind="replay"``, the package's trajectory) or the
    saturating stress run (``"stress"``: :func:`optctl.codegen.mpc_dense.stress_closed_loop`,
    square wave through the bounds, load step half way), closed by ``law``."""
    from optctl.codegen import trajectories as tj
    from optctl.codegen.mpc_dense import stress_closed_loop
    from optctl.codegen.mpc_law import _MeasuresX

    if kind == "replay":
        return tj.masked_mpc_closed_loop(law, mdl, steps=steps, **tkw)
    nx = np.asarray(mdl["A"]).shape[0]
    internal = tkw.get("internal_d", False)
    kw = {"d_max_N": tkw["d_max"], "d_step_N": tkw["d_max"]} if "d_max" in tkw else {}
    Y, R = stress_closed_loop(_MeasuresX(law, nx) if internal else law, mdl, steps=steps,
                              stroke_m=STRESS_STROKE[which], **kw)
    return (Y[:, :nx] if internal else Y), R


def _exact(P, q, A, l, u):
    """DAQP on the sparse QP (dense matrices): ``z`` or None."""
    import qpsolvers

    Pd = np.asarray(P.todense())
    Pd = Pd + Pd.T - np.diag(np.diag(Pd))
    Ad = np.asarray(A.todense())
    eq = l == u
    fin_l, fin_u = l > -1e19, u < 1e19
    iu = ~eq & fin_u
    il = ~eq & fin_l
    G = np.vstack([Ad[iu], -Ad[il]])
    h = np.r_[u[iu], -l[il]]
    return qpsolvers.solve_qp(Pd, q, G, h, Ad[eq], l[eq], solver="daqp", eps_prox=0, primal_tol=1e-12)


def accuracy(which: str, steps: int = 150, exact_every: int = 1, cap: int | None = None,
             kind: str = "replay") -> dict:
    """Dense vs exact and vs OSQP along the inputs of :func:`inputs` closed by the OSQP law
    (module doc)."""
    dense, osqp, mdl, tkw = laws(which, cap=cap)
    Y, R = inputs(which, osqp, mdl, tkw, kind, steps)
    nu = dense.nu
    s_d, s_o = dense.initial_state(Y[0]), osqp.initial_state(Y[0])
    U_d, U_o, it_d, it_o, st_d, st_o, ex_err, ex_n = [], [], [], [], [], [], [], 0
    codes, missed, extra = [], 0, 0
    for k in range(len(Y)):
        if k % exact_every == 0:
            q, l, u, _z0, y0 = (np.asarray(v, float).ravel() for v in dense.pre(s_d, Y[k], R[k], dense._p0))
            z, _lam, code, _it = dense.solve_qp(q, l, u, y0)
            ze = _exact(dense.P, q, dense.A, l, u)
            codes.append(code)
            if code != 0 and ze is not None:
                missed += 1  # the dense solver gave up on a QP the exact one solves
            if code == 0 and ze is None:
                extra += 1
            if code == 0 and ze is not None:
                ud = np.asarray(dense.qp_post(s_d, Y[k], R[k], dense._p0, z, _lam)[0]).ravel()
                ue = np.asarray(dense.qp_post(s_d, Y[k], R[k], dense._p0, ze, np.zeros(dense.m))[0]).ravel()
                ex_err.append(np.max(np.abs(ud - ue)))
                ex_n += 1
        ud, s_d, inf_d = dense.step(s_d, Y[k], R[k])
        uo, s_o, inf_o = osqp.step(s_o, Y[k], R[k])
        U_d.append(ud[:nu])
        U_o.append(uo[:nu])
        it_d.append(inf_d.diag[0])
        it_o.append(inf_o.diag[0])
        st_d.append(int(inf_d.status))
        st_o.append(int(inf_o.status))
    U_d, U_o = np.array(U_d), np.array(U_o)
    scale = max(float(np.max(np.abs(U_o))), 1.0)
    ex_err = np.array(ex_err) if ex_err else np.array([np.nan])
    return {
        "target": which, "kind": kind, "steps": len(Y), "u_scale": scale,
        "dense_vs_osqp_max_abs": float(np.max(np.abs(U_d - U_o))),
        "dense_vs_osqp_max_rel": float(np.max(np.abs(U_d - U_o)) / scale),
        "dense_vs_exact_max_abs": float(np.nanmax(ex_err)), "dense_vs_exact_max_rel": float(np.nanmax(ex_err) / scale),
        "exact_checked": ex_n, "dense_failed_exact_solved": missed, "dense_solved_exact_failed": extra,
        "dense_codes": {int(v): int(c) for v, c in zip(*np.unique(codes, return_counts=True))}, "dense_cap": dense.cap, "dense_blocks": len(dense.cq.blocks),
        "dense_nw": dense.cq.nw, "dense_rows": dense.cq.mI,
        "dense_iter_max": float(np.max(it_d)), "dense_iter_median": float(np.median(it_d)),
        "osqp_iter_max": float(np.max(it_o)), "osqp_iter_median": float(np.median(it_o)),
        "dense_status": {int(v): int(c) for v, c in zip(*np.unique(st_d, return_counts=True))},
        "osqp_status": {int(v): int(c) for v, c in zip(*np.unique(st_o, return_counts=True))},
        "Y": Y, "R": R,
    }


def timing(which: str, Y: np.ndarray, R: np.ndarray, passes: int = 20, out_dir: str | None = None,
           opt: str = "-O2", cap: int | None = None) -> list[dict]:
    """Both packages on the same inputs, interleaved in one C process (``run_stress`` rows)."""
    import tempfile
    from pathlib import Path

    from optctl.bench.mpc import time_packages
    from optctl.codegen.package import generate_package

    dense, osqp, _mdl, _tkw = laws(which, dense_name=f"{which}_dense", osqp_name=f"{which}_osqp", cap=cap)
    tmp = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="optctl_dvo_"))
    pkgs = [(nm, generate_package(law, tmp / nm, prefix=nm, trajectory=(Y, R), trajectory_id=f"dvo:{which}:{len(Y)}"))
            for law, nm in ((dense, f"{which}_dense"), (osqp, f"{which}_osqp"))]
    built, a = time_packages(pkgs, passes, tmp, "dvo_bench", make_args=(f"OPT={opt}",))
    rows = []
    for i, (nm, tdn, _) in enumerate(built):
        b = a[a[:, 0] == i]
        t_us = b[:, 2] / 1e3
        rowmin = np.array([t_us[b[:, 1] == k].min() for k in range(tdn)])
        rows.append({
            "target": nm, "steps": int(len(b)), "passes": int(passes),
            "median_us": float(np.median(t_us)), "p99_us": float(np.percentile(t_us, 99)),
            "max_us": float(t_us.max()),
            "rowmin_median_us": float(np.median(rowmin)), "rowmin_p99_us": float(np.percentile(rowmin, 99)),
            "max_rowmin_us": float(rowmin.max()),
            "worst_iter": float(b[:, 5].max()), "median_iter": float(np.median(b[:, 5])),
            "fallback_per_pass": int(np.sum(b[:, 4] == 4)) // int(passes),
            "maxiter_status_per_pass": int(np.sum(b[:, 4] == 3)) // int(passes),
            "cap_per_pass": int(np.sum(b[:, 6] == 2)) // int(passes),
            "pkg": str(built[i][2]),
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    import os

    ap = argparse.ArgumentParser(prog="optctl bench mpc_dense_vs_osqp", description=DESCRIPTION)
    ap.add_argument("--which", nargs="*", default=list(WHICH))
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--kind", choices=("replay", "stress"), default="replay",
                    help="inputs: the package's replay run or the saturating stress run")
    ap.add_argument("--passes", type=int, default=20)
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--cap", type=int, default=None, help="dense iteration cap (default CAPS / DEFAULT_CAP)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    res = []
    print(f"load average {os.getloadavg()}")
    for w in a.which:
        acc = accuracy(w, a.steps, kind=a.kind, cap=a.cap)
        Y, R = acc.pop("Y"), acc.pop("R")
        print(json.dumps(acc))
        row = {"accuracy": acc}
        if not a.no_timing:
            rows = timing(w, Y, R, a.passes, None if a.out is None else os.path.join(a.out, f"{w}_{a.kind}"),
                          cap=a.cap)
            for r in rows:
                print(json.dumps({k: v for k, v in r.items() if k != "pkg"}))
            row["timing"] = rows
        res.append(row)
    print(f"load average {os.getloadavg()}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
