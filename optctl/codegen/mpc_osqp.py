r"""OSQP embedded C for the linear MPC QP (:class:`optctl.mpc.linear.LinearMPC`).

The sparse MPC QP of :mod:`optctl.mpc.qp`,

.. math::

    \min_z \tfrac12 z^T P z + q^T z \quad\text{s.t.}\quad l \le A z \le u,

keeps ``P`` and ``A`` fixed for a constant model and weights, and only the vectors
``q`` (targets), ``l, u`` (initial state, disturbance, bounds, previous input) change
from step to step. So the embedded solver is generated with
``parameters='vectors'`` (OSQP embedded mode 1: no refactorisation at run time, the
KKT factor is computed once at generation time and stored as static data).

Embedded mode has no adaptive step size, so :math:`\rho` is fixed at generation
time. :func:`embedded_rho` takes the median of the step sizes the Python solver
(adaptive, ``optctl.mpc.qp.DEFAULT_OSQP_SETTINGS``) settles on along a recorded
closed loop: the value the adaptive rule itself finds for this problem family.

Rho sweep (recorded, 200-step loop of :func:`platform_mpc`, warm-started): mean
iterations 24.8 / 24.6 / 24.8 / 27 / 49 / 94 for rho = 0.02 / 0.05 / 0.1 / 0.2 / 0.5 / 1
(one leg), 36 / 25 / 26 / 32 / 60 / 117 (six legs); the adaptive median (0.1) sits in
the flat optimum. Cost scaling: OSQP computes it from ``q`` at setup and keeps it on
updates, so the package is set up with the first QP of the recorded loop, exactly as
the Python MPC's solver; then C and Python iterate identically (agreement to
rounding). Measured (``optctl bench codegen --mpc``, loaded 2-core machine): horizon
20, one leg (83 variables, 142 rows) 72 µs median / 172 µs p99, 25 iterations; six
legs (498 / 852) 459 µs / 842 µs; the Python OSQP call on the same data 85 / 419 µs
-- per-iteration cost (~2.9 µs for one leg) dominates, embedded C removes only the
Python overhead. The 50 µs goal is not reached with sparse OSQP at this accuracy
(eps 1e-5); a condensed dense active-set solver would be the next step.

Package layout (``generate_mpc_qp(mpc, out_dir, prefix, rho, seq)``)::

    <prefix>_qp.h / .c   wrapper: status enum + status_str, NaN/range/bound checks, warm
                         start, bounded iterations, caller-owned memory ``<prefix>_qp_ws``
                         (strict C99, -Wall -Wextra -Werror -pedantic)
    osqp/                OSQP 1.x embedded sources (vendored; edited where they warned, so
                         they build under the same strict flags: :data:`_VENDOR_EDITS`),
                         the re-entrant workspace ``<prefix>_workspace.c`` (constant KKT
                         factor and data; :func:`_reentrant_workspace`),
                         ``<prefix>_osqp_names.h`` renaming OSQP's symbols (below)
    main.c               example: one solve of the first recorded QP, printed
    test_<prefix>.c      C replay test (``make test``, ctest)
    fuzz_<prefix>.c      random/adversarial inputs under ASan+UBSan (``make fuzz``)
    bench_<prefix>.c     C timing of <prefix>_qp_solve along a recorded QP sequence
    <prefix>_seq.bin     recorded QP data + warm starts (layout: :func:`write_sequence`)
    <prefix>_ref.bin     the Python OSQP status, iterations and solution per step
    Makefile             ``make`` (static lib + example), ``make test``, ``make fuzz`` /
                         ``make sanitize`` (FUZZ_N=100000), ``make shared``, ``make bench``
    CMakeLists.txt       library (OSQP objects with their own flags), example, ctest test

Test tolerance (``make test``): every step's status equal to the Python one, and
:math:`\max_i |z_i - z^{ref}_i| \le 10\,(\epsilon_{abs} + \epsilon_{rel}
\max(1, \|z^{ref}\|_\infty))` in the scaled QP variables (1e-4 for eps = 1e-5): a
bound any OSQP build stopping on the same residual test meets; measured here (same
ADMM iteration in C and Python) 4.7e-13 (1 leg) and 7.0e-13 (6 legs).

Bad input (documented in the header): NaN anywhere or Inf in ``q``/warm start ->
-1; magnitudes beyond 1e20 (except "no bound" :math:`l \le -10^{30}`,
:math:`u \ge 10^{30}`) -> -2; ``l > u`` -> -5; infeasible or non-finite iterate -> -3;
outputs are then the warm start if finite, else zeros -- never NaN.

Symbols: every external symbol of the library starts with ``<prefix>_``, OSQP's
too, so several OSQP-based packages link into one binary. OSQP names its workspace
globals with the prefix; its own functions and tables (``osqp_solve``,
``QDLDL_factor``, ``csc_Axpy``, ``OSQP_STATUS_MESSAGE``, ...) are renamed by the
generated header ``osqp/<prefix>_osqp_names.h`` (``#define osqp_solve
<prefix>_osqp_solve``, one line per symbol): :func:`osqp_global_symbols` compiles the
vendored sources once at generation time and lists their external defined symbols
with ``nm -g --defined-only`` (sorted, cached by content hash), the Makefile and
CMakeLists.txt force-include the header (``-include``; ``/FI`` for MSVC) into every
OSQP translation unit, and the wrapper includes it before ``osqp.h``; code calling
OSQP's API directly must include it first as well. Undefined references (libc:
``memset``, ...) are untouched, unlike ``objcopy --prefix-symbols``. Generation thus
needs a C compiler and GNU/LLVM ``nm``. Checked by ``tests/test_osqp_prefix.py``
(two packages, ``nm``, one program linking both whole archives).

Memory (vectors mode): OSQP generates its embedded workspace as file-scope statics
(one solver per prefix). :func:`_reentrant_workspace` rewrites it: what OSQP never
writes after generation (``P``, ``A``, the KKT factor, rho, scaling, settings) stays
``static const``; every mutable array (iterates, scaled ``q, l, u``, KKT solve
scratch, solution) is a slice of the caller's ``<prefix>_qp_ws`` (``<PREFIX>_QP_SZ_W``
doubles, with the wrapper's clamped bounds), and OSQP's structures are rebuilt around
it on the stack of each call (about 1.3 kB). No writable static data remains (``nm``:
no ``b/B/d/D`` symbol), so separate memories solve concurrently (re-entrant, one per
thread or RTOS task); the law packages put it into their workspace's ``w``. 'matrices'
mode (:func:`generate_qp_matrices`, a bench artifact) keeps OSQP's static workspace,
as its header says. The generated workspace carries no timestamp (OSQP's header line
is removed) so regeneration is byte-identical.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from optctl.codegen import mpc_osqp_templates as T
from optctl.codegen.cache import (
    cache_subdir,
    check_library,
    compiler_identity,
    find_compiler,
    private_build_dir,
    publish_file,
    publish_text,
    read_verified_text,
    verified,
)
from optctl.exceptions import CodegenError

__all__ = [
    "EMBEDDED_SETTINGS",
    "record_qp_sequence",
    "embedded_rho",
    "generate_mpc_qp",
    "EmbeddedQP",
    "platform_mpc",
    "platform_mpc_kwargs",
    "use_embedded",
    "generate_qp_matrices",
    "alloc_qp_sequence",
    "STATUS",
    "status_code",
    "write_sequence",
    "fuzz_mpc_qp",
    "fuzz_mpc_target",
    "osqp_global_symbols",
]

#: OSQP settings of the embedded solver (rho is set by :func:`embedded_rho`).
EMBEDDED_SETTINGS: dict = {
    "verbose": False,
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "max_iter": 400,  # bounded: status MAX_ITER with the last iterate beyond this
    "polishing": False,
    "adaptive_rho": False,
    "check_termination": 5,
    "warm_starting": True,
    "scaling": 10,
}

#: Status codes of the generated wrapper (``<prefix>_qp.h``).
STATUS = {"OK": 0, "INACCURATE": 2, "MAX_ITER": 3, "E_NONFINITE": -1, "E_RANGE": -2, "E_SOLVER": -3,
          "E_NULL": -4, "E_BOUNDS": -5}


def status_code(py_status: str) -> int:
    """Wrapper status code of a :class:`optctl.mpc.qp.QPResult` status string."""
    return {"solved": 0, "inaccurate": 2, "max_iter": 3}.get(py_status, -3)


def platform_mpc_kwargs(N: int = 20, n: int = 6, dt_s: float = 0.002) -> tuple[dict, dict]:
    """``(model, kwargs)``: the masked model and the :class:`~optctl.mpc.linear.LinearMPC`
    arguments of :func:`platform_mpc` (for its cross-coupled / offset-free variants)."""
    from optctl.mpc.builders import leg_mpc_kwargs
    from optctl.mpc.linear import masked_actuator_model

    mdl = masked_actuator_model(500.0, 30.0, dt_s, n=n)
    # the one public recipe (optctl.mpc.builders), with this generic leg's numbers
    kw = leg_mpc_kwargs(
        n, A=mdl["A"], B=mdl["B"], E=mdl["E"], dt_s=dt_s, N=N, q_pos_per_m2=1e6, r_force_per_N2=1e-6,
        q_vel_s2_per_m2=1e2, q_force_per_N2=1e-10, stroke_lb_m=-0.22, stroke_ub_m=0.22, F_lb_N=-2e4, F_ub_N=2e4,
        u_lb_N=-2e4, u_ub_N=2e4, du_lb_N_s=-2e6, du_ub_N_s=2e6,
    )
    return mdl, kw


def platform_mpc(N: int = 20, n: int = 6, dt_s: float = 0.002):
    r"""The linear MPC of the 6-leg masked outer-loop model (:func:`optctl.mpc.linear.
    masked_actuator_model`, 500 kg per leg, inner gain 30 /s, 500 Hz), horizon ``N``:
    stroke ±0.22 m, force ±20 kN, rate ±2e6 N/s, stage weight ``1e6 q^2 + 1e2 v^2``,
    ``R = 1e-6``, scaled (0.01 m, 0.1 m/s, 1e4 N). Returns ``(mpc, model)``."""
    from optctl.mpc.linear import LinearMPC

    mdl, kw = platform_mpc_kwargs(N, n, dt_s)
    return LinearMPC(mdl["A"], mdl["B"], name=f"mpc{N}", **kw), mdl


def record_qp_sequence(mpc, mdl, steps: int = 200, seed: int = 0) -> dict[str, np.ndarray]:
    r"""Closed loop of ``mpc`` on its own model with a seeded multi-sine reference
    (±0.15 m, 0.5–3 Hz per leg) and a constant seeded load; records every QP the
    Python MPC solves: ``q, l, u`` (the step data), the warm start ``x0, y0`` it was
    given, the Python solution ``x, y``, iterations and the adapted ``rho``."""
    rng = np.random.default_rng(seed)
    n = mpc.nu
    amp = rng.uniform(0.05, 0.15, n)
    fr = rng.uniform(0.5, 3.0, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    d = rng.uniform(-3000.0, 3000.0, n)
    rec: dict[str, list] = {k: [] for k in ("q", "l", "u", "x0", "y0", "x", "y", "iters", "rho", "status")}
    qp = mpc.qp
    orig = qp.solve

    def spy(z0=None, y0=None, rho=None):
        r = orig(z0, y0, rho)
        rec["q"].append(qp.q.copy())
        rec["l"].append(qp.l.copy())
        rec["u"].append(qp.u.copy())
        rec["x0"].append(np.zeros(qp.n) if z0 is None else np.array(z0, float))
        rec["y0"].append(np.zeros(qp.m) if y0 is None else np.array(y0, float))
        rec["x"].append(r.z.copy())
        rec["y"].append(r.y.copy())
        rec["iters"].append(r.iters)
        rec["rho"].append(r.rho)
        rec["status"].append(status_code(r.status))
        return r

    qp.solve = spy
    try:
        x = np.zeros(3 * n)
        s = mpc.initial_state(np.r_[x, d])
        for k in range(steps):
            t = k * mpc.dt_s
            ref = amp * np.sin(2 * np.pi * fr * t + ph) * min(1.0, t / 0.1)
            u, s, _ = mpc.step(s, np.r_[x, d], ref)
            x = mdl["A"] @ x + mdl["B"] @ u + mdl["E"] @ d
    finally:
        del qp.solve
    return {k: np.array(v, dtype=float) for k, v in rec.items()}


def embedded_rho(seq: dict[str, np.ndarray]) -> float:
    """Median of the step sizes the adaptive Python solver used along ``seq``."""
    r = seq["rho"][np.isfinite(seq["rho"])]
    return float(np.median(r)) if r.size else 0.1


_REENTRANT_NOTE = """every mutable value of the solver (iterates, scaled q, l, u, the KKT
 * solve scratch, the solution, clamped bounds) is in the caller's @P@_qp_ws: one per
 * concurrent solve (e.g. per thread or RTOS task), no initialisation needed, never shared.
 * P, A, the KKT factor, the scaling and the settings are static const; the library has
 * no writable static data, so it is re-entrant (OSQP's structures are rebuilt around
 * ws on the stack of each call, about 1.3 kB)."""
_STATIC_NOTE = """'matrices' mode keeps OSQP's generated workspace as static data (the
 * matrices and KKT factor change every call): one solver instance per prefix, NOT
 * re-entrant; @P@_qp_ws holds only the clamped bounds."""

_WRAPPER_H = r"""/* @P@_qp.h -- embedded OSQP solver of the MPC QP "@NAME@" (optctl codegen).
 *   min 1/2 z'Pz + q'z  s.t.  l <= A z <= u,   n = @U@_N variables, m = @U@_M rows.
 * P and A are fixed (factorised at generation time, OSQP embedded mode 1); q, l, u
 * change every call. rho = @RHO@ (fixed: embedded OSQP has no adaptive rho),
 * eps_abs = eps_rel = @EPS@, at most @MAXIT@ iterations (bounded), warm start given.
 *
 * STATUS (return value of @P@_qp_solve, enum below):
 *    0 OK          solved to eps_abs/eps_rel;
 *    2 INACCURATE  OSQP "solved inaccurate": z valid, tolerance not met;
 *    3 MAX_ITER    iteration bound hit: z is the last iterate, valid but less accurate;
 *   -1 E_NONFINITE NaN in q, l, u or the warm start, or +-Inf in q or the warm start;
 *   -2 E_RANGE     |q_i| or |warm start| > @U@_BIG, l_i > @U@_BIG (incl. +Inf),
 *                  u_i < -@U@_BIG (incl. -Inf), or @U@_BIG < |l_i|, |u_i| < 1e30;
 *   -3 E_SOLVER    OSQP reported infeasibility / an error, or a non-finite iterate;
 *   -4 E_NULL      a NULL pointer argument (outputs untouched if NULL);
 *   -5 E_BOUNDS    l_i > u_i in some row.
 * NaN POLICY: on any negative status the solver is not run (or its result dropped) and
 * z, y = the warm start if that is finite, else zeros: outputs are always finite.
 * Bounds l_i <= -1e30 and u_i >= 1e30 (incl. -Inf / +Inf) mean "no bound" (clamped to
 * OSQP's infinity 1e30). No heap, no stdio (printing disabled), no recursion, every loop
 * bounded.
 * MEMORY: @REENTRANT@
 */
