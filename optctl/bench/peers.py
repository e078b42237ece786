r"""``optctl bench peers``: the generated packages timed side by side with acados, DAQP,
quadprog and OSQP on the same problems, in one process, timed in C.

Problems (issue #17, item 5):

* ``alloc8``: the 8x6 allocation QP over the reachable instances of
  :func:`optctl.codegen.alloc_law.alloc_trajectory` (seeded, no infeasible demands):
  ``min 1/2 x' (I + 2 rho P_N) x  s.t.  J^T x = F/s,  lo/s <= x <= hi/s`` with
  :math:`P_N = I - J (J^T J)^{-1} J^T`, ``rho = 0.1``, ``s`` the largest bound; the
  optctl side is the ``alloc8`` package's ``alloc8_step``. Every solver gets the same
  ``y = [vec(J^T), F, f_min, f_max]`` (``J`` ready-made: no kinematics on either side).
  ``alloc8_step`` does more than a QP solve: the wrapper's input checks and copies, the
  tracked null-space basis, the rate limit and smoothing, the state update and the
  diagnostics ``E^T f`` and ``|J^T f - F|``. Peers: DAQP warm (one
  workspace, ``daqp_update_ldp`` + ``daqp_solve``) and cold (``daqp_quadprog``), both
  forming ``H`` (upper triangle, mirrored) from ``J`` in C and scaling the bounds;
  quadprog's C (``qpgen2_``, forming ``G`` and the
  constraint matrix in C); OSQP's generated C in ``matrices`` mode
  (:func:`optctl.codegen.mpc_osqp.generate_qp_matrices`; ``P`` and ``A`` formed in Python
  beforehand, so its time excludes forming them).
* ``mpc1-smooth`` / ``mpc1-saturating``: the one-leg linear MPC (``N = 20``, the
  ``mpc20_leg`` target: :func:`optctl.codegen.mpc_osqp.platform_mpc` with ``n = 1``)
  closing the loop on its own masked model along ``0.1 sin(2 pi t)`` m and along a
  ``±0.15`` m, 1 Hz square wave (the force and force-rate bounds saturate after every
  edge); ``mpc6``: the six-leg law (``mpc20``) along the seeded multi-sine of
  :func:`optctl.codegen.trajectories.masked_mpc_closed_loop`'s family. The measured
  sequence ``y = [x, d]`` comes from the Python :class:`~optctl.mpc.linear.LinearMPC`
  (native OSQP) in closed loop; every solver replays it and keeps its own previous
  input (rate bound) and warm start, all starting from the same previous input (the
  package: ``<P>_set_state`` with the law's ``initial_state`` of the first measurement). QP peers solve the very QP of that step
  (:class:`optctl.mpc.qp.MPCQP`, scaled variables): DAQP warm (``H`` and ``A`` fixed,
  ``daqp_update_ldp(v, d)`` + ``daqp_solve``), quadprog (``G`` and the constraint matrix
  copied outside the timed region, quadprog overwrites them), OSQP generated C
  (:func:`optctl.codegen.mpc_osqp.generate_mpc_qp`, ``vectors`` mode, warm start = the
  previous solution). acados (``comma-deps-acados``, optional) gets the same OCP:
  scaled discrete dynamics ``x+ = A x + B u + w`` (``w = E d + c`` a stage parameter),
  the previous input as an extra state so that the rate bound is a linear constraint
  on every stage, ``LINEAR_LS`` cost on ``(x - x_bar, u - u_bar)`` with the law's
  ``Q``, ``R`` and DARE terminal weight, the law's steady-state targets as ``yref``,
  ``tf = N`` (acados multiplies stage costs by the shooting interval: ``Ts = 1`` keeps
  the weights), ``SQP_RTI`` (one QP: the problem is a QP), the law's state bounds (hard
  for these laws; a softened bound would get the law's slack weights, but one slack per
  stage instead of optctl's one per horizon). Configurations: full-condensing qpOASES
  and the default partial-condensing HPIPM. On the square wave the hard ±0.22 m stroke
  bound makes some recorded QPs infeasible (the piston arrives too fast to stop in
  time): every exact solver reports them (``failures``) and optctl's law falls back;
  command differences are compared only on the steps a peer solved.
* ``nmpc-saturating``: the ``nmpc_rti`` package (one zju6dof cylinder, split RTI on the
  condensed dense QP, ``N = 20``, :mod:`optctl.codegen.nmpc_dense`) along the closed loop
  of the Python :class:`~optctl.mpc.nonlinear.HydraulicNMPC` (RTI) on its RK4 plant for
  ``0.25 + 0.1 sin(2 pi 3 t)`` m (the valve saturates): ``nmpc_rti_step`` (the row's
  optctl side) and, as a second timed slot of the same package, ``nmpc_rti_prepare``
  then ``nmpc_rti_feedback`` with the feedback timed alone (rows carry
  ``optctl_feedback_*``, ``optctl_prepare_*`` = that step minus its feedback, and
  ``optctl_total_split_*``; an extra row puts optctl's feedback against acados'
  feedback phase); the former law (qrqp inside the graph, no target any more:
  :func:`optctl.mpc.nonlinear.nmpc_rti_target`, package ``nmpc_rti_qrqp``) is a
  labelled peer. acados gets the law's OCP (:func:`_acados_nmpc_slots`): RTI with
  full-condensing HPIPM, the same solver split (preparation before ``x0`` is known, the
  feedback phase timed alone) and the default partial-condensing HPIPM.

Timing: one C harness per problem (``gcc -O2``), loaded with :mod:`ctypes` into this
process; DAQP and quadprog are the installed wheels' C (``daqp_quadprog``, ``qpgen2_``
... looked up in their extension modules and called through function pointers). Every
solver call is timed with ``clock_gettime(CLOCK_MONOTONIC)`` and the solver order
rotates every step; a step during which ``getrusage`` counted an involuntary context
switch is flagged, and p99 is reported with and without the flagged steps. The
machine is shared (``os.getloadavg`` is printed): compare ratios within a run.

Usage: ``optctl bench peers [--problems alloc8,mpc1-smooth,...] [--steps N]
[--instances N] [--reps N] [--seed 0] [--json FILE] [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.metadata
import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from optctl.exceptions import ConfigError, OptctlError

__all__ = ["DESCRIPTION", "PROBLEMS", "ROW_KEYS", "main", "run_peers"]

DESCRIPTION = "optctl's C side by side with acados/DAQP/quadprog/OSQP (same problems, one process, timed in C)"

#: Problem names, in table order.
PROBLEMS = ("mpc1-smooth", "mpc1-saturating", "mpc6", "nmpc-saturating", "alloc8")

#: Keys of one JSON row (one per problem and peer).
ROW_KEYS = ("problem", "optctl", "optctl_median_us", "optctl_p99_us", "optctl_max_us",
            "peer", "peer_median_us", "peer_p99_us", "peer_max_us")

_TARGET = {"alloc8": "alloc8", "mpc1-smooth": "mpc20_leg", "mpc1-saturating": "mpc20_leg",
           "mpc6": "mpc20", "nmpc-saturating": "nmpc_rti"}
_DAQP_TESTED = "0.11.0"  # DAQPProblem / DAQPResult layout below copied from this version
_BIG = 1e30
_PKG_OPT = ["-O2"]  # optimisation level of the optctl packages (--pkg-opt; the unit test builds -O0)


# ----------------------------------------------------------------------------- C pieces
_HEAD = r"""#define _POSIX_C_SOURCE 199309L
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>
#include <sys/resource.h>
static double now_ns(void){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return (double)t.tv_sec*1e9+(double)t.tv_nsec;}
static long nivcsw(void){struct rusage r;getrusage(RUSAGE_SELF,&r);return r.ru_nivcsw;}
static const double *D[64];
static void *FN[16];
void hb_set(int id, const double *p){ D[id] = p; }
void hb_fn(int id, void *p){ FN[id] = p; }
static int FAIL[16], CUR_FAIL;
#define HB_FAIL() (FAIL[SLOT]++, CUR_FAIL = 1) /* the solver reported failure on this step */
static double *PH = NULL; static long PHS = 0; /* feedback-phase times [slot][instance] of split solvers */
void hb_phase(double *p, long S){ PH = p; PHS = S; }
/* DAQP 0.11.0 public structs (types.h / api.h, BSD-3); the workspace is opaque */
typedef struct { int n; int m; int ms; double *H; double *f; double *A; double *bupper; double *blower;
  int *sense; int *break_points; int nh; int problem_type; } hb_daqp_problem;
typedef struct { double *x; double *lam; double fval; double soft_slack; int exitflag; int iter; int nodes;
  double solve_time; double setup_time; } hb_daqp_result;
typedef void (*hb_daqp_quadprog_t)(hb_daqp_result*, hb_daqp_problem*, void*);
typedef int (*hb_setup_daqp_t)(hb_daqp_problem*, void*, double*);
typedef int (*hb_update_ldp_t)(int, void*, hb_daqp_problem*);
typedef void (*hb_daqp_solve_t)(hb_daqp_result*, void*);
typedef void (*hb_free_t)(void*);
typedef int (*hb_qpgen2_t)(double*, double*, int, double*, double*, double*, double*, double*, int, int,
  int*, int*, int*, double*, int);
