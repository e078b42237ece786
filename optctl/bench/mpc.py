"""Benchmark of the MPC formulations: Python step time, QP iterations, warm vs cold.

Every variant runs in closed loop on its own design model (the masked outer-loop model
of six legs, or the seed-001 cylinder) along a seed-001-style heave reference; the
wall time of each ``controller.step`` call is recorded with ``time.perf_counter``.
Reported per variant: median and p99 step time [us], median / mean QP iterations,
status counts; and the RTI closed-loop cost relative to the converged IPOPT NMPC.

Usage: ``optctl bench mpc [--steps N] [--quick] [--json PATH]``.

``optctl bench mpc --stress [TARGET ...] [--passes K]`` instead times generated C
packages on their saturating stress run (:func:`run_stress`: median, p99, p99.9, max,
the same without preempted steps, worst iteration count, fallbacks and cap hits).
Numbers depend on the machine load (2 shared cores here): compare within one run.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Callable

import numpy as np

__all__ = ["DESCRIPTION", "main", "run", "run_stress", "time_packages"]

DESCRIPTION = "MPC variants: us per step (median, p99) in Python, QP iterations, warm vs cold, RTI vs IPOPT"

DT = 0.002  # [s] 500 Hz
N_LEGS = 6


def _masked_setup(N: int):
    from optctl.mpc.linear import masked_actuator_model

    n = N_LEGS
    mdl = masked_actuator_model(120.0, 30.0, DT, n=n)  # zju6dof: ~120 kg per leg
    C = mdl["C"]
    common = dict(
        dt_s=DT, N=N, Q=1e6 * C.T @ C + np.diag([0.0, 1e2, 1e-10] * n), R=1e-6 * np.eye(n), C=C,
        E=mdl["E"], x_lb=[-0.24, -np.inf, -4.3e4] * n, x_ub=[0.24, np.inf, 4.3e4] * n,
        u_lb=-4.3e4, u_ub=4.3e4, du_lb=-2e6, du_ub=2e6, x_scale=[0.01, 0.1, 1e4] * n,
        u_scale=[1e4] * n, soft_x=[True, False, False] * n, soft_weight=(1e9, 1e7), preview=True,
    )
    return mdl, common


def _masked_loop(ctrl, mdl, steps: int, y_fn: Callable | None = None, N: int | None = None):
    n = N_LEGS
    N = ctrl.N if N is None else N
    x = np.zeros(3 * n)
    d_true = np.full(n, 1250.0)  # [N] per-leg load
    phase = np.arange(n) * 0.3
    y0 = np.r_[x, d_true] if y_fn is None else y_fn(x, d_true)
    s = ctrl.initial_state(y0)
    t_us, its, sts = [], [], []
    for k in range(steps):
        tt = (k + np.arange(N + 1))[:, None] * DT
        r = (0.05 * np.sin(2 * np.pi * 0.6 * tt + phase[None, :])).ravel()
        y = np.r_[x, d_true] if y_fn is None else y_fn(x, d_true)
        t0 = time.perf_counter()
        u, s, info = ctrl.step(s, y, r)
        t_us.append((time.perf_counter() - t0) * 1e6)
        its.append(info.diag[0])
        sts.append(info.status)
        x = mdl["A"] @ x + mdl["B"] @ u + mdl["E"] @ d_true
    return np.array(t_us), np.array(its), np.array(sts)


def _cyl_loop(ctrl, steps: int, amp_m: float = 0.05, f_Hz: float = 0.6):
    from optctl.models.hydraulics import equilibrium_pressures
    from optctl.mpc.nonlinear import cylinder_ode, rk4_map

    Fd = 1250.0
    plant = rk4_map(cylinder_ode(ctrl.cyl, ctrl.m_kg, friction="viscous", air_release=True), DT, 10)
    P1, P2 = equilibrium_pressures(Fd, ctrl.cyl)
    X = np.array([0.25, 0.0, P1, P2])
    s = ctrl.initial_state()
    t_us, its, sts = [], [], []
    J, u_prev = 0.0, 0.0
    N = ctrl.N
    for k in range(steps):
        r = 0.25 + amp_m * np.sin(2 * np.pi * f_Hz * (k + np.arange(N + 1)) * DT)
        t0 = time.perf_counter()
        u, s, info = ctrl.step(s, np.r_[X, Fd], r)
        t_us.append((time.perf_counter() - t0) * 1e6)
        its.append(info.diag[0])
        sts.append(info.status)
        J += ctrl.stage_cost(X, u[0], u_prev, r[0], (r[1] - r[0]) / DT)
        u_prev = u[0]
        X = np.asarray(plant(X, u[0], Fd)).ravel()
    return np.array(t_us), np.array(its), np.array(sts), J


def _row(name, t_us, its, sts, **extra):
    vals, counts = np.unique(sts, return_counts=True)
    row = {
        "variant": name,
        "steps": int(len(t_us)),
        "step_us_median": float(np.median(t_us)),
        "step_us_p99": float(np.percentile(t_us, 99)),
        "qp_iters_median": float(np.median(its)),
        "qp_iters_mean": float(np.mean(its)),
        "status_counts": {int(v): int(c) for v, c in zip(vals, counts)},
    }
    row.update(extra)
    return row


def run(steps: int = 300, quick: bool = False) -> list[dict]:
    """Run every variant; returns one result row per variant."""
    from optctl.models.hydraulics import load_cylinder
    from optctl.mpc.crosscoupled import CrossCoupledMPC
    from optctl.mpc.linear import LinearMPC, masked_actuator_model
    from optctl.mpc.nonlinear import HydraulicNMPC
    from optctl.mpc.offset_free import OffsetFreeMPC

    rows: list[dict] = []
    N = 20
    mdl, common = _masked_setup(N)
    # double integrator, N = 20, T = 0.05 s (the issue's reference point: acados RTI 50 us, ...)
    Td = 0.05
    Ad = np.array([[1.0, Td], [0.0, 1.0]])
    Bd = np.array([[0.5 * Td**2], [Td]])
    for warm in (True, False):
        di = LinearMPC(Ad, Bd, dt_s=Td, N=20, Q=np.diag([10.0, 1.0]), R=np.eye(1) * 0.1, u_lb=-1.0, u_ub=1.0,
                       x_lb=[-1.0, -0.5], x_ub=[1.0, 0.5], warm_start=warm, name="double-integrator")
        x = np.array([0.8, 0.0])
        s = di.initial_state()
        t_us, its, sts = [], [], []
        for k in range(steps):
            t0 = time.perf_counter()
            u, s, info = di.step(s, x, np.zeros(2))
            t_us.append((time.perf_counter() - t0) * 1e6)
            its.append(info.diag[0])
            sts.append(info.status)
            x = Ad @ x + Bd @ u
            if k % 40 == 39:  # re-excite: jump to the other side
                x = np.array([-0.8 * np.sign(x[0] + 1e-9), 0.0])
        rows.append(_row(f"double-integrator N=20 osqp {'warm' if warm else 'cold'}", *map(np.array, (t_us, its, sts))))
    # masked six-leg linear MPC, OSQP warm / cold
    for warm in (True, False):
        c = LinearMPC(mdl["A"], mdl["B"], warm_start=warm, **common)
        rows.append(_row(f"linear 6-leg N={N} osqp {'warm' if warm else 'cold'}", *_masked_loop(c, mdl, steps)))
    # the same QP as one casadi.Function (qrqp): CasADi VM and generated C
    c = LinearMPC(mdl["A"], mdl["B"], **common)
    law = c.casadi_law()
    rows.append(_row(f"linear 6-leg N={N} casadi qrqp (VM)", *_masked_loop(law, mdl, max(50, steps // 2), N=N)))
    try:
        fast = law.compiled()
        rows.append(_row(f"linear 6-leg N={N} casadi qrqp (generated C)", *_masked_loop(fast, mdl, steps, N=N)))
    except Exception as exc:  # noqa: BLE001 - no compiler: report, keep benchmarking
        print(f"generated-C qrqp row skipped: {exc}")
    # other backends through qpsolvers (dense active set), fewer steps
    for be in ("daqp", "quadprog") if not quick else ("daqp",):
        c = LinearMPC(mdl["A"], mdl["B"], backend=be, **common)
        rows.append(_row(f"linear 6-leg N={N} {be} (qpsolvers)", *_masked_loop(c, mdl, max(50, steps // 4))))
    # cross-coupled, time-varying T (Px update each step) and nominal T
    for Tu in ("reference", "nominal"):
        c = CrossCoupledMPC(mdl["A"], mdl["B"], W_sync=1e8, q0_m=1.6971, T_update=Tu, **common)
        rows.append(_row(f"crosscoupled 6-leg N={N} T={Tu}", *_masked_loop(c, mdl, steps)))
    # offset-free: DOB-style measured estimate (here the true load) and internal estimator
    c = OffsetFreeMPC(mdl["A"], mdl["B"], estimator="measured", **common)
    rows.append(_row(f"offset-free 6-leg N={N} measured d", *_masked_loop(c, mdl, steps)))
    c = OffsetFreeMPC(mdl["A"], mdl["B"], estimator="internal", **common)
    rows.append(_row(f"offset-free 6-leg N={N} internal d", *_masked_loop(c, mdl, steps, y_fn=lambda x, d: x)))
    # allocation-aware MPC, 8-actuator table (4 vertical, 2 x, 2 y), gravity wrench measured
    from optctl.mpc.linear import AllocationAwareMPC

    a = 0.8
    Rj = np.array([[a, a, 0], [-a, a, 0], [-a, -a, 0], [a, -a, 0], [0, a, 0], [0, -a, 0], [a, 0, 0], [-a, 0, 0]])
    Uj = np.array([[0, 0, 1]] * 4 + [[1, 0, 0]] * 2 + [[0, 1, 0]] * 2, float)
    J8 = np.hstack([Uj, np.cross(Rj, Uj)])
    wg = np.array([0, 0, 700 * 9.81, 0, 0, 0])
    c = AllocationAwareMPC([700.0] * 3 + [100.0] * 3, J8, 30.0, dt_s=DT, N=N, q_X=[1e6] * 3 + [1e5] * 3,
                           q_Xdot=1e2, W_internal=1e-4, r_force=1e-8, f_lb=-2e4, f_ub=2e4, df_max=2e6,
                           x_scale=[0.01] * 6 + [0.1] * 6 + [1e3] * 8, u_scale=[1e3] * 8, preview=True)
    x = np.zeros(20)
    x[12:] = np.linalg.pinv(J8.T) @ wg
    s = c.initial_state(np.r_[x, wg])
    t_us, its, sts = [], [], []
    for k in range(steps):
        tt = (k + np.arange(N + 1))[:, None] * DT
        r = (0.01 * np.sin(2 * np.pi * 0.6 * tt + np.arange(6)[None, :])).ravel()
        t0 = time.perf_counter()
        u, s, info = c.step(s, np.r_[x, wg], r)
        t_us.append((time.perf_counter() - t0) * 1e6)
        its.append(info.diag[0])
        sts.append(info.status)
        x = c.model["A"] @ x + c.model["B"] @ u + c.model["E"] @ wg
    rows.append(_row(f"allocation-aware 8-actuator N={N}", *map(np.array, (t_us, its, sts))))
    # nonlinear MPC on one cylinder: RTI (warm duals) vs IPOPT, two references
    cyl = load_cylinder("zju6dof")
    for amp, f in ((0.05, 0.6), (0.1, 3.0)):
        costs = {}
        for solver in ("rti", "ipopt"):
            n_steps = steps if solver == "rti" else max(50, steps // (4 if quick else 2))
            c = HydraulicNMPC(cyl, m_kg=120.0, dt_s=DT, N=20, solver=solver, preview=True)
            t_us, its, sts, J = _cyl_loop(c, n_steps, amp, f)
            if solver == "ipopt":
                c_rti = HydraulicNMPC(cyl, m_kg=120.0, dt_s=DT, N=20, solver="rti", preview=True)
                J_rti = _cyl_loop(c_rti, n_steps, amp, f)[3]
                costs = {"closed_loop_cost": J, "rti_cost_same_steps": J_rti, "rti_over_ipopt": J_rti / J}
            rows.append(_row(f"nmpc cylinder N=20 {solver} ({amp * 1e3:.0f} mm, {f} Hz)", t_us, its, sts,
                             **(costs if solver == "ipopt" else {"closed_loop_cost": J})))
        # the split RTI on the condensed dense QP (the nmpc_rti target's law; Python form:
        # CasADi VM phases around the generated C QP)
        from optctl.codegen.nmpc_dense import DenseRTILaw

        c = DenseRTILaw(HydraulicNMPC(cyl, m_kg=120.0, dt_s=DT, N=20, solver="rti", preview=True))
        t_us, its, sts, J = _cyl_loop(c, steps, amp, f)
        rows.append(_row(f"nmpc cylinder N=20 dense split RTI, Python form ({amp * 1e3:.0f} mm, {f} Hz)", t_us, its,
                         sts, closed_loop_cost=J))
        if amp < 0.1:  # RTI with the QP data and integrator as generated C
            c = HydraulicNMPC(cyl, m_kg=120.0, dt_s=DT, N=20, solver="rti", preview=True, compiled=True)
            t_us, its, sts, J = _cyl_loop(c, steps, amp, f)
            rows.append(_row(f"nmpc cylinder N=20 rti compiled-C data ({amp * 1e3:.0f} mm, {f} Hz)", t_us, its,
                             sts, closed_loop_cost=J))
    return rows


_STRESS_C = r"""/* optctl bench mpc --stress: the generated packages' @P@_step timed in C, interleaved
 * step by step (order rotated every step), each along its own recorded stress run,
 * restarting from its reset state every pass. Per step: clock_gettime(CLOCK_MONOTONIC)
 * and getrusage's involuntary context switches (a step that was preempted is marked). */