#ifndef @U@_QP_H
#define @U@_QP_H
#define @U@_N @NV@
#define @U@_M @MC@
#define @U@_MAX_ITER @MAXIT@
#define @U@_BIG 1e20   /* input magnitude limit (see STATUS) */
#define @U@_NPX @NPX@  /* values of P (upper triangle, CSC order); 0 = P fixed */
#define @U@_NAX @NAX@  /* values of A (CSC order); 0 = A fixed */
#define @U@_QP_SZ_W @SZW@  /* doubles of caller memory per solver instance */
/* Caller-owned solver memory (see MEMORY); needs no initialisation. */
typedef struct {
    double w[@U@_QP_SZ_W];
} @P@_qp_ws;
enum @P@_qp_status {
    @U@_QP_OK = 0,
    @U@_QP_INACCURATE = 2,
    @U@_QP_MAX_ITER = 3,
    @U@_QP_E_NONFINITE = -1,
    @U@_QP_E_RANGE = -2,
    @U@_QP_E_SOLVER = -3,
    @U@_QP_E_NULL = -4,
    @U@_QP_E_BOUNDS = -5
};
/* Solve with the memory *ws; z[N], y[M] out (must not alias the inputs); iters may be NULL. */
int @P@_qp_solve(@P@_qp_ws *ws, const double *q, const double *l, const double *u,
                 const double *z_warm, const double *y_warm, double *z, double *y, int *iters);
/* The same with the memory as a plain array w[@U@_QP_SZ_W] (e.g. a slice of a larger work array). */
int @P@_qp_solve_w(double *w, const double *q, const double *l, const double *u,
                   const double *z_warm, const double *y_warm, double *z, double *y, int *iters);
/* Name of a status code (static string). */
const char *@P@_qp_status_str(int status);
#if @U@_NPX > 0
/* 'matrices' mode: new values of P and A (same sparsity), then @P@_qp_solve; the KKT
 * matrix is refactorised (QDLDL numeric factorisation, no heap). */
int @P@_qp_solve_mat(@P@_qp_ws *ws, const double *Px, const double *Ax, const double *q,
                     const double *l, const double *u, const double *z_warm, const double *y_warm,
                     double *z, double *y, int *iters);
#endif
#endif
"""

_WRAPPER_C = r"""/* @P@_qp.c -- wrapper of the OSQP embedded solver (see @P@_qp.h). */
#include <math.h>

#include "@P@_osqp_names.h" /* OSQP's external symbols renamed @P@_* (before osqp.h) */
#include "osqp.h"
#include "@P@_workspace.h"
#include "@P@_qp.h"