#define DAQP_QUADPROG ((hb_daqp_quadprog_t)FN[0])
#define SETUP_DAQP ((hb_setup_daqp_t)FN[1])
#define UPDATE_LDP ((hb_update_ldp_t)FN[2])
#define DAQP_SOLVE ((hb_daqp_solve_t)FN[3])
#define QPGEN2 ((hb_qpgen2_t)FN[4])
#define FREE_WS ((hb_free_t)FN[5])
#define FREE_LDP ((hb_free_t)FN[6])
"""

_RUN = r"""
int hb_fails(int s){ return FAIL[s]; }
/* steps = S*reps; T, SW, FL: [NSLOT][steps]; U: [NSLOT][steps][NCMP] (first command values) */
int hb_run(long S, long reps, double *T, int *SW, double *U, int *FL)
{
  long steps = S*reps, rep, i; int r; double ub[4096];
  for (r = 0; r < 16; ++r) FAIL[r] = 0;
  for (rep = 0; rep < reps; ++rep) {
    if (hb_reset()) return -1;
    for (i = 0; i < S; ++i) {
      long k = rep*S + i;
      for (r = 0; r < NSLOT; ++r) {
        int w = (int)((k + r) % NSLOT), j; long c0 = nivcsw(); double t0, t1;
        hb_pre(w); CUR_FAIL = 0; t0 = now_ns(); hb_step(w, i, ub); t1 = now_ns();
        T[(size_t)w*steps + k] = t1 - t0; SW[(size_t)w*steps + k] = (nivcsw() != c0); FL[(size_t)w*steps + k] = CUR_FAIL;
        for (j = 0; j < NCMP; ++j) U[((size_t)w*steps + k)*NCMP + j] = ub[j];
      }
    }
  }
  return 0;
}
"""


@dataclass
class _Slot:
    """One timed solver: C declarations, reset statements and the body of one step
    (``i`` the instance, ``uo`` the command out)."""

    name: str
    role: str  # "optctl" or "peer"
    decl: str = ""
    reset: str = ""
    step: str = ""
    pre: str = ""  # untimed statements right before the timed step (e.g. restoring inputs a solver overwrites)
    srcs: list = field(default_factory=list)
    incs: list = field(default_factory=list)
    libs: list = field(default_factory=list)
    note: str = ""


@dataclass
class _Problem:
    name: str
    S: int  # instances
    ncmp: int  # command values compared
    data: dict  # id -> np.ndarray (float64, C order), kept alive while the harness runs
    slots: list
    skipped: dict  # peer -> reason
    info: str = ""


def _arr(a) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=float))


def _c_doubles(v) -> str:
    return "{" + ",".join(repr(float(x)) for x in np.ravel(v)) + "}"


def _c_ints(v) -> str:
    return "{" + ",".join(str(int(x)) for x in np.ravel(v)) + "}"


def _run(cmd, cwd=None) -> None:
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise OptctlError(f"command failed ({' '.join(map(str, cmd[:3]))} ...):\n{r.stderr[-3000:]}")


# ----------------------------------------------------------------------------- peers
def _daqp_ptrs() -> tuple[dict | None, str]:
    """Function pointers into the installed DAQP wheel, or ``(None, reason)``."""
    try:
        import daqp  # noqa: F401
        ver = importlib.metadata.version("daqp")
    except Exception as exc:  # noqa: BLE001 - optional peer
        return None, f"skipped: daqp not importable ({exc})"
    if ver != _DAQP_TESTED:
        return None, f"skipped: daqp {ver} installed, the struct layout here is DAQP {_DAQP_TESTED}'s"
    lib = ctypes.CDLL(daqp.__file__)
    names = {0: "daqp_quadprog", 1: "setup_daqp", 2: "daqp_update_ldp", 3: "daqp_solve",
             5: "free_daqp_workspace", 6: "free_daqp_ldp"}
    try:
        return {i: ctypes.cast(getattr(lib, n), ctypes.c_void_p).value for i, n in names.items()}, ""
    except AttributeError as exc:
        return None, f"skipped: daqp's extension exports no {exc}"


def _quadprog_ptr() -> tuple[int | None, str]:
    try:
        import quadprog
    except Exception as exc:  # noqa: BLE001 - optional peer
        return None, f"skipped: quadprog not importable ({exc})"
    try:
        return ctypes.cast(ctypes.CDLL(quadprog.__file__).qpgen2_, ctypes.c_void_p).value, ""
    except AttributeError:
        return None, "skipped: quadprog's extension exports no qpgen2_"


def _acados():
    """``(acados_template module, lib dir, include dir)`` or ``(None, reason, None)``."""
    try:
        import acados
        os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
        os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
        os.environ.setdefault("TERA_PATH", acados.TERA_PATH)
        import acados.acados_template as at
    except Exception as exc:  # noqa: BLE001 - optional peer
        return None, f"skipped: acados not installed (pip install 'optctl[bench]' in its own venv; {exc})", None
    lib = Path(acados.LIB_DIR)
    for n in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so", "libacados.so"):
        ctypes.CDLL(str(lib / n), mode=ctypes.RTLD_GLOBAL)  # SONAMEs resolved for the harness
    return at, str(lib), acados.INCLUDE_DIR


def _optctl_slot(target: str, pkg: Path, ny: int, nr: int, yid: int, rid: int, x0id: int | None = None) -> _Slot:
    """The package's ``<P>_step``; ``x0id``: data id of the state it starts from (the law's
    ``initial_state`` of the first measurement, as the peers' ``u_prev``), else ``<P>_init``'s."""
    P = target
    dims = json.loads((pkg / f"{P}.json").read_text())["dims"]
    if dims["ny"] != ny or dims["nr"] != nr:
        raise OptctlError(f"package {P}: dims ny={dims['ny']}, nr={dims['nr']}; the bench built {ny}, {nr}")
    _run(["make", "-s", "-C", str(pkg), f"OPT={_PKG_OPT[0]}", f"lib{P}.so"])
    decl = (f'#include "{P}.h"\nstatic {P}_ws o_ws; static {P}_params o_par; static double o_r0[{max(nr, 1)}];\n')
    reset = f"{P}_params_default(&o_par); if ({P}_init(&o_ws, &o_par)) return 1;"
    if x0id is not None:
        reset += f" if ({P}_set_state(&o_ws, D[{x0id}])) return 1;"
    rr = f"D[{rid}] + (size_t)i*{nr}" if nr else "o_r0"
    step = f"{{ {P}_info inf; {P}_step(&o_ws, D[{yid}] + (size_t)i*{ny}, {rr}, uo, &inf); }}"
    return _Slot(f"{P}_step", "optctl", decl, reset, step, incs=[str(pkg)],
                 libs=[f"-L{pkg}", f"-l{P}", f"-Wl,-rpath,{pkg}"])


# ----------------------------------------------------------------------------- alloc8
_ALLOC_FORM = r"""
/* H = I + 2 rho P_N, P_N = I - J (J^T J)^{-1} J^T = I - K^T K, K = L^{-1} J^T (Cholesky J^T J = L L^T;
   the upper triangle of H computed and mirrored), A = J^T, bounds / s */