#define _POSIX_C_SOURCE 199309L
#define _DEFAULT_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <sys/resource.h>
@INCLUDES@
static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}
static long nivcsw(void) {
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    return ru.ru_nivcsw;
}
int main(int argc, char **argv) {
    long passes = argc > 1 ? atol(argv[1]) : 20, pass, row, j;
    int np = @NPKG@;
@DECLS@
    for (pass = 0; pass < passes; ++pass) {
@RESET@
        for (row = 0; row < @ROWS@; ++row) {
            for (j = 0; j < np; ++j) {
                int which = (int)((row + pass + j) % np);
                double t0, t1;
                long c0, c1;
@STEP@
            }
        }
    }
@DUMP@
    return 0;
}
"""


def _stress_harness(pkgs: list[tuple[str, int]], passes: int) -> str:
    """C text of the interleaved timing harness for packages ``[(prefix, td_n)]``."""
    inc, decl, reset, step, dump = [], [], [], [], []
    rows = max(n for _, n in pkgs)
    for i, (P, n) in enumerate(pkgs):
        U = P.upper()
        inc.append(f'#include "{P}.h"\n#include "{P}_testdata.h"')
        decl.append(f"    static {P}_ws ws{i};\n    {P}_info info{i};\n    double u{i}[{U}_ALLOC({U}_NU)];\n"
                    f"    static double tm{i}[{passes * n}], it{i}[{passes * n}], q{i}[{passes * n}];\n"
                    f"    static int sw{i}[{passes * n}], st{i}[{passes * n}];\n"
                    f"    {P}_init(&ws{i}, NULL);\n    {P}_set_params(&ws{i}, {P}_td_p);")
        reset.append(f"        {P}_set_state(&ws{i}, {P}_td_x0);")
        step.append(f"                if (which == {i} && row < {n}) {{\n"
                    f"                    long k = pass * {n} + row;\n"
                    f"                    c0 = nivcsw(); t0 = now_ns();\n"
                    f"                    {P}_step(&ws{i}, &{P}_td_y[row * {U}_NY], &{P}_td_r[row * {U}_NR], u{i}, &info{i});\n"
                    f"                    t1 = now_ns(); c1 = nivcsw();\n"
                    f"                    tm{i}[k] = t1 - t0; sw{i}[k] = c1 != c0; st{i}[k] = info{i}.status;\n"
                    f"                    it{i}[k] = {U}_NDIAG > 0 ? info{i}.diag[0] : 0.0;\n"
                    f"                    q{i}[k] = {U}_NDIAG > 2 ? info{i}.diag[2] : 0.0;\n"
                    f"                }}")
        dump.append(f'    for (j = 0; j < passes * {n}; ++j) printf("{i} %ld %.1f %d %d %.17g %.17g\\n", '
                    f"j % {n}, tm{i}[j], sw{i}[j], st{i}[j], it{i}[j], q{i}[j]);")
    return (_STRESS_C.replace("@INCLUDES@", "\n".join(inc)).replace("@NPKG@", str(len(pkgs)))
            .replace("@DECLS@", "\n".join(decl)).replace("@RESET@", "\n".join(reset))
            .replace("@ROWS@", str(rows)).replace("@STEP@", "\n".join(step)).replace("@DUMP@", "\n".join(dump)))


def time_packages(pkgs, passes: int, tmp, stem: str, make_args: tuple[str, ...] = ()):
    """Build generated packages' static libraries and time them in one C process.

    ``pkgs``: ``[(prefix, package folder)]``; each is built with ``make lib<prefix>.a``
    (plus ``make_args``), then :func:`_stress_harness` runs all of them interleaved step
    by step, ``passes`` passes over their replay data. Returns ``(built, a)``:
    ``built = [(prefix, replay steps, folder)]`` and ``a`` the harness's rows
    ``[package index, step, ns, involuntary switches, status, diag0, diag2]``.
    """
    import re
    import shutil
    import subprocess

    built = []
    for name, d in pkgs:
        r = subprocess.run(["make", "-s", "-C", str(d), f"lib{name}.a", *make_args], capture_output=True,
                           text=True, timeout=1800)
        if r.returncode != 0:
            raise RuntimeError(f"building {name} failed:\n{r.stderr[-2000:]}")
        tdn = int(re.search(r"#define \w+_TD_N (\d+)", (d / f"{name}_testdata.h").read_text()).group(1))
        built.append((name, tdn, d))
    src = tmp / f"{stem}.c"
    src.write_text(_stress_harness([(n, t) for n, t, _ in built], passes))
    cmd = [shutil.which("cc") or "cc", "-std=c99", "-O2", str(src)]
    for name, _, d in built:
        cmd += ["-I", str(d), str(d / f"{name}_testdata.c"), str(d / f"lib{name}.a")]
    cmd += ["-lm", "-o", str(tmp / stem)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"compiling the stress harness failed:\n{r.stderr[-2000:]}")
    out = subprocess.run([str(tmp / stem), str(int(passes))], capture_output=True, text=True,
                         timeout=3600).stdout
    a = np.array([[float(v) for v in ln.split()] for ln in out.splitlines() if ln.strip()])
    return built, a


def run_stress(targets: tuple[str, ...] = ("mpc20_leg", "mpc20_leg_qrqp"), passes: int = 20,
               out_dir: str | None = None) -> list[dict]:
    r"""Worst-case timing of generated MPC packages on their saturating stress run.

    Each target's package (``optctl.codegen.package.generate``; its replay trajectory is
    the stress run of :func:`optctl.codegen.mpc_dense.stress_closed_loop` for
    ``mpc20_leg`` / ``mpc20_leg_qrqp`` / ``mpc20``) is built at ``-O2`` and all are timed
    in one C process, interleaved step by step, ``passes`` passes over the recorded run.
    Per target: median, p99, p99.9 and max step time [us]; p99 and max without the steps
    that suffered an involuntary context switch (``getrusage``); ``max_rowmin_us`` = the
    largest over the run's steps of that step's fastest pass (the step's own cost, free of
    preemption by the other jobs on the machine); the worst iteration count (``diag[0]``),
    FALLBACK steps, iteration-cap steps (``diag[2] == 2``) and step-budget steps
    (``diag[2] == 3``, the dense MPC's per-step budget over its blocks) per pass.
    """
    import tempfile
    from pathlib import Path

    from optctl.codegen import package as pkg

    tmp = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="optctl_stress_"))
    built, a = time_packages([(name, pkg.generate(name, tmp / name)) for name in targets], passes, tmp,
                             "stress_bench")
    rows = []
    for i, (name, tdn, _) in enumerate(built):
        b = a[a[:, 0] == i]
        t_us = b[:, 2] / 1e3
        sw = b[:, 3] > 0
        rowmin = np.array([t_us[b[:, 1] == k].min() for k in range(tdn)])
        calm = t_us[~sw] if np.any(~sw) else t_us
        rows.append({
            "target": name, "steps": int(len(b)), "passes": int(passes),
            "median_us": float(np.median(t_us)), "p99_us": float(np.percentile(t_us, 99)),
            "p999_us": float(np.percentile(t_us, 99.9)), "max_us": float(t_us.max()),
            "p99_noswitch_us": float(np.percentile(calm, 99)), "max_noswitch_us": float(calm.max()),
            "switched_steps": int(sw.sum()), "max_rowmin_us": float(rowmin.max()),
            "worst_row": int(np.argmax(rowmin)), "worst_iter": float(b[:, 5].max()),
            "fallback_per_pass": int(np.sum(b[:, 4] == 4)) // int(passes),
            "cap_per_pass": int(np.sum(b[:, 6] == 2)) // int(passes),
            "budget_per_pass": int(np.sum(b[:, 6] == 3)) // int(passes),
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="optctl bench mpc", description=DESCRIPTION)
    ap.add_argument("--steps", type=int, default=300, help="closed-loop steps per variant")
    ap.add_argument("--quick", action="store_true", help="fewer steps for slow backends")
    ap.add_argument("--json", type=str, default=None, help="also write the rows to this JSON file")
    ap.add_argument("--stress", nargs="*", default=None, metavar="TARGET",
                    help="instead: worst-case C timing of generated packages on their stress run "
                         "(default mpc20_leg mpc20_leg_qrqp), interleaved in one process")
    ap.add_argument("--passes", type=int, default=20, help="--stress: passes over each recorded run")
    ap.add_argument("--out", type=str, default=None, help="--stress: folder for the packages")
    a = ap.parse_args(argv)
    if a.stress is not None:
        rows = run_stress(tuple(a.stress) or ("mpc20_leg", "mpc20_leg_qrqp"), a.passes, a.out)
        keys = ("median_us", "p99_us", "p999_us", "max_us", "p99_noswitch_us", "max_noswitch_us", "max_rowmin_us")
        print(f"{'target':18s} " + " ".join(f"{k[:-3]:>15s}" for k in keys) + "  worst_iter fallback/pass cap/pass budget/pass")
        for r in rows:
            print(f"{r['target']:18s} " + " ".join(f"{r[k]:15.1f}" for k in keys)
                  + f"  {r['worst_iter']:10.0f} {r['fallback_per_pass']:13d} {r['cap_per_pass']:9d}"
                  f" {r['budget_per_pass']:12d}")
        if a.json:
            with open(a.json, "w") as fh:
                json.dump(rows, fh, indent=2)
        return 0
    rows = run(a.steps, a.quick)
    print(f"{'variant':52s} {'med us':>9s} {'p99 us':>9s} {'it med':>7s} {'it mean':>8s}  status")
    for r in rows:
        print(f"{r['variant']:52s} {r['step_us_median']:9.0f} {r['step_us_p99']:9.0f} "
              f"{r['qp_iters_median']:7.0f} {r['qp_iters_mean']:8.1f}  {r['status_counts']}"
              + (f"  J_rti/J_ipopt = {r['rti_over_ipopt']:.4f}" if "rti_over_ipopt" in r else ""))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