#define @U@_INF 1e30

/* w = [OSQP's mutable arrays (@U@_OSQP_SZ_W) | bl (M) | bu (M): the clamped bounds] */
typedef char @P@_qp_sz_w_ok[@U@_QP_SZ_W == @U@_OSQP_SZ_W + 2 * @U@_M ? 1 : -1];

/* 1 if every v[i] is finite and |v[i]| <= BIG; 0 if some NaN/Inf; -1 if some too large */
static int @P@_check(const double *v, int n)
{
    int i, r = 1;
    for (i = 0; i < n; ++i) {
        if (isnan(v[i]) || isinf(v[i])) {
            return 0;
        }
        if (fabs(v[i]) > @U@_BIG) {
            r = -1;
        }
    }
    return r;
}

static int @P@_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (isnan(v[i]) || isinf(v[i])) {
            return 0;
        }
    }
    return 1;
}

/* z, y = warm start if finite, else zeros; returns status */
static int @P@_fallback(int status, const double *z_warm, const double *y_warm, double *z, double *y)
{
    int i, okz = @P@_finite(z_warm, @U@_N), oky = @P@_finite(y_warm, @U@_M);
    for (i = 0; i < @U@_N; ++i) {
        z[i] = okz ? z_warm[i] : 0.0;
    }
    for (i = 0; i < @U@_M; ++i) {
        y[i] = oky ? y_warm[i] : 0.0;
    }
    return status;
}

const char *@P@_qp_status_str(int status)
{
    switch (status) {
    case @U@_QP_OK: return "ok";
    case @U@_QP_INACCURATE: return "solved inaccurate";
    case @U@_QP_MAX_ITER: return "max iterations";
    case @U@_QP_E_NONFINITE: return "error: non-finite input";
    case @U@_QP_E_RANGE: return "error: input out of range";
    case @U@_QP_E_SOLVER: return "error: infeasible or solver failure";
    case @U@_QP_E_NULL: return "error: null pointer";
    case @U@_QP_E_BOUNDS: return "error: l > u";
    default: return "unknown status";
    }
}

int @P@_qp_solve(@P@_qp_ws *ws, const double *q, const double *l, const double *u,
                 const double *z_warm, const double *y_warm, double *z, double *y, int *iters)
{
    return @P@_qp_solve_w(ws != 0 ? ws->w : 0, q, l, u, z_warm, y_warm, z, y, iters);
}