static double a_form(const double*y,double*H,double*A,double*bl,double*bu){
  const double*JT=y; const double*F=y+48,*lo=y+54,*hi=y+62; double G[6][6],L[6][6],K[6][8],iL[6]; int i,j,q;
  double s=1.0; for(i=0;i<8;i++){ if(fabs(lo[i])>s)s=fabs(lo[i]); if(fabs(hi[i])>s)s=fabs(hi[i]); }
  for(i=0;i<6;i++)for(j=0;j<=i;j++){double v=0;for(q=0;q<8;q++)v+=JT[i*8+q]*JT[j*8+q];G[i][j]=v;}
  for(j=0;j<6;j++){double d=G[j][j];for(q=0;q<j;q++)d-=L[j][q]*L[j][q];L[j][j]=sqrt(d);
    for(i=j+1;i<6;i++){double v=G[i][j];for(q=0;q<j;q++)v-=L[i][q]*L[j][q];L[i][j]=v/L[j][j];}}
  for(i=0;i<6;i++)iL[i]=1.0/L[i][i];
  for(q=0;q<8;q++)for(i=0;i<6;i++){double v=JT[i*8+q];for(j=0;j<i;j++)v-=L[i][j]*K[j][q];K[i][q]=v*iL[i];}
  for(i=0;i<8;i++)for(j=i;j<8;j++){double v=0;for(q=0;q<6;q++)v+=K[q][i]*K[q][j];
    H[i*8+j]=H[j*8+i]=(i==j?1.0:0.0)+2*A_RHO*((i==j?1.0:0.0)-v);}
  memcpy(A,JT,sizeof(double)*48);
  for(i=0;i<8;i++){bl[i]=lo[i]/s;bu[i]=hi[i]/s;} for(i=0;i<6;i++){bl[8+i]=F[i]/s;bu[8+i]=F[i]/s;}
  return s;
}
"""


class _NotRequested(Exception):
    """A peer left out on request (``_alloc8(keep_osqp=False)``)."""


def _alloc8(S: int, seed: int, work: Path, keep_osqp: bool = True) -> _Problem:
    from optctl.codegen.alloc_law import alloc_trajectory, allocation_law
    from optctl.codegen.package import generate

    law = allocation_law()
    Y, R = alloc_trajectory(law, S, seed=seed, infeasible_every=0)
    Y, R = _arr(Y), _arr(R)
    ny, nr = Y.shape[1], (R.shape[1] if R.ndim == 2 else 0)
    pkg = generate("alloc8", work / "alloc8")
    data = {0: Y, 1: R if nr else np.zeros(1)}
    slots = [_optctl_slot("alloc8", pkg, ny, nr, 0, 1)]
    skipped: dict[str, str] = {}
    rho = 0.1
    fn, why = _daqp_ptrs()
    if fn is not None:
        slots.append(_Slot("DAQP warm (update_ldp+solve, forms H)", "peer",
                           decl="static double dw_ws[512]; static hb_daqp_problem dw_qp; static int dw_sense[14];\n"
                                "static double dw_H[64], dw_A[48], dw_bl[14], dw_bu[14], dw_f[8], dw_x[8], dw_lam[14];\n",
                           reset="{ int q; double t; if (dw_qp.n) { FREE_WS(dw_ws); FREE_LDP(dw_ws); }"
                                 " memset(dw_ws,0,sizeof dw_ws); for(q=0;q<14;q++) dw_sense[q]= q>=8 ? 5 : 0;"
                                 " for(q=0;q<8;q++) dw_f[q]=0; a_form(D[0],dw_H,dw_A,dw_bl,dw_bu);"
                                 " dw_qp.n=8;dw_qp.m=14;dw_qp.ms=8;dw_qp.H=dw_H;dw_qp.f=dw_f;dw_qp.A=dw_A;"
                                 "dw_qp.blower=dw_bl;dw_qp.bupper=dw_bu;dw_qp.sense=dw_sense;dw_qp.break_points=NULL;"
                                 "dw_qp.nh=0;dw_qp.problem_type=0; if (SETUP_DAQP(&dw_qp, dw_ws, &t) < 0) return 2; }",
                           step="{ hb_daqp_result rs; int q; double s = a_form(D[0]+(size_t)i*A_NY,dw_H,dw_A,dw_bl,dw_bu);"
                                " UPDATE_LDP(1+2+4+8, dw_ws, &dw_qp); rs.x=dw_x; rs.lam=dw_lam; DAQP_SOLVE(&rs, dw_ws);"
                                " if (rs.exitflag < 1) HB_FAIL(); for(q=0;q<8;q++) uo[q]=dw_x[q]*s; }"))
        slots.append(_Slot("DAQP cold (daqp_quadprog, forms H)", "peer",
                           decl="static double dc_H[64], dc_A[48], dc_bl[14], dc_bu[14], dc_f[8], dc_x[8], dc_lam[14];"
                                " static int dc_sense[14];\n",
                           step="{ hb_daqp_problem qp; hb_daqp_result rs; int q; double s = a_form(D[0]+(size_t)i*A_NY,"
                                "dc_H,dc_A,dc_bl,dc_bu); for(q=0;q<14;q++) dc_sense[q]= q>=8 ? 5 : 0;"
                                " for(q=0;q<8;q++) dc_f[q]=0; qp.n=8;qp.m=14;qp.ms=8;qp.H=dc_H;qp.f=dc_f;qp.A=dc_A;"
                                "qp.blower=dc_bl;qp.bupper=dc_bu;qp.sense=dc_sense;qp.break_points=NULL;qp.nh=0;"
                                "qp.problem_type=0; rs.x=dc_x; rs.lam=dc_lam; DAQP_QUADPROG(&rs,&qp,NULL);"
                                " if (rs.exitflag < 1) HB_FAIL(); for(q=0;q<8;q++) uo[q]=dc_x[q]*s; }"))
        data["fn_daqp"] = fn
    else:
        skipped["DAQP"] = why
    qg, why = _quadprog_ptr()
    if qg is not None:
        # min 1/2 x'Gx - a'x  s.t. C'x >= b, first meq equalities; C (8 x 22) column-major
        slots.append(_Slot("quadprog C (qpgen2_, forms G and C)", "peer",
                           decl="static double qa_wk[2*8+2*22+8*13/2+8];\n",
                           step="{ double H[64],A[48],bl[14],bu[14],a[8],C[8*22],b[22],x[8],lg[22],ob; int ia[22],na,it[2],q,c,r;"
                                " double s = a_form(D[0]+(size_t)i*A_NY,H,A,bl,bu);"
                                " for(c=0;c<6;c++){ for(r=0;r<8;r++) C[c*8+r]=A[c*8+r]; b[c]=bl[8+c]; }"
                                " for(c=0;c<8;c++){ for(r=0;r<8;r++){ C[(6+c)*8+r]=(r==c); C[(14+c)*8+r]=-(double)(r==c);}"
                                " b[6+c]=bl[c]; b[14+c]=-bu[c]; } for(q=0;q<8;q++) a[q]=0;"
                                " if (QPGEN2(H,a,8,x,lg,&ob,C,b,22,6,ia,&na,it,qa_wk,0)) HB_FAIL();"
                                " for(q=0;q<8;q++) uo[q]=x[q]*s; }"))
        data["fn_quadprog"] = qg
    else:
        skipped["quadprog"] = why
    try:
        if not keep_osqp:
            raise _NotRequested
        from optctl.codegen.mpc_osqp import alloc_qp_sequence, generate_qp_matrices

        Pp, Ap, seq = alloc_qp_sequence(S, seed)
        d = generate_qp_matrices(Pp, Ap, seq, work / "alloc8osqp", "pqa", 1.0, name="alloc8 QP (OSQP)")
        srcs, incs = _osqp_sources(d, "pqa")
        data[10], data[11] = _arr(seq["Px"]), _arr(seq["Ax"])
        data[12], data[13] = _arr(seq["l"]), _arr(seq["u"])
        npx, nax = data[10].shape[1], data[11].shape[1]
        slots.append(_Slot("OSQP generated C (matrices mode, rho 1)", "peer",
                           decl=f'#include "pqa_qp.h"\nstatic pqa_qp_ws oa_ws; static double oa_z[8], oa_y[14], oa_q[8];\n',
                           reset="memset(oa_z,0,sizeof oa_z); memset(oa_y,0,sizeof oa_y); memset(oa_q,0,sizeof oa_q);",
                           step="{ int it, q, st; double z[8], y[14], s=1.0; const double *yy = D[0]+(size_t)i*A_NY;"
                                " st = pqa_qp_solve_mat(&oa_ws, D[10]+(size_t)i*" + str(npx) + ", D[11]+(size_t)i*" + str(nax)
                                + ", oa_q, D[12]+(size_t)i*14, D[13]+(size_t)i*14, oa_z, oa_y, z, y, &it);"
                                " if (st != 0) HB_FAIL(); memcpy(oa_z,z,sizeof z); memcpy(oa_y,y,sizeof y);"
                                " for(q=0;q<8;q++){ if(fabs(yy[54+q])>s)s=fabs(yy[54+q]); if(fabs(yy[62+q])>s)s=fabs(yy[62+q]); }"
                                " for(q=0;q<8;q++) uo[q]=z[q]*s; }",
                           srcs=srcs, incs=incs))
    except _NotRequested:
        skipped["OSQP"] = "skipped: not requested"
    except Exception as exc:  # noqa: BLE001 - a benchmark reports, it does not crash
        skipped["OSQP"] = f"skipped: OSQP generation failed ({type(exc).__name__}: {exc})"
    pre = f"#define A_RHO {rho!r}\n#define A_NY {ny}\n" + _ALLOC_FORM
    slots[0].decl = pre + slots[0].decl
    return _Problem("alloc8", S, 8, data, slots, skipped,
                    info=f"{S} reachable instances (alloc_trajectory seed {seed}, infeasible_every=0), rho {rho}")


def _osqp_sources(d: Path, prefix: str) -> tuple[list[str], list[str]]:
    """Build the OSQP package's static library (position-independent objects, its own
    Makefile and flags); ``(link inputs, include dirs)`` for the harness."""
    _run(["make", "-s", "-C", str(d), f"lib{prefix}.a"])
    return [str(d / f"lib{prefix}.a")], [str(d)]


# ----------------------------------------------------------------------------- linear MPC
def _mpc_closed_loop(mpc, mdl, steps: int, kind: str, seed: int) -> dict:
    """Python LinearMPC (native OSQP) in closed loop on its own model; records ``y``,
    ``r`` and every QP (scaled ``q, l, u``), the targets and the inputs applied."""
    n = mpc.nu
    rng = np.random.default_rng(seed)
    d = rng.uniform(-3000.0, 3000.0, n)  # [N] constant load per leg
    amp = rng.uniform(0.05, 0.15, n)
    fr = rng.uniform(0.5, 3.0, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    dt = mpc.dt_s

    def ref(t: float) -> np.ndarray:
        if kind == "smooth":
            return np.full(n, 0.1 * np.sin(2 * np.pi * 1.0 * t)) if n == 1 else (
                amp * np.sin(2 * np.pi * fr * t + ph) * min(1.0, t / 0.1))
        return np.full(n, 0.15 if (t % 1.0) < 0.5 else -0.15)  # [m] 1 Hz square wave

    qp = mpc.qp
    rec: dict[str, list] = {k: [] for k in ("y", "r", "q", "l", "u", "x0", "y0", "x", "yd", "iters", "rho", "status",
                                             "xs", "us", "w", "uprev")}
    orig = qp.solve

    def spy(z0=None, y0=None, rho=None):
        res = orig(z0, y0, rho)
        for k, v in (("q", qp.q), ("l", qp.l), ("u", qp.u), ("x", res.z), ("yd", res.y)):
            rec[k].append(np.array(v, float))
        rec["x0"].append(np.zeros(qp.n) if z0 is None else np.array(z0, float))
        rec["y0"].append(np.zeros(qp.m) if y0 is None else np.array(y0, float))
        rec["iters"].append(res.iters)
        rec["rho"].append(res.rho)
        rec["status"].append(0 if res.status == "solved" else 1)
        return res

    qp.solve = spy
    try:
        x = np.zeros(mpc._nx_model)
        s = mpc.initial_state(np.r_[x, d])
        for k in range(steps):
            y = np.r_[x, d]
            r = ref(k * dt)
            rr = np.tile(r, mpc.N + 1) if mpc.preview else r
            nq = len(rec["q"])
            u, s, _ = mpc.step(s, y, rr)
            while len(rec["q"]) > nq + 1:  # OSQP retry: keep the last QP of the step
                for key in ("q", "l", "u", "x0", "y0", "x", "yd", "iters", "rho", "status"):
                    rec[key].pop(nq)
            if len(rec["q"]) == nq:  # fallback without a QP (not expected): repeat the last
                raise OptctlError("the Python MPC took a step without a QP; cannot pair the instances")
            A, B, E = mpc._model(y)
            xs, us = mpc.targets(mpc._ref_stages(rr), d, A, B, E)
            rec["y"].append(y)
            rec["r"].append(np.asarray(rr, float))
            rec["xs"].append(xs)
            rec["us"].append(us)
            rec["w"].append(E @ d + mpc.c)
            x = mdl["A"] @ x + mdl["B"] @ u + mdl["E"] @ d
    finally:
        qp.solve = orig
    out = {k: np.array(v) for k, v in rec.items()}
    out["d"] = d
    return out


def _dense_qp(qp) -> tuple[np.ndarray, np.ndarray]:
    qp._sync_mats()
    Pu = qp._P_csc.toarray()
    H = np.triu(Pu) + np.triu(Pu, 1).T
    return H, qp._A_csc.toarray()


def _qp_slots(mpc, rec, data, skipped, work: Path, S: int, dense_max_n: int = 200) -> list[_Slot]:
    """DAQP / quadprog / OSQP on the recorded MPC QPs (ids 20..)."""
    qp = mpc.qp
    H, A = _dense_qp(qp)
    n, m = A.shape[1], A.shape[0]
    nu = mpc.nu
    iu0 = qp.iu(0)
    su = mpc.su
    L = np.clip(rec["l"], -_BIG, _BIG)
    U = np.clip(rec["u"], -_BIG, _BIG)
    eq = np.all(np.abs(L - U) == 0, axis=0)  # rows with l = u in every step: dynamics
    data[20], data[21], data[22], data[23], data[24] = _arr(H), _arr(A), _arr(rec["q"]), _arr(L), _arr(U)
    pre = (f"#define QN {n}\n#define QM {m}\n#define QNU {nu}\n#define QIU {iu0}\n"
           f"static const double q_su[QNU] = {_c_doubles(su)};\n")
    out: list[_Slot] = []
    fn, why = _daqp_ptrs()
    if fn is not None:
        out.append(_Slot("DAQP warm (update_ldp v,d + solve)", "peer",
                         decl=pre + f"static const int dq_sense0[QM] = {_c_ints(np.where(eq, 5, 0))};\n"
                              "static double dq_ws[512]; static hb_daqp_problem dq_qp; static int dq_sense[QM];\n"
                              "static double dq_H[QN*QN], dq_A[QM*QN], dq_f[QN], dq_bl[QM], dq_bu[QM], dq_x[QN], dq_lam[QM];\n",
                         reset="{ double t; if (dq_qp.n) { FREE_WS(dq_ws); FREE_LDP(dq_ws); } memset(dq_ws,0,sizeof dq_ws);"
                               " memcpy(dq_H,D[20],sizeof dq_H); memcpy(dq_A,D[21],sizeof dq_A); memcpy(dq_sense,dq_sense0,sizeof dq_sense);"
                               " memcpy(dq_f,D[22],sizeof dq_f); memcpy(dq_bl,D[23],sizeof dq_bl); memcpy(dq_bu,D[24],sizeof dq_bu);"
                               " dq_qp.n=QN;dq_qp.m=QM;dq_qp.ms=0;dq_qp.H=dq_H;dq_qp.f=dq_f;dq_qp.A=dq_A;dq_qp.blower=dq_bl;"
                               "dq_qp.bupper=dq_bu;dq_qp.sense=dq_sense;dq_qp.break_points=NULL;dq_qp.nh=0;dq_qp.problem_type=0;"
                               " if (SETUP_DAQP(&dq_qp, dq_ws, &t) < 0) return 3; }",
                         step="{ hb_daqp_result rs; int j; memcpy(dq_f,D[22]+(size_t)i*QN,sizeof dq_f);"
                              " memcpy(dq_bl,D[23]+(size_t)i*QM,sizeof dq_bl); memcpy(dq_bu,D[24]+(size_t)i*QM,sizeof dq_bu);"
                              " UPDATE_LDP(4+8, dq_ws, &dq_qp); rs.x=dq_x; rs.lam=dq_lam; DAQP_SOLVE(&rs, dq_ws);"
                              " if (rs.exitflag < 1) HB_FAIL(); for(j=0;j<QNU;j++) uo[j]=dq_x[QIU+j]*q_su[j]; }"))
        data["fn_daqp"] = fn
    else:
        skipped["DAQP"] = why
    pre_used = fn is not None
    qg, why = _quadprog_ptr()
    if qg is not None and n > dense_max_n:
        skipped["quadprog"] = (f"skipped: dense Goldfarb-Idnani on n = {n} variables (above --dense-max-n "
                               f"{dense_max_n}; mpc1's n = 84 already takes milliseconds)")
    elif qg is not None:
        # columns of C: equalities (A_i, l_i), then A_i >= l_i (finite l), -A_i >= -u_i (finite u)
        lo_f = (L[0] > -1e19) & ~eq
        hi_f = (U[0] < 1e19) & ~eq
        if not (np.all((L > -1e19) == (L[0] > -1e19)) and np.all((U < 1e19) == (U[0] < 1e19))):
            skipped["quadprog"] = "skipped: the bound pattern changes between steps"
        else:
            rows = np.r_[np.nonzero(eq)[0], np.nonzero(lo_f)[0], np.nonzero(hi_f)[0]]
            sign = np.r_[np.ones(eq.sum() + lo_f.sum()), -np.ones(hi_f.sum())]
            src = np.r_[np.zeros(eq.sum() + lo_f.sum(), int), np.ones(hi_f.sum(), int)]  # 0: l, 1: u
            C = (A[rows] * sign[:, None]).T  # n x q (column-major storage = rows of C.T)
            data[25] = _arr(C.T)  # q x n row-major == n x q column-major
            nq = len(rows)
            r_ = min(n, nq)
            out.append(_Slot("quadprog C (qpgen2_, G and C copied outside the timer)", "peer",
                             decl=("" if pre_used else pre) + f"#define QQ {nq}\n#define QMEQ {int(eq.sum())}\n"
                                  f"static const int qq_row[QQ] = {_c_ints(rows)};\nstatic const int qq_src[QQ] = {_c_ints(src)};\n"
                                  f"static const double qq_sgn[QQ] = {_c_doubles(sign)};\n"
                                  f"static double qq_G[QN*QN], qq_C[QN*QQ], qq_b[QQ], qq_a[QN], qq_x[QN], qq_lg[QQ];"
                                  f" static int qq_ia[QQ]; static double qq_wk[2*QN+2*QQ+{r_ * (r_ + 5) // 2}+8];\n"
                                  "static void qq_prep(void){ memcpy(qq_G,D[20],sizeof qq_G); memcpy(qq_C,D[25],sizeof qq_C); }\n",
                             step="{ int j, na, it[2]; double ob; const double *l=D[23]+(size_t)i*QM, *u=D[24]+(size_t)i*QM,"
                                  " *q=D[22]+(size_t)i*QN; for(j=0;j<QQ;j++) qq_b[j] = qq_sgn[j]*(qq_src[j] ? u[qq_row[j]] : l[qq_row[j]]);"
                                  " for(j=0;j<QN;j++) qq_a[j]=-q[j];"
                                  " if (QPGEN2(qq_G,qq_a,QN,qq_x,qq_lg,&ob,qq_C,qq_b,QQ,QMEQ,qq_ia,&na,it,qq_wk,0)) HB_FAIL();"
                                  " for(j=0;j<QNU;j++) uo[j]=qq_x[QIU+j]*q_su[j]; }",
                             pre="qq_prep();"))
            data["fn_quadprog"] = qg
            pre_used = True
    else:
        skipped["quadprog"] = why
    try:
        from optctl.codegen.mpc_osqp import embedded_rho, generate_mpc_qp

        seq = {k: rec[k] for k in ("q", "l", "u", "x0", "y0", "x", "iters", "rho", "status")}
        seq["y"] = rec["yd"]
        rho = embedded_rho(seq)
        d = generate_mpc_qp(mpc, work / "mpcosqp", "pqm", rho, seq)
        srcs, incs = _osqp_sources(d, "pqm")
        out.append(_Slot(f"OSQP generated C (vectors mode, rho {rho:.3g}, warm)", "peer",
                         decl=("" if pre_used else pre) + '#include "pqm_qp.h"\n'
                              "static pqm_qp_ws om_ws; static double om_z[QN], om_y[QM], om_zn[QN], om_yn[QM];\n",
                         reset="memset(om_z,0,sizeof om_z); memset(om_y,0,sizeof om_y);",
                         step="{ int it, j, st = pqm_qp_solve(&om_ws, D[22]+(size_t)i*QN, D[23]+(size_t)i*QM, D[24]+(size_t)i*QM,"
                              " om_z, om_y, om_zn, om_yn, &it); if (st != 0) HB_FAIL();"
                              " memcpy(om_z,om_zn,sizeof om_z); memcpy(om_y,om_yn,sizeof om_y);"
                              " for(j=0;j<QNU;j++) uo[j]=om_z[QIU+j]*q_su[j]; }",
                         srcs=srcs, incs=incs))
        pre_used = True
    except Exception as exc:  # noqa: BLE001 - a benchmark reports, it does not crash
        skipped["OSQP"] = f"skipped: OSQP generation failed ({type(exc).__name__}: {exc})"
    if not pre_used and out:
        out[0].decl = pre + out[0].decl
    return out


_ACADOS_CONFIGS = (("acados FC qpOASES", "FULL_CONDENSING_QPOASES", "ac_fq"),
                   ("acados PC HPIPM (default)", "PARTIAL_CONDENSING_HPIPM", "ac_ph"))


def _acados_linear_slots(mpc, rec, data, skipped, work: Path, tag: str) -> list[_Slot]:
    at, lib, inc = _acados()
    if at is None:
        skipped["acados"] = lib
        return []
    nx, nu, N = mpc._nx_model, mpc.nu, mpc.N
    sx, su = mpc.sx, mpc.su
    As = mpc.A / sx[:, None] * sx[None, :]
    Bs = mpc.B / sx[:, None] * su[None, :]
    Q = mpc._scaled_Q(mpc.Qx)
    R = mpc._sR()
    Pn = mpc._sQ(mpc.Pn)
    S = rec["y"].shape[0]
    # stage data: yref_k = [x_bar_k / sx, u_bar_k / su] (k < N), yref_N = x_bar_N / sx; w / sx
    yref = np.concatenate([rec["xs"][:, :N, :] / sx, rec["us"] / su], axis=2)  # S, N, nx+nu
    data[30] = _arr(yref)
    data[31] = _arr(rec["xs"][:, N, :] / sx)
    data[32] = _arr(rec["w"] / sx)
    data[33] = _arr(rec["y"][:, :nx] / sx)
    u0 = mpc.initial_state(rec["y"][0])[mpc._sl["u_prev"]] / su
    import casadi as ca

    out = []
    for label, solver, P0 in _ACADOS_CONFIGS:
        P = f"{P0}_{tag}"  # one solver library name per problem: dlopen reuses a loaded name
        try:
            m = at.AcadosModel()
            m.name = P
            xa = ca.SX.sym("xa", nx + nu)
            u = ca.SX.sym("u", nu)
            p = ca.SX.sym("p", nx)
            m.x, m.u, m.p = xa, u, p
            m.disc_dyn_expr = ca.vertcat(ca.mtimes(ca.DM(As), xa[:nx]) + ca.mtimes(ca.DM(Bs), u) + p, u)
            ocp = at.AcadosOcp()
            ocp.model = m
            ocp.dims.N = N
            ocp.solver_options.tf = float(N)  # Ts = 1: acados scales stage costs by the interval
            ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
            ocp.cost.Vx = np.vstack([np.hstack([np.eye(nx), np.zeros((nx, nu))]), np.zeros((nu, nx + nu))])
            ocp.cost.Vu = np.vstack([np.zeros((nx, nu)), np.eye(nu)])
            ocp.cost.W = np.block([[Q, np.zeros((nx, nu))], [np.zeros((nu, nx)), R]])
            ocp.cost.yref = np.zeros(nx + nu)
            ocp.cost.Vx_e = np.hstack([np.eye(nx), np.zeros((nx, nu))])
            ocp.cost.W_e = Pn
            ocp.cost.yref_e = np.zeros(nx)
            c = ocp.constraints
            c.x0 = np.zeros(nx + nu)
            c.idxbu = np.arange(nu)
            c.lbu, c.ubu = mpc.u_lb / su, mpc.u_ub / su
            if mpc.du_lb is not None:  # u_k - u_{k-1} in [du_lb, du_ub] dt (on every stage, u_{-1} = u_prev)
                c.C = np.hstack([np.zeros((nu, nx)), -np.eye(nu)])
                c.D = np.eye(nu)
                c.lg, c.ug = mpc.du_lb / su, mpc.du_ub / su
            fin = np.isfinite(mpc.x_lb) | np.isfinite(mpc.x_ub)
            ib = np.nonzero(fin)[0]
            if ib.size:
                c.idxbx = ib
                c.lbx = np.clip(mpc.x_lb[ib] / sx[ib], -_BIG, _BIG)
                c.ubx = np.clip(mpc.x_ub[ib] / sx[ib], -_BIG, _BIG)
                c.idxbx_e, c.lbx_e, c.ubx_e = c.idxbx, c.lbx, c.ubx
                soft = mpc.qp.soft
                if soft is not None:  # the law's slack weights (scaled): 1/2 Z s^2 + z s, per stage here
                    js = np.nonzero(soft[ib])[0]
                    c.idxsbx = c.idxsbx_e = js
                    zl, Zl = np.asarray(mpc.qp._s_lin, float), np.asarray(mpc.qp._sq, float)
                    ocp.cost.zl = ocp.cost.zu = ocp.cost.zl_e = ocp.cost.zu_e = zl
                    ocp.cost.Zl = ocp.cost.Zu = ocp.cost.Zl_e = ocp.cost.Zu_e = Zl
            ocp.parameter_values = np.zeros(nx)
            so = ocp.solver_options
            so.integrator_type = "DISCRETE"
            so.nlp_solver_type = "SQP_RTI"
            so.hessian_approx = "GAUSS_NEWTON"
            so.qp_solver = solver
            so.print_level = 0
            gdir = _acados_build(at, ocp, work / P, P)
            uid = 34 + len(out)
            data[uid] = _arr(u0)
            out.append(_acados_c_slot(label, P, gdir, lib, inc, nx0=nx, nxa=nx + nu, nu=nu, N=N, x0_id=33, up_id=uid,
                                      yref_id=30, ny=nx + nu, yrefe_id=31, nye=nx, par_id=32, npar=nx,
                                      out_scale="q_su[j]"))
        except Exception as exc:  # noqa: BLE001 - a benchmark reports, it does not crash
            skipped[label] = f"skipped: acados generation/build failed ({type(exc).__name__}: {str(exc)[-300:]})"
    return out


def _linear_mpc(name: str, S: int, seed: int, work: Path, dense_max_n: int = 200) -> _Problem:
    from optctl.codegen.mpc_osqp import platform_mpc
    from optctl.codegen.package import generate

    n = 6 if name == "mpc6" else 1
    kind = "saturating" if name.endswith("saturating") else "smooth"
    mpc, mdl = platform_mpc(N=20, n=n)
    rec = _mpc_closed_loop(mpc, mdl, S, kind, seed)
    target = _TARGET[name]
    pkg = generate(target, work / target)
    from optctl.codegen.mpc_dense import dense_mpc_law

    # the package starts where the peers start: the law's state of the first measurement
    # (u_prev = the load-compensating force, as the Python MPC's and acados' u_prev); from
    # <P>_init's state (u_prev = 0) its first command is rate-limited 4 kN away (mpc6 step 0)
    x0 = np.asarray(dense_mpc_law(platform_mpc(N=20, n=n)[0], name=target).initial_state(rec["y"][0]), float)
    data: dict = {0: _arr(rec["y"]), 1: _arr(rec["r"]), 2: _arr(x0)}
    skipped: dict[str, str] = {}
    slots = [_optctl_slot(target, pkg, rec["y"].shape[1], rec["r"].shape[1], 0, 1, x0id=2)]
    slots += _qp_slots(mpc, rec, data, skipped, work, S, dense_max_n)
    slots += _acados_linear_slots(mpc, rec, data, skipped, work, name.replace("-", "_"))
    if "q_su" not in "".join(s.decl for s in slots):  # acados alone needs the scale table
        slots[0].decl += f"#define QNU {n}\nstatic const double q_su[QNU] = {_c_doubles(mpc.su)};\n"
    ref = "0.1 sin(2 pi t) m" if (kind == "smooth" and n == 1) else (
        "seeded multi-sine 0.05-0.15 m, 0.5-3 Hz" if kind == "smooth" else "+-0.15 m 1 Hz square wave")
    n_sat = int(np.sum(np.any(np.abs(rec["x"][:, mpc.qp.iu(0):mpc.qp.iu(0) + n] * mpc.su) >= 0.999 * mpc.u_ub, axis=1)))
    return _Problem(name, S, n, data, slots, skipped,
                    info=f"{S} steps of the Python LinearMPC closed loop ({n} leg(s), N = 20, {ref}, load seed {seed}); "
                         f"{n_sat} steps with |u0| at the force bound; Python OSQP: {int(rec['status'].sum())} QPs not solved, "
                         f"iterations max {int(rec['iters'].max())}")


# ----------------------------------------------------------------------------- NMPC
def _nmpc(S: int, seed: int, work: Path) -> _Problem:
    from optctl.codegen.package import generate
    from optctl.models.hydraulics import equilibrium_pressures, load_cylinder
    from optctl.mpc.nonlinear import HydraulicNMPC, cylinder_ode, rk4_map

    DT = 0.002
    cyl = load_cylinder("zju6dof")
    ctrl = HydraulicNMPC(cyl, m_kg=120.0, dt_s=DT, N=20, solver="rti", preview=True)
    Fd = 1250.0  # [N] load (as optctl bench mpc)
    plant = rk4_map(cylinder_ode(ctrl.cyl, ctrl.m_kg, friction="viscous", air_release=True), DT, 10)
    P1, P2 = equilibrium_pressures(Fd, ctrl.cyl)
    X = np.array([0.25, 0.0, P1, P2])
    s = ctrl.initial_state()
    Y, R = [], []
    n_sat = 0
    for k in range(S):
        r = 0.25 + 0.1 * np.sin(2 * np.pi * 3.0 * (k + np.arange(ctrl.N + 1)) * DT)
        y = np.r_[X, Fd]
        u, s, _ = ctrl.step(s, y, r)
        Y.append(y)
        R.append(r)
        n_sat += bool(abs(float(np.ravel(u)[0])) >= 0.999 * ctrl.u_max)
        X = np.asarray(plant(X, u[0], Fd)).ravel()
    Y, R = _arr(Y), _arr(R)
    pkg = generate("nmpc_rti", work / "nmpc_rti")
    data: dict = {0: Y, 1: R}
    ny, nr = Y.shape[1], R.shape[1]
    slots = [_optctl_slot("nmpc_rti", pkg, ny, nr, 0, 1)]
    # the same package through its split API: nmpc_rti_prepare, then nmpc_rti_feedback timed alone (PH)
    slots.append(_Slot("nmpc_rti split (prepare + feedback)", "optctl",
                       decl='#include "nmpc_rti_core.h"\nstatic nmpc_rti_ws os_ws; static nmpc_rti_params os_par;\n',
                       reset="nmpc_rti_params_default(&os_par); if (nmpc_rti_init(&os_ws, &os_par)) return 1;",
                       step=f"{{ nmpc_rti_info inf; double tf0; const double *yy = D[0] + (size_t)i*{ny};"
                            f" nmpc_rti_prepare(&os_ws, yy, D[1] + (size_t)i*{nr}); tf0 = now_ns();"
                            " nmpc_rti_feedback(&os_ws, yy, uo, &inf); if (PH) PH[(size_t)SLOT*PHS + i] = now_ns() - tf0;"
                            " if (inf.status != 0) HB_FAIL(); }",
                       note="split"))
    skipped: dict[str, str] = {}
    try:  # the former law (qrqp on the sparse KKT inside the graph), as a labelled alternative
        from optctl.codegen.package import generate_package
        from optctl.mpc.nonlinear import nmpc_cylinder_trajectory, nmpc_rti_target

        law_q = nmpc_rti_target()  # no codegen target any more: its package built here
        pq = generate_package(law_q, work / "nmpc_rti_qrqp", trajectory=nmpc_cylinder_trajectory(law_q))
        sq = _optctl_slot("nmpc_rti_qrqp", pq, ny, nr, 0, 1)
        sq.role, sq.name = "peer", "optctl nmpc_rti_qrqp_step (old: qrqp in the graph)"
        sq.decl = sq.decl.replace("o_ws", "oq_ws").replace("o_par", "oq_par").replace("o_r0", "oq_r0")
        sq.reset = sq.reset.replace("o_ws", "oq_ws").replace("o_par", "oq_par")
        sq.step = sq.step.replace("o_ws", "oq_ws").replace("o_r0", "oq_r0")
        slots.append(sq)
    except Exception as exc:  # noqa: BLE001 - a benchmark reports, it does not crash
        skipped["nmpc_rti_qrqp"] = f"skipped: {type(exc).__name__}: {str(exc)[-300:]}"
    slots += _acados_nmpc_slots(ctrl, Y, R, data, skipped, work)
    return _Problem("nmpc-saturating", S, 1, data, slots, skipped,
                    info=f"{S} steps of the Python HydraulicNMPC (RTI) closed loop on its RK4 plant (10 sub-steps, air "
                         f"release), r = 0.25 + 0.1 sin(2 pi 3 t) m, Fd = {Fd:g} N; {n_sat} steps with the valve "
                         f"command at its bound")


_ACADOS_NMPC_CONFIGS = (("acados RTI FC HPIPM", "FULL_CONDENSING_HPIPM", "an_fh"),
                        ("acados RTI PC HPIPM (default)", "PARTIAL_CONDENSING_HPIPM", "an_ph"))


def _acados_c_slot(label: str, P: str, gdir: Path, lib: str, inc: str, *, nx0: int, nxa: int, nu: int, N: int,
                   x0_id: int, up_id: int, yref_id: int, ny: int, yrefe_id: int, nye: int, par_id: int, npar: int,
                   out_scale: str, var: str | None = None, split: bool = False) -> _Slot:
    """The C of one acados solver (its own capsule ``var``): x0 = [D[x0_id] row, previous
    u], yref per stage, stage parameters, ``SQP_RTI`` solve, first u (times
    ``out_scale``) out. ``split``: the preparation phase (``rti_phase`` 1: linearise,
    condense) before x0 is set, then the feedback phase (``rti_phase`` 2, timed alone
    into ``PH``)."""
    V = var or P
    prep_set = (f" {{ int ph = 1; ocp_nlp_solver_opts_set({V}_cf, {P}_acados_get_nlp_opts({V}_c), \"rti_phase\", &ph); }}"
                if split else "")
    fb = (f" st = {P}_acados_solve({V}_c); {{ int ph = 2; double tf0; ocp_nlp_solver_opts_set({V}_cf,"
          f" {P}_acados_get_nlp_opts({V}_c), \"rti_phase\", &ph);" if split else "")
    fb_end = (f" tf0 = now_ns(); st |= {P}_acados_solve({V}_c); if (PH) PH[(size_t)SLOT*PHS + i] = now_ns() - tf0; }}"
              if split else f" st = {P}_acados_solve({V}_c);")
    setx0 = (f" memcpy(xa, D[{x0_id}]+(size_t)i*{nx0}, sizeof(double)*{nx0}); memcpy(xa+{nx0}, {V}_up, sizeof {V}_up);"
             f" ocp_nlp_constraints_model_set({V}_cf,{V}_dm,{V}_in,0,\"lbx\",xa);"
             f" ocp_nlp_constraints_model_set({V}_cf,{V}_dm,{V}_in,0,\"ubx\",xa);")
    stage = (f" for(j=0;j<{N};j++){{ ocp_nlp_cost_model_set({V}_cf,{V}_dm,{V}_in,j,\"yref\","
             f"(void*)(D[{yref_id}]+((size_t)i*{N}+j)*{ny})); {P}_acados_update_params({V}_c,j,"
             f"(double*)(D[{par_id}]+(size_t)i*{npar}),{npar}); }}"
             f" ocp_nlp_cost_model_set({V}_cf,{V}_dm,{V}_in,{N},\"yref\",(void*)(D[{yrefe_id}]+(size_t)i*{nye}));")
    body = (prep_set + stage + fb + setx0 + fb_end) if split else (setx0 + stage + fb_end)
    return _Slot(label, "peer",
                 decl=f'#include "acados_solver_{P}.h"\n#include "acados_c/ocp_nlp_interface.h"\n'
                      f"static {P}_solver_capsule *{V}_c = NULL; static ocp_nlp_config *{V}_cf; static ocp_nlp_dims *{V}_dm;"
                      f" static ocp_nlp_in *{V}_in; static ocp_nlp_out *{V}_out; static double {V}_up[{nu}];\n",
                 reset=f"if ({V}_c) {{ {P}_acados_free({V}_c); {P}_acados_free_capsule({V}_c); }}"
                       f" {V}_c = {P}_acados_create_capsule(); if ({P}_acados_create({V}_c)) return 4;"
                       f" {V}_cf = {P}_acados_get_nlp_config({V}_c); {V}_dm = {P}_acados_get_nlp_dims({V}_c);"
                       f" {V}_in = {P}_acados_get_nlp_in({V}_c); {V}_out = {P}_acados_get_nlp_out({V}_c);"
                       f" memcpy({V}_up, D[{up_id}], sizeof {V}_up);",
                 step=f"{{ double xa[{nxa}]; int j, st;{body} if (st != 0) HB_FAIL();"
                      f" ocp_nlp_out_get({V}_cf,{V}_dm,{V}_out,0,\"u\",{V}_up);"
                      f" for(j=0;j<{nu};j++) uo[j]={V}_up[j]*{out_scale}; }}",
                 incs=[str(gdir), inc, str(Path(inc) / "blasfeo" / "include"), str(Path(inc) / "hpipm" / "include"),
                       str(Path(inc) / "acados")],
                 libs=[f"-L{gdir}", f"-lacados_ocp_solver_{P}", f"-Wl,-rpath,{gdir}", f"-L{lib}", "-lacados",
                       "-lhpipm", "-lblasfeo", f"-Wl,-rpath,{lib}"],
                 note="split" if split else "")


def _acados_build(at, ocp, d: Path, P: str) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    ocp.code_export_directory = str(d / "c_generated_code")
    cwd = os.getcwd()
    os.chdir(d)
    try:
        at.AcadosOcpSolver.generate(ocp, json_file=str(d / f"{P}.json"))
        at.AcadosOcpSolver.build(str(d / "c_generated_code"), with_cython=False, verbose=False)
    finally:
        os.chdir(cwd)
    return d / "c_generated_code"


def _acados_nmpc_slots(ctrl, Y, R, data, skipped, work: Path) -> list[_Slot]:
    r"""acados' form of :class:`~optctl.mpc.nonlinear.HydraulicNMPC`'s OCP: scaled node
    state :math:`s = x / S` plus the previous command (for the increment cost), discrete
    dynamics :math:`s^+ = \Phi(S s, u, F_d) / S` (the law's RK4 map, a casADi
    expression), ``LINEAR_LS`` residuals :math:`[x_L - r_k, v - \dot r_k, u, u - u_{k-1}]`
    with weights ``q_x, q_v, r_u, r_du`` and terminal ``q_xN, q_vN``, ``|u| <= u_max``,
    hard stroke bounds on nodes 1..N, ``tf = N`` (``Ts = 1``: acados scales stage costs
    by the interval), Gauss-Newton ``SQP_RTI``. Unlike the law acados does not shift
    its previous iterate (its default warm start)."""
    at, lib, inc = _acados()
    if at is None:
        skipped["acados"] = lib
        return []
    import casadi as ca

    N, dt = ctrl.N, ctrl.dt_s
    Sx = np.asarray(ctrl.sx, float)
    Wt = ctrl.W
    refs = R  # (S, N + 1)
    vref = np.concatenate([(refs[:, 1:] - refs[:, :-1]) / dt, (refs[:, -1:] - refs[:, -2:-1]) / dt], axis=1)
    S = Y.shape[0]
    yref = np.zeros((S, N, 4))
    yref[:, :, 0], yref[:, :, 1] = refs[:, :N], vref[:, :N]
    data[40] = _arr(yref)
    data[41] = _arr(np.stack([refs[:, N], vref[:, N]], axis=1))
    data[42] = _arr(Y[:, :4] / Sx)
    data[43] = _arr(Y[:, 4:5])
    data[44] = np.zeros(1)
    lo_x, hi_x = ctrl.lbw[ctrl._ix[1]], ctrl.ubw[ctrl._ix[1]]
    out = []
    for label, solver, P in _ACADOS_NMPC_CONFIGS:
        try:
            m = at.AcadosModel()
            m.name = P
            xa = ca.SX.sym("xa", 5)
            u = ca.SX.sym("u", 1)
            p = ca.SX.sym("Fd", 1)
            m.x, m.u, m.p = xa, u, p
            m.disc_dyn_expr = ca.vertcat(ctrl.Phi(ca.DM(Sx) * xa[:4], u, p) / ca.DM(Sx), u)
            ocp = at.AcadosOcp()
            ocp.model = m
            ocp.dims.N = N
            ocp.solver_options.tf = float(N)
            ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
            Vx = np.zeros((4, 5))
            Vx[0, 0], Vx[1, 1], Vx[3, 4] = Sx[0], Sx[1], -1.0
            ocp.cost.Vx = Vx
            ocp.cost.Vu = np.array([[0.0], [0.0], [1.0], [1.0]])
            ocp.cost.W = np.diag([Wt.q_x, Wt.q_v, Wt.r_u, Wt.r_du])
            ocp.cost.yref = np.zeros(4)
            Vxe = np.zeros((2, 5))
            Vxe[0, 0], Vxe[1, 1] = Sx[0], Sx[1]
            ocp.cost.Vx_e = Vxe
            ocp.cost.W_e = np.diag([Wt.q_xN, Wt.q_vN])
            ocp.cost.yref_e = np.zeros(2)
            c = ocp.constraints
            c.x0 = np.r_[Y[0, :4] / Sx, 0.0]
            c.idxbu, c.lbu, c.ubu = np.array([0]), np.array([-ctrl.u_max]), np.array([ctrl.u_max])
            c.idxbx, c.lbx, c.ubx = np.array([0]), np.array([lo_x]), np.array([hi_x])
            c.idxbx_e, c.lbx_e, c.ubx_e = c.idxbx, c.lbx, c.ubx
            ocp.parameter_values = np.array([float(Y[0, 4])])
            so = ocp.solver_options
            so.integrator_type = "DISCRETE"
            so.nlp_solver_type = "SQP_RTI"
            so.hessian_approx = "GAUSS_NEWTON"
            so.qp_solver = solver
            so.print_level = 0
            gdir = _acados_build(at, ocp, work / P, P)
            kw = dict(nx0=4, nxa=5, nu=1, N=N, x0_id=42, up_id=44, yref_id=40, ny=4, yrefe_id=41, nye=2, par_id=43,
                      npar=1, out_scale="1.0")
            out.append(_acados_c_slot(label, P, gdir, lib, inc, **kw))
            if solver == "FULL_CONDENSING_HPIPM":  # the same solver, split: preparation, then feedback
                out.append(_acados_c_slot(label + " split (prep + feedback)", P, gdir, lib, inc, var=P + "s",
                                          split=True, **kw))
        except Exception as exc:  # noqa: BLE001 - a benchmark reports, it does not crash
            skipped[label] = f"skipped: acados generation/build failed ({type(exc).__name__}: {str(exc)[-300:]})"
    return out


# ----------------------------------------------------------------------------- harness
def _build_and_run(pb: _Problem, work: Path, reps: int) -> dict:
    slots = pb.slots
    src = [_HEAD, f"#define NSLOT {len(slots)}\n#define NCMP {pb.ncmp}\n"]
    for j, s in enumerate(slots):
        src.append(f"#define SLOT {j}\n{s.decl}\n#undef SLOT\n")
    src.append("static int hb_reset(void){\n")
    for j, s in enumerate(slots):
        src.append(f"#define SLOT {j}\n  {{ {s.reset} }}\n#undef SLOT\n")
    src.append("  return 0;\n}\nstatic void hb_step(int w, long i, double *uo){\n  switch (w) {\n")
    for j, s in enumerate(slots):
        src.append(f"#define SLOT {j}\n  case {j}: {s.step} break;\n#undef SLOT\n")
    src.append("  }\n}\nstatic void hb_pre(int w){\n  switch (w) {\n")
    for j, s in enumerate(slots):
        if s.pre:
            src.append(f"  case {j}: {s.pre} break;\n")
    src.append("  default: break;\n  }\n}\n")
    src.append(_RUN)
    code = "".join(src)
    d = work / f"harness_{pb.name}"
    d.mkdir(parents=True, exist_ok=True)
    (d / "harness.c").write_text(code)
    incs = sorted({i for s in slots for i in s.incs})
    srcs = [x for s in slots for x in s.srcs]
    libs = [x for s in slots for x in s.libs if x]
    so = d / "harness.so"
    _run(["gcc", "-std=c99", "-O2", "-fPIC", "-shared", "-w", *[f"-I{i}" for i in incs], str(d / "harness.c"),
          *srcs, *libs, "-lm", "-o", str(so)])
    h = ctypes.CDLL(str(so))
    for k, v in pb.data.items():
        if isinstance(k, int):
            h.hb_set(ctypes.c_int(k), v.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
    for key in ("fn_daqp", "fn_quadprog"):
        if key in pb.data:
            ptrs = pb.data[key] if isinstance(pb.data[key], dict) else {4: pb.data[key]}
            for i, p in ptrs.items():
                h.hb_fn(ctypes.c_int(i), ctypes.c_void_p(p))
    steps = pb.S * reps
    T = np.zeros((len(slots), steps))
    SW = np.zeros((len(slots), steps), dtype=np.int32)
    U = np.zeros((len(slots), steps, pb.ncmp))
    PH = np.full((len(slots), pb.S), np.nan)
    FL = np.zeros((len(slots), steps), dtype=np.int32)
    dp = ctypes.POINTER(ctypes.c_double)
    h.hb_phase(PH.ctypes.data_as(dp), ctypes.c_long(pb.S))
    rc = h.hb_run(ctypes.c_long(pb.S), ctypes.c_long(reps), T.ctypes.data_as(dp),
                  SW.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), U.ctypes.data_as(dp),
                  FL.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
    if rc != 0:
        raise OptctlError(f"{pb.name}: harness reset failed (code {rc})")
    fails = [int(h.hb_fails(j)) for j in range(len(slots))]
    return {"T_ns": T, "SW": SW, "U": U, "fails": fails, "PH_ns": PH, "FL": FL}


def _stats(t_ns: np.ndarray, sw: np.ndarray) -> dict:
    us = t_ns / 1e3
    clean = us[sw == 0]
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "p999_us": float(np.percentile(us, 99.9)), "max_us": float(np.max(us)),
            "clean_steps": int(clean.size),
            "clean_p99_us": float(np.percentile(clean, 99)) if clean.size else float("nan"),
            "clean_max_us": float(np.max(clean)) if clean.size else float("nan")}


def run_peers(problems=PROBLEMS, steps: int = 2000, instances: int = 2000, reps: int = 10, seed: int = 0,
              workdir: Path | None = None, log=print, dense_max_n: int = 200) -> list[dict]:
    """Build and time every problem; returns the JSON rows (:data:`ROW_KEYS` plus
    ``note``, ``clean`` statistics, failures and the largest command difference)."""
    bad = [p for p in problems if p not in PROBLEMS]
    if bad:
        raise ConfigError(f"unknown problem(s) {bad}; choose from {', '.join(PROBLEMS)}")
    if shutil.which("gcc") is None or shutil.which("make") is None:
        raise ConfigError("optctl bench peers needs gcc and make on PATH")
    rows: list[dict] = []
    own = workdir is None
    work = Path(tempfile.mkdtemp(prefix="optctl_peers_")) if own else Path(workdir)
    try:
        for name in problems:
            sub = work / name
            sub.mkdir(parents=True, exist_ok=True)
            try:
                if name == "alloc8":
                    pb, r = _alloc8(instances, seed, sub), reps
                elif name == "nmpc-saturating":
                    pb, r = _nmpc(steps, seed, sub), 1
                else:
                    pb, r = _linear_mpc(name, steps, seed, sub, dense_max_n), 1
                res = _build_and_run(pb, sub, r)
            except Exception as exc:  # noqa: BLE001 - one problem failing must not hide the others
                log(f"{name}: not run ({type(exc).__name__}: {exc})")
                rows.append({**dict.fromkeys(ROW_KEYS), "problem": name, "optctl": _TARGET[name],
                             "peer": None, "note": f"not run: {type(exc).__name__}: {str(exc)[-500:]}"})
                continue
            log(f"{name}: {pb.info}")
            st = [_stats(res["T_ns"][j], res["SW"][j]) for j in range(len(pb.slots))]
            o = st[0]
            u0 = res["U"][0]
            split = {}  # optctl's split API (NMPC): feedback alone, preparation = step - feedback
            for j, s in enumerate(pb.slots[1:], start=1):
                if s.role == "optctl" and s.note == "split":
                    f = _stats(res["PH_ns"][j], res["SW"][j][-pb.S:])
                    pr = _stats(res["T_ns"][j][-pb.S:] - res["PH_ns"][j], res["SW"][j][-pb.S:])
                    split = {"optctl_total_split_median_us": st[j]["median_us"],
                             "optctl_total_split_p99_us": st[j]["p99_us"], "optctl_total_split_max_us": st[j]["max_us"],
                             **{f"optctl_feedback_{k}": v for k, v in f.items()},
                             **{f"optctl_prepare_{k}": v for k, v in pr.items()},
                             "optctl_split_failures": res["fails"][j],
                             "optctl_split_max_abs_u_diff": float(np.max(np.abs(res["U"][j] - u0)))}
            for j, s in enumerate(pb.slots[1:], start=1):
                if s.role == "optctl":
                    continue
                ok = res["FL"][j] == 0  # compare commands only where the peer reported a solution
                dev = np.max(np.abs(res["U"][j][ok] - u0[ok]), axis=1) if np.any(ok) else np.full(1, np.nan)
                du = float(np.max(dev))
                rows.append({"problem": name, "optctl": pb.slots[0].name,
                             "optctl_median_us": o["median_us"], "optctl_p99_us": o["p99_us"], "optctl_max_us": o["max_us"],
                             "peer": s.name, "peer_median_us": st[j]["median_us"], "peer_p99_us": st[j]["p99_us"],
                             "peer_max_us": st[j]["max_us"],
                             "optctl_clean_p99_us": o["clean_p99_us"], "peer_clean_p99_us": st[j]["clean_p99_us"],
                             "optctl_p999_us": o["p999_us"], "peer_p999_us": st[j]["p999_us"],
                             "optctl_clean_steps": o["clean_steps"], "peer_clean_steps": st[j]["clean_steps"],
                             "peer_failures": res["fails"][j], "max_abs_u_diff": du,
                             "median_abs_u_diff": float(np.median(dev)),
                             "note": pb.info, **split})
                if s.note == "split":  # its feedback phase alone (last pass over the instances)
                    f = _stats(res["PH_ns"][j], res["SW"][j][-pb.S:])
                    rows.append({**rows[-1], "peer": s.name.replace("(prep + feedback)", "feedback phase alone"),
                                 "peer_median_us": f["median_us"], "peer_p99_us": f["p99_us"],
                                 "peer_max_us": f["max_us"], "peer_clean_p99_us": f["clean_p99_us"],
                                 "peer_p999_us": f["p999_us"], "peer_clean_steps": f["clean_steps"]})
                    if split:  # optctl's feedback phase against this one (same run, same instances)
                        rows.append({**rows[-1], "optctl": "nmpc_rti_feedback (split)",
                                     "optctl_median_us": split["optctl_feedback_median_us"],
                                     "optctl_p99_us": split["optctl_feedback_p99_us"],
                                     "optctl_max_us": split["optctl_feedback_max_us"],
                                     "optctl_clean_p99_us": split["optctl_feedback_clean_p99_us"],
                                     "optctl_p999_us": split["optctl_feedback_p999_us"]})
            for peer, why in pb.skipped.items():
                rows.append({"problem": name, "optctl": pb.slots[0].name,
                             "optctl_median_us": o["median_us"], "optctl_p99_us": o["p99_us"], "optctl_max_us": o["max_us"],
                             "peer": peer, "peer_median_us": None, "peer_p99_us": None, "peer_max_us": None,
                             "note": why})
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)
    return rows


def _fmt(v) -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.1f}" if v >= 10 else f"{v:.2f}"


def print_table(rows: list[dict], out=print) -> None:
    out("| problem | optctl median / p99 / max [us] (p99 clean) | peer | peer median / p99 / max [us] (p99 clean) "
        "| ratio median | ratio p99 | max |du| |")
    out("|---|---|---|---|---|---|---|")
    for r in rows:
        if r.get("peer_median_us") is None:
            o = "-" if r.get("optctl_median_us") is None else (
                f"{_fmt(r['optctl_median_us'])} / {_fmt(r['optctl_p99_us'])} / {_fmt(r['optctl_max_us'])}")
            out(f"| {r['problem']} | {r['optctl']} {o} | {r['peer'] or '-'} | {r['note']} | | | |")
            continue
        out(f"| {r['problem']} | {r['optctl']} {_fmt(r['optctl_median_us'])} / {_fmt(r['optctl_p99_us'])} / "
            f"{_fmt(r['optctl_max_us'])} ({_fmt(r['optctl_clean_p99_us'])}) | {r['peer']} | "
            f"{_fmt(r['peer_median_us'])} / {_fmt(r['peer_p99_us'])} / {_fmt(r['peer_max_us'])} "
            f"({_fmt(r['peer_clean_p99_us'])}){' ' + str(r['peer_failures']) + ' failures' if r['peer_failures'] else ''} | "
            f"{r['optctl_median_us'] / r['peer_median_us']:.2f} | {r['optctl_p99_us'] / r['peer_p99_us']:.2f} | "
            f"{r['max_abs_u_diff']:.3g} |")
    for r in rows:  # the split RTI phases (NMPC)
        if r.get("optctl_feedback_median_us") is not None and r.get("peer_median_us") is not None \
                and "FC HPIPM split (prep" in str(r.get("peer")) and r.get("optctl") == "nmpc_rti_step":
            out(f"| {r['problem']} split phases | optctl feedback {_fmt(r['optctl_feedback_median_us'])} / "
                f"{_fmt(r['optctl_feedback_p99_us'])} / {_fmt(r['optctl_feedback_max_us'])}, preparation "
                f"{_fmt(r['optctl_prepare_median_us'])} / {_fmt(r['optctl_prepare_p99_us'])} / "
                f"{_fmt(r['optctl_prepare_max_us'])}, total {_fmt(r['optctl_total_split_median_us'])} / "
                f"{_fmt(r['optctl_total_split_p99_us'])} / {_fmt(r['optctl_total_split_max_us'])} | {r['peer']} total | "
                f"{_fmt(r['peer_median_us'])} / {_fmt(r['peer_p99_us'])} / {_fmt(r['peer_max_us'])} | "
                f"{r['optctl_total_split_median_us'] / r['peer_median_us']:.2f} | "
                f"{r['optctl_total_split_p99_us'] / r['peer_p99_us']:.2f} | "
                f"{r['optctl_split_max_abs_u_diff']:.3g} (split vs step) |")
    out("ratio = optctl / peer (> 1: optctl slower); p99 clean: steps without an involuntary context switch; "
        "max |du|: largest difference of the first command from optctl's over the steps the peer solved "
        "(N; valve units for the NMPC)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="optctl bench peers", description=DESCRIPTION)
    ap.add_argument("--problems", default=",".join(PROBLEMS), help=f"comma-separated subset of {','.join(PROBLEMS)}")
    ap.add_argument("--steps", type=int, default=2000, help="closed-loop steps of the MPC/NMPC problems")
    ap.add_argument("--instances", type=int, default=2000, help="alloc8 instances")
    ap.add_argument("--reps", type=int, default=10, help="alloc8: passes over the instances")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=str, default=None, help="write the rows as a JSON list to this file")
    ap.add_argument("--keep", type=str, default=None, help="build in this folder and keep it")
    ap.add_argument("--dense-max-n", type=int, default=200,
                    help="largest QP (variables) given to quadprog's dense solver (mpc6 has 498)")
    ap.add_argument("--pkg-opt", default="-O2", help="compiler optimisation of the optctl packages (timing: -O2)")
    a = ap.parse_args(argv)
    if a.steps < 1 or a.instances < 1 or a.reps < 1:
        raise ConfigError("--steps, --instances and --reps must be >= 1")
    # --pkg-opt holds for this call only: a -O0 test run must not leave later builds in the
    # same process (e.g. bench alloc --callgrind) at -O0 (it did: 18.1k vs 5.5k instructions)
    saved, _PKG_OPT[0] = _PKG_OPT[0], a.pkg_opt
    try:
        return _main(a)
    finally:
        _PKG_OPT[0] = saved


def _main(a: argparse.Namespace) -> int:
    la = os.getloadavg()
    print(f"# optctl bench peers: load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores; "
          f"seed {a.seed}; one process, timed in C (clock_gettime), solver order rotated every step")
    rows = run_peers([p.strip() for p in a.problems.split(",") if p.strip()], a.steps, a.instances, a.reps, a.seed,
                     Path(a.keep) if a.keep else None, dense_max_n=a.dense_max_n)
    print_table(rows)
    la = os.getloadavg()
    print(f"# load average after: {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