int @P@_qp_solve_w(double *w, const double *q, const double *l, const double *u,
                   const double *z_warm, const double *y_warm, double *z, double *y, int *iters)
{
    int i, c, range = 0;
    OSQPInt st;
    @P@_osqp_frame frame; /* OSQP's structures for this solve, around w */
    OSQPSolver *solver;
    double *bl, *bu;
    if (iters != 0) {
        *iters = 0;
    }
    if (z == 0 || y == 0) {
        return @U@_QP_E_NULL;
    }
    if (w == 0 || q == 0 || l == 0 || u == 0 || z_warm == 0 || y_warm == 0) {
        for (i = 0; i < @U@_N; ++i) {
            z[i] = 0.0;
        }
        for (i = 0; i < @U@_M; ++i) {
            y[i] = 0.0;
        }
        return @U@_QP_E_NULL;
    }
    c = @P@_check(q, @U@_N);
    range |= c < 0;
    if (c == 0) {
        return @P@_fallback(@U@_QP_E_NONFINITE, z_warm, y_warm, z, y);
    }
    c = @P@_check(z_warm, @U@_N);
    range |= c < 0;
    if (c == 0) {
        return @P@_fallback(@U@_QP_E_NONFINITE, z_warm, y_warm, z, y);
    }
    c = @P@_check(y_warm, @U@_M);
    range |= c < 0;
    if (c == 0) {
        return @P@_fallback(@U@_QP_E_NONFINITE, z_warm, y_warm, z, y);
    }
    for (i = 0; i < @U@_M; ++i) {
        if (isnan(l[i]) || isnan(u[i])) {
            return @P@_fallback(@U@_QP_E_NONFINITE, z_warm, y_warm, z, y);
        }
        if (l[i] > @U@_BIG || u[i] < -@U@_BIG || (l[i] < -@U@_BIG && l[i] > -@U@_INF)
            || (u[i] > @U@_BIG && u[i] < @U@_INF)) {
            range = 1;
        }
    }
    if (range) {
        return @P@_fallback(@U@_QP_E_RANGE, z_warm, y_warm, z, y);
    }
    bl = w + @U@_OSQP_SZ_W;
    bu = bl + @U@_M;
    for (i = 0; i < @U@_M; ++i) {
        if (l[i] > u[i]) {
            return @P@_fallback(@U@_QP_E_BOUNDS, z_warm, y_warm, z, y);
        }
        bl[i] = l[i] < -@U@_INF ? -@U@_INF : l[i];
        bu[i] = u[i] > @U@_INF ? @U@_INF : u[i];
    }
    solver = @P@_osqp_bind(&frame, w);
    if (osqp_update_data_vec(solver, q, bl, bu) != 0 || osqp_warm_start(solver, z_warm, y_warm) != 0) {
        return @P@_fallback(@U@_QP_E_SOLVER, z_warm, y_warm, z, y);
    }
    osqp_solve(solver);
    st = solver->info->status_val;
    if (iters != 0) {
        *iters = (int)solver->info->iter;
    }
    if ((st == OSQP_SOLVED || st == OSQP_MAX_ITER_REACHED || st == OSQP_SOLVED_INACCURATE)
        && @P@_finite(solver->solution->x, @U@_N) && @P@_finite(solver->solution->y, @U@_M)) {
        for (i = 0; i < @U@_N; ++i) {
            z[i] = solver->solution->x[i];
        }
        for (i = 0; i < @U@_M; ++i) {
            y[i] = solver->solution->y[i];
        }
        return st == OSQP_SOLVED ? @U@_QP_OK : (st == OSQP_SOLVED_INACCURATE ? @U@_QP_INACCURATE
                                                                            : @U@_QP_MAX_ITER);
    }
    return @P@_fallback(@U@_QP_E_SOLVER, z_warm, y_warm, z, y);
}
#if @U@_NPX > 0
int @P@_qp_solve_mat(@P@_qp_ws *ws, const double *Px, const double *Ax, const double *q,
                     const double *l, const double *u, const double *z_warm, const double *y_warm,
                     double *z, double *y, int *iters)
{
    @P@_osqp_frame frame;
    if (iters != 0) {
        *iters = 0;
    }
    if (ws == 0 || Px == 0 || Ax == 0 || z == 0 || y == 0 || z_warm == 0 || y_warm == 0) {
        return @U@_QP_E_NULL;
    }
    if (!@P@_finite(Px, @U@_NPX) || !@P@_finite(Ax, @U@_NAX)) {
        return @P@_fallback(@U@_QP_E_NONFINITE, z_warm, y_warm, z, y);
    }
    if (osqp_update_data_mat(@P@_osqp_bind(&frame, ws->w), Px, 0, @U@_NPX, Ax, 0, @U@_NAX) != 0) {
        return @P@_fallback(@U@_QP_E_SOLVER, z_warm, y_warm, z, y);
    }
    return @P@_qp_solve(ws, q, l, u, z_warm, y_warm, z, y, iters);
}
#endif
"""

_BENCH_C = r"""/* bench_@P@.c -- times @P@_qp_solve in C over a recorded QP sequence (binary file
 * @P@_seq.bin: int32 steps, n, m; then per step [Px Ax] q[n] l[m] u[m] z0[n] y0[m] as doubles),
 * cycled for argv[1] solves; prints one JSON line. Not part of the library. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "@P@_qp.h"

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    long n_solve = argc > 1 ? atol(argv[1]) : 100000L;
    const char *path = argc > 2 ? argv[2] : "@P@_seq.bin";
    FILE *f = fopen(path, "rb");
    int hdr[3];
    long rec, k;
    double *data, *t, *iters;
    static double z[@U@_N], y[@U@_M];
    static @P@_qp_ws ws;
    double sum_it = 0.0;
    int it = 0, st, n_bad = 0;
    if (f == NULL || fread(hdr, sizeof(int), 3, f) != 3 || hdr[1] != @U@_N || hdr[2] != @U@_M) {
        printf("{\"error\": \"cannot read %s\"}\n", path);
        return 1;
    }
    rec = 2L * @U@_N + 3L * @U@_M + @U@_NPX + @U@_NAX;
    data = malloc(sizeof(double) * (size_t)(rec * hdr[0]));
    t = malloc(sizeof(double) * (size_t)n_solve);
    iters = malloc(sizeof(double) * (size_t)n_solve);
    if (data == NULL || t == NULL || iters == NULL
        || fread(data, sizeof(double), (size_t)(rec * hdr[0]), f) != (size_t)(rec * hdr[0])) {
        printf("{\"error\": \"short read\"}\n");
        return 1;
    }
    fclose(f);
    for (k = 0; k < n_solve; ++k) {
        const double *r = data + (k % hdr[0]) * rec + @U@_NPX + @U@_NAX;
        double t0 = now_ns();
#if @U@_NPX > 0
        st = @P@_qp_solve_mat(&ws, r - @U@_NPX - @U@_NAX, r - @U@_NAX, r, r + @U@_N, r + @U@_N + @U@_M,
                              r + @U@_N + 2 * @U@_M, r + 2 * @U@_N + 2 * @U@_M, z, y, &it);
#else
        st = @P@_qp_solve(&ws, r, r + @U@_N, r + @U@_N + @U@_M, r + @U@_N + 2 * @U@_M,
                          r + 2 * @U@_N + 2 * @U@_M, z, y, &it);
#endif
        t[k] = now_ns() - t0;
        iters[k] = (double)it;
        sum_it += it;
        n_bad += st != 0;
    }
    qsort(t, (size_t)n_solve, sizeof(double), cmp);
    qsort(iters, (size_t)n_solve, sizeof(double), cmp);
    printf("{\"prefix\": \"@P@\", \"n\": %ld, \"median_ns\": %.1f, \"p99_ns\": %.1f, \"max_ns\": %.1f, "
           "\"iters_median\": %.0f, \"iters_p99\": %.0f, \"iters_mean\": %.2f, \"not_solved\": %d}\n",
           n_solve, t[n_solve / 2], t[(long)(0.99 * (double)n_solve)], t[n_solve - 1],
           iters[n_solve / 2], iters[(long)(0.99 * (double)n_solve)], sum_it / (double)n_solve, n_bad);
    free(data);
    free(t);
    free(iters);
    return 0;
}
"""

_MAKEFILE = r"""# Makefile -- OSQP embedded MPC QP "@P@" (optctl codegen).
#   make         lib@P@.a (wrapper: strict flags; vendored OSQP in osqp/: its own flags)
#   make shared  lib@P@.so (ctypes)
#   make bench   C timing over @P@_seq.bin
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
# 'matrices' mode (a bench artifact) compiles OSQP's own generated static workspace,
# whose CSC initialisers leave out the 'owned' field (-Wmissing-field-initializers)
OSQP_FLAGS = -std=c99 -O2 -Wall -Wextra -Werror -pedantic -Wno-missing-field-initializers
INC = -Iosqp -Iosqp/inc/public -Iosqp/inc/private
# OSQP's external symbols renamed @P@_* (the wrapper includes the header itself)
NAMES_H = osqp/@P@_osqp_names.h
NAMES = -include $(NAMES_H)
OSQP_SRCS = $(sort $(wildcard osqp/src/*.c)) osqp/@P@_workspace.c
OSQP_OBJS = $(OSQP_SRCS:.c=.o)

all: lib@P@.a

osqp/%.o: osqp/%.c $(NAMES_H)
	$(CC) $(OSQP_FLAGS) -fPIC $(INC) $(NAMES) -c $< -o $@

@P@_qp.o: @P@_qp.c @P@_qp.h $(NAMES_H)
	$(CC) $(CFLAGS) -fPIC $(INC) -c @P@_qp.c -o $@

lib@P@.a: @P@_qp.o $(OSQP_OBJS)
	ar rcs $@ @P@_qp.o $(OSQP_OBJS)

shared: lib@P@.so

lib@P@.so: @P@_qp.o $(OSQP_OBJS)
	$(CC) -shared @P@_qp.o $(OSQP_OBJS) -lm -o $@

bench_@P@: bench_@P@.c lib@P@.a
	$(CC) -std=c99 -O2 -Wall -Wextra bench_@P@.c lib@P@.a -lm -o $@

bench: bench_@P@
	./bench_@P@ 100000

clean:
	rm -f *.o osqp/*.o osqp/src/*.o lib@P@.a lib@P@.so bench_@P@

.PHONY: all shared bench clean
"""


_OSQP_STAMP = re.compile(r" \* This file was autogenerated by OSQP on [^\n]*\n")
#: Flags of the generation-time compile that lists OSQP's symbols (not the package build).
_NAMES_FLAGS = ("-std=c99", "-O0", "-w")


def _nm_defined_globals(objs: list[Path]) -> set[str]:
    """External defined symbols (``nm -g -P --defined-only``) of the objects ``objs``."""
    r = subprocess.run(["nm", "-g", "-P", "--defined-only", *map(str, objs)], capture_output=True, text=True)
    if r.returncode != 0:
        raise CodegenError(f"nm failed (GNU nm or llvm-nm needed):\n{r.stderr[-2000:]}")
    out = set()
    for line in r.stdout.splitlines():
        f = line.split()
        if len(f) >= 2 and len(f[1]) == 1 and not f[0].endswith(":"):
            out.add(f[0])
    return out


def osqp_global_symbols(osqp_dir, prefix: str) -> list[str]:
    """Sorted external symbols defined by the vendored OSQP sources of a package
    (``osqp/src/*.c`` and ``osqp/<prefix>_workspace.c``) that do not yet start with
    ``<prefix>_``.

    The sources are compiled once (``-std=c99 -O0 -w``, the package include path) in a
    temporary folder and listed with ``nm -g --defined-only``. The list is cached under
    ``$OPTCTL_CACHE_DIR/osqp_names/`` by the SHA-256 of the compiler's identity, the
    flags and every ``.c``/``.h`` file of ``osqp_dir`` (checksum-verified before use),
    so regenerating the same package does not recompile. Raises :class:`CodegenError`
    without a C compiler or ``nm``."""
    import tempfile

    d = Path(osqp_dir).resolve()
    names_h = f"{prefix}_osqp_names.h"
    cc = find_compiler()
    if cc is None or shutil.which("nm") is None:
        raise CodegenError("renaming OSQP's symbols needs a C compiler and nm at generation time")
    h = hashlib.sha256("\0".join((compiler_identity(cc), *_NAMES_FLAGS, prefix)).encode())
    for f in sorted(d.rglob("*.[ch]")):
        if f.name != names_h:
            h.update(str(f.relative_to(d)).encode() + b"\0" + f.read_bytes())
    cached = cache_subdir("osqp_names") / f"{h.hexdigest()[:24]}.txt"
    text = read_verified_text(cached, "OSQP symbol list")
    if text is not None:
        return text.split()
    srcs = sorted((d / "src").glob("*.c")) + sorted(d.glob(f"{prefix}_workspace.c"))
    inc = [f"-I{d}", f"-I{d / 'inc' / 'public'}", f"-I{d / 'inc' / 'private'}"]
    with tempfile.TemporaryDirectory() as tmp:
        r = subprocess.run([cc, *_NAMES_FLAGS, *inc, "-c", *map(str, srcs)], cwd=tmp, capture_output=True,
                           text=True)
        if r.returncode != 0:
            raise CodegenError(f"compiling the OSQP sources failed:\n{r.stderr[-2000:]}")
        names = sorted(x for x in _nm_defined_globals(sorted(Path(tmp).glob("*.o")))
                       if not x.startswith(f"{prefix}_"))
    bad = [x for x in names if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", x)]
    if bad:
        raise CodegenError(f"OSQP symbols that are not C identifiers: {bad[:5]}")
    publish_text(cached, "".join(x + "\n" for x in names))
    return names


_NAMES_H = """/* @P@_osqp_names.h -- renames the external symbols of the vendored OSQP sources
 * (optctl codegen): every function and global OSQP defines becomes @P@_<name>, so
 * several OSQP-based packages link into one binary. Force-included (-include) into
 * every OSQP translation unit by the Makefile and CMakeLists.txt, and included by
 * @P@_qp.c before osqp.h. The list: the external defined symbols of the compiled
 * osqp/ sources (nm -g --defined-only), sorted; @COUNT@ names. */
#ifndef @U@_OSQP_NAMES_H
#define @U@_OSQP_NAMES_H
@DEFINES@#endif
"""


# ---------------------------------------------------------------------------------
# the vendored sources: warnings fixed, no writable static data, re-entrant workspace

#: Edits of the vendored OSQP 1.x sources, each ``(file, old, new)`` with its reason in
#: the inserted comment. They make the sources compile warning-free under the package's
#: strict flags (``-std=c99 -Wall -Wextra -Werror -pedantic``) and leave no writable
#: static data (OSQP's message tables become ``const char [][80]``: read-only, no
#: relocations). Behaviour is unchanged (the parentheses spell out C's precedence).
_VENDOR_EDITS = (
    ("src/auxil.c",
     "  if (from_setup &&\n      settings->adaptive_rho < 0 ||\n",
     "  /* optctl: parentheses spell out C's precedence (-Wparentheses); meaning unchanged */\n"
     "  if ((from_setup &&\n      settings->adaptive_rho < 0) ||\n"),
    ("src/auxil.c", "const char *OSQP_STATUS_MESSAGE[] = {",
     "/* optctl: a char table, not pointers: read-only data, no writable static */\n"
     "const char OSQP_STATUS_MESSAGE[][80] = {"),
    ("src/error.c", "const char *OSQP_ERROR_MESSAGE[] = {",
     "/* optctl: a char table, not pointers: read-only data, no writable static */\n"
     "const char OSQP_ERROR_MESSAGE[][80] = {"),
    ("inc/public/osqp_api_constants.h", "extern const char * OSQP_STATUS_MESSAGE[];",
     "extern const char OSQP_STATUS_MESSAGE[][80]; /* optctl: read-only char table */"),
    ("inc/public/osqp_api_constants.h", "extern const char * OSQP_ERROR_MESSAGE[];",
     "extern const char OSQP_ERROR_MESSAGE[][80]; /* optctl: read-only char table */"),
    ("src/error.c",
     "  if (error_code != OSQP_NO_ERROR)\n    c_print(\"ERROR in %s: %s\\n\", function_name, "
     "OSQP_ERROR_MESSAGE[error_code-1]);\n",
     "  /* optctl: printing is disabled (c_print is empty): braces and (void) avoid\n"
     "   * -Wempty-body and -Wunused-parameter */\n  (void)function_name;\n"
     "  if (error_code != OSQP_NO_ERROR) {\n    c_print(\"ERROR in %s: %s\\n\", function_name, "
     "OSQP_ERROR_MESSAGE[error_code-1]);\n  }\n"),
    ("src/error.c",
     "  if (error_code != OSQP_NO_ERROR)\n    c_print(\"ERROR in %s (%s:%\" OSQP_INT_FMT \"): %s\\n\", "
     "function_name, filename, line_number, OSQP_ERROR_MESSAGE[error_code-1]);\n",
     "  /* optctl: printing is disabled (c_print is empty): braces and (void) avoid\n"
     "   * -Wempty-body and -Wunused-parameter */\n  (void)function_name;\n  (void)filename;\n"
     "  (void)line_number;\n  if (error_code != OSQP_NO_ERROR) {\n"
     "    c_print(\"ERROR in %s (%s:%\" OSQP_INT_FMT \"): %s\\n\", "
     "function_name, filename, line_number, OSQP_ERROR_MESSAGE[error_code-1]);\n  }\n"),
    ("src/csc_utils.c", "static void prea_int_vec_copy(",
     "#ifndef OSQP_EMBEDDED_MODE /* optctl: used only by non-embedded code (-Wunused-function) */\n"
     "static void prea_int_vec_copy("),
    ("src/csc_utils.c", "  for (i = 0; i < n; i++)  b[i] = a[i];\n}\n",
     "  for (i = 0; i < n; i++)  b[i] = a[i];\n}\n#endif /* optctl */\n"),
    ("src/csc_utils.c",
     "static void int_vec_set_scalar(OSQPInt* a, OSQPInt sc, OSQPInt n) {\n  OSQPInt i;\n"
     "  for (i = 0; i < n; i++) a[i] = sc;\n}\n",
     "#ifndef OSQP_EMBEDDED_MODE /* optctl: used only by non-embedded code (-Wunused-function) */\n"
     "static void int_vec_set_scalar(OSQPInt* a, OSQPInt sc, OSQPInt n) {\n  OSQPInt i;\n"
     "  for (i = 0; i < n; i++) a[i] = sc;\n}\n#endif /* optctl */\n"),
    ("src/kkt.c", "//add an offset to every term in the upper nxn block.",
     "#ifndef OSQP_EMBEDDED_MODE /* optctl: the shifts are used only by non-embedded code "
     "(-Wunused-function) */\n//add an offset to every term in the upper nxn block."),
    ("src/kkt.c", "  }\n}\n\n#ifndef OSQP_EMBEDDED_MODE\n", "  }\n}\n#endif /* optctl */\n\n#ifndef OSQP_EMBEDDED_MODE\n"),
)


def _edit_vendored(osqp_dir: Path) -> None:
    """Apply :data:`_VENDOR_EDITS` to a freshly generated ``osqp/`` folder (each edit
    must match exactly once: another OSQP version is refused with the file to check)."""
    for rel, old, new in _VENDOR_EDITS:
        f = osqp_dir / rel
        text = f.read_text()
        if text.count(old) != 1:
            raise CodegenError(f"vendored OSQP: {rel} does not contain the expected code once "
                               f"({old.splitlines()[0].strip()!r}); optctl's edits are for OSQP 1.x "
                               "(pip install 'osqp>=1,<2')")
        f.write_text(text.replace(old, new))
    for rel, table in (("src/auxil.c", "OSQP_STATUS_MESSAGE"), ("src/error.c", "OSQP_ERROR_MESSAGE")):
        body = (osqp_dir / rel).read_text().split(f"{table}[][80] = {{", 1)[1].split("};", 1)[0]
        body = re.sub(r"/\*.*?\*/|//[^\n]*", "", body, flags=re.S)
        longest = max((len(s.encode().decode("unicode_escape")) for s in re.findall(r'"((?:[^"\\]|\\.)*)"', body)),
                      default=0)
        if longest >= 80:
            raise CodegenError(f"vendored OSQP: a {table} entry has {longest} characters (table width 80)")


#: OSQP workspace arrays whose generated values every solve of the wrapper overwrites
#: (``osqp_update_data_vec`` writes q, l, u; ``osqp_warm_start`` x, y, z): they go to the
#: caller's memory with the uninitialised ones
_OVERWRITTEN = ("data_q_val", "data_l_val", "data_u_val", "work_x_val", "work_y_val", "work_z_val")
#: structure types a solve writes even where they hold no pointer (``info``)
_WRITTEN_TYPES = ("OSQPInfo",)
_WS_DEF = re.compile(r"(?P<type>[A-Za-z_]\w*)\s+(?P<name>[A-Za-z_]\w*)\s*(?:\[(?P<len>\d+)\])?\s*"
                     r"(?:=\s*\{(?P<init>[^{}]*)\})?\s*;")
_WS_REF = re.compile(r"^(?P<cast>\([A-Za-z_]\w*\s*\*\)\s*)?(?P<amp>&)?(?P<name>[A-Za-z_]\w*)(?P<off>\s*\+\s*\d+)?$")


def _split_items(init: str) -> list[str]:
    items, cur, in_str = [], "", False
    for ch in init:
        in_str = not in_str if ch == '"' else in_str
        if ch == "," and not in_str:
            items.append(cur.strip())
            cur = ""
        else:
            cur += ch
    return items + ([cur.strip()] if cur.strip() else [])


def _reentrant_workspace(src: str, prefix: str) -> tuple[str, str, int]:
    r"""Rewrite the workspace OSQP generates (embedded mode 1, ``<prefix>_workspace.c``:
    static arrays and structures, one solver) into a re-entrant form.

    Arrays OSQP never writes after generation (``P``, ``A``, the KKT factor, rho, the
    scaling, settings) become ``static const`` (read-only, no relocations). Every
    mutable array (uninitialised ones and :data:`_OVERWRITTEN`) becomes a slice of the
    caller's memory ``w`` (doubles; offsets in file order). Every structure holding a
    pointer, and OSQP's ``info``, becomes a member of ``<prefix>_osqp_frame``, filled by
    the generated ``OSQPSolver *<prefix>_osqp_bind(<prefix>_osqp_frame *f, double *w)``
    from OSQP's own initialisers with each reference redirected (``&x`` -> ``&f->x``,
    mutable array -> ``w + offset``, constant array -> its cast). The caller keeps ``f``
    on its stack for one solve: OSQP's per-solve state (the l/u vector swap of
    ``osqp_update_data_vec``, info) starts from OSQP's initial values every call, and
    every value a solve reads is written by that solve first (checked by the packages'
    replay tests, C = Python to rounding). Returns ``(workspace_c, workspace_h,
    doubles of w)``. Raises :class:`CodegenError` on anything it does not recognise."""
    body = re.sub(r"/\*.*?\*/", "", src, flags=re.S)
    body = re.sub(r"^\s*#include[^\n]*\n", "", body, flags=re.M)
    defs, pos = [], 0
    for m in _WS_DEF.finditer(body):
        if body[pos:m.start()].strip():
            raise CodegenError(f"unexpected text in OSQP's workspace: {body[pos:m.start()].strip()[:80]!r}")
        pos = m.end()
        defs.append(dict(m.groupdict()))
    if body[pos:].strip() or not defs:
        raise CodegenError(f"unexpected text in OSQP's workspace: {body[pos:].strip()[:80]!r}")
    by = {d["name"]: d for d in defs}
    pre = prefix + "_"
    off, mutable = 0, {}
    for d in defs:
        if not d["name"].startswith(pre):
            raise CodegenError(f"OSQP workspace symbol {d['name']} lacks the prefix {pre}")
        d["short"] = d["name"][len(pre):]
        d["items"] = None if d["init"] is None else _split_items(d["init"])
        if d["len"] is not None and (d["init"] is None or d["short"] in _OVERWRITTEN):
            if d["type"] != "OSQPFloat":
                raise CodegenError(f"OSQP workspace array {d['name']} ({d['type']}) is mutable but not OSQPFloat")
            mutable[d["name"]] = off
            off += int(d["len"])
        elif d["len"] is None and d["items"] is None:
            raise CodegenError(f"OSQP workspace structure {d['name']} has no initialiser")
    inst = [d["name"] for d in defs if d["len"] is None and (
        d["type"] in _WRITTEN_TYPES or any((m := _WS_REF.match(x)) and m["name"] in by for x in d["items"]))]
    root = f"{pre}solver"
    if root not in inst:
        raise CodegenError(f"OSQP workspace defines no {root}")

    def ref(item: str) -> str:
        m = _WS_REF.match(item)
        if not m or m["name"] not in by:
            return item  # a literal, an enum constant, a function of OSQP (&solve_linsys_qdldl)
        d, cast, o = by[m["name"]], m["cast"] or "", (m["off"] or "").replace(" ", "")
        if d["name"] in mutable:
            return f"w + {mutable[d['name']]}{o}"
        if d["name"] in inst:
            return f"{cast}{m['amp'] or ''}f->{d['short']}{o}"
        if d["len"] is not None:  # a constant array: OSQP's structures hold non-const pointers
            return f"{cast or '(' + d['type'] + ' *)'}{d['name']}{o}"
        return f"{cast or '(' + d['type'] + ' *)'}&{d['name']}{o}"

    def items(d: dict) -> list[str]:
        it = list(d["items"])
        if d["type"] == "OSQPCscMatrix" and len(it) == 7:
            it.append("0")  # owned = 0: static data, never freed (OSQP's codegen omits the field)
        return it

    U = prefix.upper()
    c = [f"/* {prefix}_workspace.c -- OSQP's embedded workspace, re-entrant form (optctl codegen).",
         " * From the workspace OSQP generated (embedded mode 1) for this QP: what OSQP never writes",
         " * after generation (P, A, the KKT factor L, D^-1 and permutation, rho, scaling, settings)",
         " * is static const; every mutable array (iterates, scaled q/l/u, KKT solve scratch, the",
         f" * solution) is a slice of the caller's memory w[{U}_OSQP_SZ_W]; the structures pointing at",
         f" * them live in the caller's {prefix}_osqp_frame, filled by {prefix}_osqp_bind. No",
         " * writable static data: solves with separate memory are independent (re-entrant).",
         " */",
         '#include "types.h"', '#include "algebra_impl.h"', '#include "qdldl_interface.h"',
         f'#include "{prefix}_workspace.h"', "",
         "/* the caller's memory is double, the mutable OSQP arrays are OSQPFloat */",
         f"typedef char {prefix}_osqp_float_is_double[sizeof(OSQPFloat) == sizeof(double) ? 1 : -1];", ""]
    for d in defs:
        if d["name"] in mutable or d["name"] in inst:
            continue
        dim = f"[{d['len']}]" if d["len"] is not None else ""
        c.append(f"static const {d['type']} {d['name']}{dim} = {{\n  " + ",\n  ".join(map(ref, items(d))) + "\n};")
    c += ["", f"OSQPSolver *{prefix}_osqp_bind({prefix}_osqp_frame *f, double *w)", "{"]
    for d in defs:
        if d["name"] in inst:
            c.append(f"  f->{d['short']} = ({d['type']}){{\n    " + ",\n    ".join(map(ref, items(d))) + "\n  };")
    c += [f"  return &f->{root[len(pre):]};", "}", ""]
    h = [f"/* {prefix}_workspace.h -- OSQP's embedded workspace, re-entrant form (optctl codegen):",
         f" * {prefix}_osqp_bind fills OSQP's structures in *f around the caller's memory",
         f" * w[{U}_OSQP_SZ_W] and the constant data; the solver it returns is valid while *f and w",
         " * are. Private to the package (needs OSQP's internal headers). */",
         f"#ifndef {U}_WORKSPACE_H", f"#define {U}_WORKSPACE_H", "",
         '#include "types.h"', '#include "algebra_impl.h"', '#include "qdldl_interface.h"', "",
         f"#define {U}_OSQP_SZ_W {off} /* doubles of mutable OSQP memory per instance */", "",
         "typedef struct {"]
    h += [f"  {d['type']} {d['short']};" for d in defs if d["name"] in inst]
    h += [f"}} {prefix}_osqp_frame;", "", f"OSQPSolver *{prefix}_osqp_bind({prefix}_osqp_frame *f, double *w);",
          "", f"#endif /* {U}_WORKSPACE_H */", ""]
    return "\n".join(c), "\n".join(h), off


_STATIC_BIND_H = """
/* optctl: 'matrices' mode keeps OSQP's static workspace (one instance per prefix, not
 * re-entrant); the bind below hands it out so the wrapper is the same in both modes. */
#define @U@_OSQP_SZ_W 0
typedef struct {
  int unused;
} @P@_osqp_frame;
OSQPSolver *@P@_osqp_bind(@P@_osqp_frame *f, double *w);
"""

_STATIC_BIND_C = """
#include "@P@_workspace.h"

OSQPSolver *@P@_osqp_bind(@P@_osqp_frame *f, double *w)
{
  (void)f;
  (void)w;
  return &@P@_solver;
}
"""


def _finish_osqp_dir(osqp_dir: Path, prefix: str, reentrant: bool = True) -> int:
    """Post-process OSQP's generated folder: drop its timestamps (reproducible output),
    apply :data:`_VENDOR_EDITS`, rewrite the workspace re-entrant
    (:func:`_reentrant_workspace`; ``reentrant=False``, 'matrices' mode: OSQP's static
    workspace behind the same ``<prefix>_osqp_bind``) and write
    ``<prefix>_osqp_names.h`` (:func:`osqp_global_symbols`). Returns the doubles of
    caller memory the OSQP workspace needs (0 for the static one)."""
    for f in [*sorted(osqp_dir.glob(f"{prefix}_workspace.*")), osqp_dir / "osqp_configure.h"]:
        f.write_text(_OSQP_STAMP.sub(" * Generated by OSQP (optctl codegen).\n", f.read_text()))
    _edit_vendored(osqp_dir)
    ws_c, ws_h = osqp_dir / f"{prefix}_workspace.c", osqp_dir / f"{prefix}_workspace.h"
    vals = {"P": prefix, "U": prefix.upper()}
    if reentrant:
        c_text, h_text, sz_w = _reentrant_workspace(ws_c.read_text(), prefix)
        ws_c.write_text(c_text)
        ws_h.write_text(h_text)
    else:
        sz_w = 0
        h_text = ws_h.read_text()
        i = h_text.rindex("#endif")
        ws_h.write_text(h_text[:i] + _render(_STATIC_BIND_H, vals) + "\n" + h_text[i:])
        ws_c.write_text(ws_c.read_text() + _render(_STATIC_BIND_C, vals))
    names = osqp_global_symbols(osqp_dir, prefix)
    defines = "".join(f"#define {x} {prefix}_{x}\n" for x in names)
    (osqp_dir / f"{prefix}_osqp_names.h").write_text(
        _render(_NAMES_H, {"P": prefix, "U": prefix.upper(), "COUNT": str(len(names)), "DEFINES": defines}))
    return sz_w


def _render(t: str, vals: dict[str, str]) -> str:
    for k, v in vals.items():
        t = t.replace(f"@{k}@", v)
    if re.search(r"@[A-Z_]+@", t):
        raise CodegenError(f"unfilled template keys {re.findall(r'@[A-Z_]+@', t)}")
    return t


def generate_mpc_qp(mpc, out_dir, prefix: str, rho: float, seq: dict[str, np.ndarray] | None = None,
                    settings: dict | None = None) -> Path:
    """Generate the OSQP embedded package of ``mpc``'s QP into ``out_dir`` (module
    docstring). ``seq`` (from :func:`record_qp_sequence`) is written as
    ``<prefix>_seq.bin`` for ``make bench``. The model and weights must be constant
    (no ``linearise``, no time-varying ``Q``): only vectors change."""
    import osqp

    if getattr(mpc, "linearise", None) is not None:
        raise CodegenError("embedded OSQP 'vectors' mode needs a constant model (linearise=None)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    qp = mpc.qp
    qp._sync_mats()
    st = dict(EMBEDDED_SETTINGS)
    st.update(settings or {})
    st["rho"] = float(rho)
    s = osqp.OSQP()
    # OSQP's cost scaling is computed from q at setup and kept on vector updates: set
    # up with the first QP of the sequence, as the Python MPC's solver was
    q0, l0, u0 = (qp.q, qp.l, qp.u) if seq is None else (seq["q"][0], seq["l"][0], seq["u"][0])
    s.setup(qp._P_csc, q0, qp._A_csc, np.clip(l0, -1e30, 1e30), np.clip(u0, -1e30, 1e30), **st)
    tmp = out / "osqp"
    if tmp.exists():
        shutil.rmtree(tmp)
    s.codegen(str(tmp), parameters="vectors", prefix=f"{prefix}_", force_rewrite=True,
              printing_enable=False, profiling_enable=False, interrupt_enable=False,
              include_codegen_src=True, compile=False)
    for extra in ("emosqp.c", "setup.py", "bindings.cpp", "Makefile", "CMakeLists.txt"):
        (tmp / extra).unlink(missing_ok=True)
    sz_osqp = _finish_osqp_dir(tmp, prefix)
    srcs = [f"osqp/src/{f.name}" for f in sorted((tmp / "src").glob("*.c"))] + [f"osqp/{prefix}_workspace.c"]
    ex_q, ex_l, ex_u = (qp.q, qp.l, qp.u) if seq is None else (seq["q"][0], seq["l"][0], seq["u"][0])
    vals = {"P": prefix, "U": prefix.upper(), "NAME": mpc.name, "NV": str(qp.n), "MC": str(qp.m),
            "RHO": repr(float(rho)), "EPS": repr(st["eps_abs"]), "EPS_REL": repr(st["eps_rel"]),
            "MAXIT": str(int(st["max_iter"])), "NPX": "0", "NAX": "0", "SZW": str(sz_osqp + 2 * qp.m),
            "REENTRANT": _REENTRANT_NOTE.replace("@P@", prefix),
            "OSQP_SRCS_MK": " \\\n\t".join(srcs), "OSQP_SRCS_CMAKE": "".join(f"    {f}\n" for f in srcs),
            "EX_Q": _c_array(ex_q), "EX_L": _c_array(ex_l), "EX_U": _c_array(ex_u)}
    for name, tpl in ((f"{prefix}_qp.h", _WRAPPER_H), (f"{prefix}_qp.c", _WRAPPER_C), (f"bench_{prefix}.c", _BENCH_C),
                      ("Makefile", T.MAKEFILE), ("CMakeLists.txt", T.CMAKELISTS), ("main.c", T.MAIN_C),
                      (f"test_{prefix}.c", T.TEST_C), (f"fuzz_{prefix}.c", T.FUZZ_C)):
        (out / name).write_text(_render(tpl, vals))
    if seq is not None:
        write_sequence(out / f"{prefix}_seq.bin", out / f"{prefix}_ref.bin", seq)
    return out


def _c_array(v) -> str:
    """Comma-separated C initialiser of ``v`` (shortest round-trip repr, bounds clipped
    to OSQP's infinity), wrapped at ~100 columns."""
    items = [repr(float(x)) for x in np.clip(np.asarray(v, float), -1e30, 1e30)]
    lines, cur = [], ""
    for it in items:
        if len(cur) + len(it) > 92:
            lines.append(cur)
            cur = ""
        cur += it + ", "
    lines.append(cur)
    return "\n    " + "\n    ".join(x.rstrip() for x in lines) + "\n"


def write_sequence(seq_path, ref_path, seq: dict[str, np.ndarray]) -> None:
    r"""Write a recorded QP sequence (vectors mode) as the package's data files.

    ``seq_path`` (``<prefix>_seq.bin``): int32 ``steps, n, m``, then per step float64
    ``q[n] l[m] u[m] z0[n] y0[m]`` (bounds clipped to :math:`\pm 10^{30}`).
    ``ref_path`` (``<prefix>_ref.bin``): int32 ``steps, n, m``, then per step float64
    ``status, iters, z[n], y[m]`` -- the Python OSQP result (status codes of the
    wrapper header: :data:`STATUS`), the expected output of ``make test``."""
    steps, n, m = len(seq["q"]), seq["q"].shape[1], seq["l"].shape[1]
    with open(seq_path, "wb") as fh:
        np.array([steps, n, m], dtype="<i4").tofile(fh)
        for k in range(steps):
            np.concatenate([seq["q"][k], np.clip(seq["l"][k], -1e30, 1e30), np.clip(seq["u"][k], -1e30, 1e30),
                            seq["x0"][k], seq["y0"][k]]).astype("<f8").tofile(fh)
    if ref_path is None or "x" not in seq:
        return
    status = seq["status"] if "status" in seq else np.zeros(steps)
    with open(ref_path, "wb") as fh:
        np.array([steps, n, m], dtype="<i4").tofile(fh)
        for k in range(steps):
            np.concatenate([[status[k], seq["iters"][k]], seq["x"][k], seq["y"][k]]).astype("<f8").tofile(fh)


def generate_qp_matrices(P_csc, A_csc, seq: dict[str, np.ndarray], out_dir, prefix: str, rho: float,
                         settings: dict | None = None, name: str = "qp") -> Path:
    """OSQP embedded package (``parameters='matrices'``) of a QP whose ``P`` (upper
    triangle) and ``A`` values change every step with fixed sparsity. ``seq`` holds
    per step ``Px, Ax`` (CSC data order), ``q, l, u, x0, y0``; it is written as
    ``<prefix>_seq.bin`` for ``make bench``. The solver is set up with step 0."""
    import osqp
    import scipy.sparse as sp

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    st = dict(EMBEDDED_SETTINGS)
    st.update(settings or {})
    st["rho"] = float(rho)
    P0 = sp.csc_matrix((seq["Px"][0], P_csc.indices, P_csc.indptr), shape=P_csc.shape)
    A0 = sp.csc_matrix((seq["Ax"][0], A_csc.indices, A_csc.indptr), shape=A_csc.shape)
    s = osqp.OSQP()
    s.setup(P0, seq["q"][0], A0, np.clip(seq["l"][0], -1e30, 1e30), np.clip(seq["u"][0], -1e30, 1e30), **st)
    tmp = out / "osqp"
    if tmp.exists():
        shutil.rmtree(tmp)
    s.codegen(str(tmp), parameters="matrices", prefix=f"{prefix}_", force_rewrite=True,
              printing_enable=False, profiling_enable=False, interrupt_enable=False,
              include_codegen_src=True, compile=False)
    for extra in ("emosqp.c", "setup.py", "bindings.cpp", "Makefile", "CMakeLists.txt"):
        (tmp / extra).unlink(missing_ok=True)
    _finish_osqp_dir(tmp, prefix, reentrant=False)
    n, m = P_csc.shape[0], A_csc.shape[0]
    vals = {"P": prefix, "U": prefix.upper(), "NAME": name, "NV": str(n), "MC": str(m),
            "RHO": repr(float(rho)), "EPS": repr(st["eps_abs"]), "MAXIT": str(int(st["max_iter"])),
            "NPX": str(P_csc.nnz), "NAX": str(A_csc.nnz), "SZW": str(2 * m),
            "REENTRANT": _STATIC_NOTE.replace("@P@", prefix)}
    (out / f"{prefix}_qp.h").write_text(_render(_WRAPPER_H, vals))
    (out / f"{prefix}_qp.c").write_text(_render(_WRAPPER_C, vals))
    (out / f"bench_{prefix}.c").write_text(_render(_BENCH_C, vals))
    (out / "Makefile").write_text(_render(_MAKEFILE, vals))
    with open(out / f"{prefix}_seq.bin", "wb") as fh:
        np.array([len(seq["q"]), n, m], dtype=np.int32).tofile(fh)
        for k in range(len(seq["q"])):
            np.concatenate([seq["Px"][k], seq["Ax"][k], seq["q"][k], np.clip(seq["l"][k], -1e30, 1e30),
                            np.clip(seq["u"][k], -1e30, 1e30), seq["x0"][k], seq["y0"][k]]).tofile(fh)
    return out


def alloc_qp_sequence(n_steps: int = 2000, seed: int = 0, rho_pen: float = 0.1) -> tuple:
    r"""The 8x6 allocation QP of :class:`optctl.allocation.QPAllocator` in OSQP form along
    the shaking-table trajectory of :func:`optctl.codegen.alloc_law.alloc_trajectory`
    (reachable demands only): ``min 1/2 f'Pf`` with ``P = I + 2 rho_pen P_N`` (scaled
    by the bound ``s``), ``[J^T; I] f`` in ``[F; lb] .. [F; ub]``; warm start = the
    previous solution. Returns ``(P_csc, A_csc, seq)`` with the sparsity of dense
    ``P`` (upper) and ``A``."""
    import scipy.sparse as sp

    from optctl.codegen.alloc_law import alloc_trajectory, allocation_law

    law = allocation_law()
    Y, _ = alloc_trajectory(law, n_steps, seed=seed, infeasible_every=0)
    n, k = 8, 6
    Pp = sp.csc_matrix(np.triu(np.ones((n, n))))
    Ap = sp.csc_matrix(np.ones((k + n, n)))
    seq: dict[str, list] = {key: [] for key in ("Px", "Ax", "q", "l", "u", "x0", "y0")}
    x_prev, y_prev = np.zeros(n), np.zeros(k + n)
    import osqp

    solver = None
    for yk in Y:
        J = yk[: n * k].reshape(k, n).T
        F = yk[n * k : n * k + k]
        lo, hi = yk[n * k + k : n * k + k + n], yk[n * k + k + n :]
        s = max(np.max(np.abs(lo)), np.max(np.abs(hi)))
        PN = np.eye(n) - J @ np.linalg.solve(J.T @ J, J.T)
        P = np.eye(n) + 2 * rho_pen * PN
        A = np.vstack([J.T, np.eye(n)])
        Px = np.array([P[i, j] for j in range(n) for i in range(j + 1)])  # upper triangle, CSC order
        Ax = A.T.reshape(-1)  # dense CSC: column by column
        l = np.concatenate([F, lo]) / s
        u = np.concatenate([F, hi]) / s
        for key, v in (("Px", Px), ("Ax", Ax), ("q", np.zeros(n)), ("l", l), ("u", u), ("x0", x_prev),
                       ("y0", y_prev)):
            seq[key].append(np.array(v, float))
        if solver is None:
            solver = osqp.OSQP()
            solver.setup(sp.csc_matrix((Px, Pp.indices, Pp.indptr), shape=(n, n)), np.zeros(n),
                         sp.csc_matrix((Ax, Ap.indices, Ap.indptr), shape=(k + n, n)), l, u,
                         **dict(EMBEDDED_SETTINGS, rho=1.0))
        else:
            solver.update(Px=Px, Ax=Ax, l=l, u=u)
        solver.warm_start(x=x_prev, y=y_prev)
        r = solver.solve(raise_error=False)
        x_prev, y_prev = np.array(r.x), np.array(r.y)
        seq.setdefault("f_osqp_N", []).append(x_prev * s)
        seq.setdefault("y_law", []).append(yk)
    return Pp, Ap, {key: np.array(v) for key, v in seq.items()}


def fuzz_mpc_qp(pkg_dir, cases: int = 100_000, seed: int = 1) -> dict:
    r"""Build and run the package's sanitizer fuzz (as ``make fuzz``: ``fuzz_<prefix>.c``
    with the wrapper and OSQP sources compiled with ``-fsanitize=address,undefined
    -fno-sanitize-recover=all``) on ``cases`` random/adversarial ``q, l, u`` (and warm
    starts) seeded by ``seed``. Returns the program's JSON summary (``violations``,
    ``ok``/``positive``/``negative`` status counts, ``per_mode``; ``None`` values if
    it crashed) plus ``returncode``, ``sanitizer_report`` (an ASan/UBSan message on
    stderr), ``seconds`` (run only), ``violation_lines`` and ``stderr`` (head).
    Raises :class:`CodegenError` if the fuzz program cannot be built."""
    import json
    import time

    d = Path(pkg_dir)
    srcs = sorted(d.glob("fuzz_*.c"))
    if not srcs:
        raise CodegenError(f"{d} has no fuzz_<prefix>.c")
    exe = srcs[0].stem
    prefix = exe[len("fuzz_"):]
    mk = subprocess.run(["make", "-s", "-C", str(d), exe], capture_output=True, text=True)
    if mk.returncode != 0:
        raise CodegenError(f"building {exe} failed:\n{mk.stderr[-2000:]}")
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    t0 = time.perf_counter()
    r = subprocess.run([f"./{exe}", str(int(cases)), str(int(seed)), f"{prefix}_seq.bin"], cwd=d, env=env,
                       capture_output=True, text=True)
    dt = time.perf_counter() - t0
    lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
    out: dict = json.loads(lines[-1]) if lines else {"cases": None, "violations": None}
    rep = any(k in r.stderr for k in ("runtime error", "AddressSanitizer", "LeakSanitizer", "UndefinedBehavior"))
    out.update(returncode=r.returncode, sanitizer_report=rep, seconds=dt, stderr=r.stderr[:3000],
               violation_lines=[x for x in r.stdout.splitlines() if x.startswith("violation")])
    return out


def fuzz_mpc_target(n_legs: int = 1, cases: int = 100_000, seed: int = 1, N: int = 20) -> dict:
    """Generate the MPC QP package of ``n_legs`` legs (as ``optctl codegen
    mpc20_osqp_leg`` / ``mpc20_osqp``: recorded loop seed 1, 150 steps) in a temporary
    folder and run :func:`fuzz_mpc_qp` on it (for ``optctl bench codegen``)."""
    import tempfile

    mpc, mdl = platform_mpc(N, n=n_legs)
    seq = record_qp_sequence(mpc, mdl, 150, seed=1)
    name = {1: f"mpc{N}_osqp_leg", 6: f"mpc{N}_osqp"}.get(n_legs, f"mpc{N}_osqp_{n_legs}leg")
    with tempfile.TemporaryDirectory() as tmp:
        d = generate_mpc_qp(mpc, Path(tmp) / name, name, embedded_rho(seq), seq)
        out = fuzz_mpc_qp(d, cases, seed)
    out["target"] = name
    return out


class EmbeddedQP:
    """The generated solver loaded through ctypes (built with ``make shared CC=<cc>``,
    cached by the hash of the package sources and the compiler's identity; the cached
    library is published only once it exports ``<prefix>_qp_solve`` and is
    checksum-verified before every load)."""

    def __init__(self, pkg_dir, prefix: str) -> None:
        d = Path(pkg_dir)
        cc = find_compiler()
        if cc is None:
            raise CodegenError("needs a C compiler")
        h = hashlib.sha256(compiler_identity(cc).encode() + b"\0")
        for f in sorted([*d.glob("*.c"), *d.glob("*.h"), d / "Makefile", *(d / "osqp").rglob("*.[ch]")]):
            h.update(f.name.encode() + f.read_bytes())
        cdir = cache_subdir("osqp_embedded")
        so = cdir / f"lib{prefix}_{h.hexdigest()[:20]}.so"
        if not verified(so, f"embedded OSQP library of {prefix}"):
            r = subprocess.run(["make", "-s", "-C", str(d), "shared", f"CC={cc}"], capture_output=True, text=True)
            if r.returncode != 0:
                raise CodegenError(f"building {prefix} failed:\n{r.stderr[-2000:]}")
            with private_build_dir(cdir, so.stem) as tmp:
                shutil.copyfile(d / f"lib{prefix}.so", tmp / so.name)
                check_library(tmp / so.name, (f"{prefix}_qp_solve",), f"building {prefix}")
                publish_file(tmp / so.name, so)
        self._lib = ctypes.CDLL(str(so))
        self._solve = getattr(self._lib, f"{prefix}_qp_solve")
        dp = ctypes.POINTER(ctypes.c_double)
        self._solve.argtypes = [dp, dp, dp, dp, dp, dp, dp, dp, ctypes.POINTER(ctypes.c_int)]
        self._solve.restype = ctypes.c_int
        self.so_path = so
        # this object's own solver memory (<prefix>_qp_ws): instances are independent
        m = re.search(rf"#define {prefix.upper()}_QP_SZ_W (\d+)", (d / f"{prefix}_qp.h").read_text())
        if m is None:
            raise CodegenError(f"{d / (prefix + '_qp.h')} has no {prefix.upper()}_QP_SZ_W; regenerate the package")
        self._mem = np.zeros(int(m.group(1)))

    def solve(self, q, l, u, z0, y0):
        """``(z, y, status, iters)`` of one embedded solve."""
        dp = ctypes.POINTER(ctypes.c_double)
        a = [np.ascontiguousarray(v, dtype=float) for v in (q, l, u, z0, y0)]
        z = np.zeros(a[0].size)
        y = np.zeros(a[1].size)
        it = ctypes.c_int(0)
        st = self._solve(self._mem.ctypes.data_as(dp), *[v.ctypes.data_as(dp) for v in a], z.ctypes.data_as(dp),
                         y.ctypes.data_as(dp), ctypes.byref(it))
        return z, y, int(st), int(it.value)


def use_embedded(mpc, E: EmbeddedQP) -> None:
    r"""Make ``mpc`` (a :class:`~optctl.mpc.linear.LinearMPC` whose package was generated
    by :func:`generate_mpc_qp`) solve its QP with the generated C: the rest of the step
    (targets, shifted warm start, fallback) stays Python, so the controller is the
    Python MPC with the embedded solver in the loop (QP-level SIL). The rho argument
    of the Python solve is ignored (fixed at generation)."""
    from optctl.mpc.qp import QPResult

    qp = mpc.qp
    codes = {0: "solved", 2: "inaccurate", 3: "max_iter", -1: "error: non-finite QP data",
             -2: "error: QP data out of range", -3: "infeasible", -5: "error: l > u"}

    def solve(z0=None, y0=None, rho=None):
        z0 = np.zeros(qp.n) if z0 is None else z0
        y0 = np.zeros(qp.m) if y0 is None else y0
        z, y, st, it = E.solve(qp.q, qp.l, qp.u, z0, y0)
        status = codes.get(st, f"error: status {st}")
        obj = qp.cost(z) if st in (0, 2, 3) else float("nan")
        return QPResult(z, y, status, it, obj, float("nan"))

    qp.solve = solve
