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

``--fast [--daqp-src DIR] [--solves 20000]`` times, in one C process on the 2000
reachable instances of :func:`optctl.codegen.alloc_law.alloc_trajectory`, the certified
2-D dual active set of ``alloc8`` (:mod:`optctl.codegen.alloc_fast`, its generated C)
against DAQP's C (``daqp_quadprog`` per step, and one workspace updated with
``daqp_update_ldp`` + ``daqp_solve``, warm), both DAQP forms including forming
``H = I + 2 rho P_N`` from ``J`` in C; the solver order rotates every step and steps with
an involuntary context switch (``getrusage``) are also reported separately. quadprog has
no C entry point here: it is timed from Python against the same generated C called
through ctypes (both with the Python-call overhead).
``--callgrind [--samples 2000] [--keep DIR]`` counts instructions per step instead
(valgrind callgrind, independent of the machine's load): the alloc8 package's
``alloc8_step`` and DAQP warm with ``H`` formed in C, in the ``optctl bench peers``
harness on its reachable instances (:func:`callgrind_counts`).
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

__all__ = ["DESCRIPTION", "main", "callgrind_counts", "shaking_table_geometry", "leg_jacobian", "pose_trajectory", "wrench_trajectory", "tight_wrenches"]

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
    ap.add_argument("--fast", action="store_true",
                    help="time alloc8's certified 2-D solver (C) against DAQP (C, --daqp-src) and quadprog, interleaved")
    ap.add_argument("--daqp-src", type=str, default=None,
                    help="csrc folder of the DAQP sdist (pip download --no-binary daqp --no-deps daqp)")
    ap.add_argument("--solves", type=int, default=20000, help="--fast: timed solves per solver")
    ap.add_argument("--callgrind", action="store_true",
                    help="instruction counts (valgrind callgrind, load-independent) of the alloc8 package's step and "
                         "of DAQP warm incl. forming H, on the `optctl bench peers` alloc8 instances")
    ap.add_argument("--keep", type=str, default=None, help="--callgrind: build in this folder and keep it")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # qpsolvers/osqp deprecation chatter
    if a.fast:
        return _main_fast(a)
    if a.callgrind:
        return _main_callgrind(a)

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


#: the process valgrind runs for ``--callgrind``: loads the harness built by the parent and
#: runs it once over the instances (numpy, ctypes and DAQP's extension only: no CasADi)
_CG_CHILD = r"""
import ctypes, sys
import numpy as np
sys.path.insert(0, sys.argv[2])
from optctl.bench.peers import _daqp_ptrs
d = sys.argv[1]
Y = np.ascontiguousarray(np.load(d + "/Y.npy"))
R = np.zeros(1)
h = ctypes.CDLL(d + "/harness_alloc8/harness.so")
dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
h.hb_set(0, Y.ctypes.data_as(dp)); h.hb_set(1, R.ctypes.data_as(dp))
fn, why = _daqp_ptrs()
for i, p in fn.items():
    h.hb_fn(ctypes.c_int(i), ctypes.c_void_p(p))
S, NS = Y.shape[0], int(sys.argv[3])
T = np.zeros((NS, S)); SW = np.zeros((NS, S), np.int32); U = np.zeros((NS, S, 8)); FL = np.zeros((NS, S), np.int32)
PH = np.zeros((NS, S)); h.hb_phase(PH.ctypes.data_as(dp), ctypes.c_long(S))
rc = h.hb_run(ctypes.c_long(S), ctypes.c_long(1), T.ctypes.data_as(dp), SW.ctypes.data_as(ip), U.ctypes.data_as(dp),
              FL.ctypes.data_as(ip))
print("rc", rc, "fails", int(FL.sum()), "max_du", float(np.max(np.abs(U[1] - U[0]))))
"""


def _callgrind_inclusive(out_file: str) -> dict[str, int]:
    """Inclusive instruction counts per function name from ``callgrind_annotate``."""
    import re
    import subprocess

    txt = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", out_file],
                         capture_output=True, text=True, check=True).stdout
    counts: dict[str, int] = {}
    for ln in txt.splitlines():
        m = re.match(r"^\s*([\d,]+)\s+\(\s*[\d.]+%\)\s+\*?\s*(\S*?):(\w+)(\.\S+)?\s", ln)
        if m:
            k, v = m.group(3), int(m.group(1).replace(",", ""))
            counts[k] = max(counts.get(k, 0), v)
    return counts


def callgrind_counts(samples: int = 2000, seed: int = 0, keep: str | None = None) -> dict | None:
    """Instructions per step (valgrind callgrind, load-independent) of the alloc8 package's
    ``alloc8_step`` and of DAQP warm with ``H`` formed in C, on the reachable instances of
    ``optctl bench peers`` (same harness: :func:`optctl.bench.peers._alloc8`, optctl's and
    DAQP warm's slots only), one pass. ``None`` without valgrind or DAQP. Keys:
    ``alloc8_step``, ``alloc8_core``, ``a_form``, ``daqp_update_ldp``, ``daqp_solve``,
    ``daqp_warm`` (the last three summed), ``ratio``, ``native`` (medians [us] of the same
    build, one pass), ``child`` (the valgrind run's last line: failures, max |du|)."""
    import shutil
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from optctl.bench import peers
    from optctl.exceptions import OptctlError

    if shutil.which("valgrind") is None or shutil.which("callgrind_annotate") is None:
        return None
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="optctl_cg_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        S = int(samples)
        pb = peers._alloc8(S, seed, work, keep_osqp=False)
        if len(pb.slots) < 2 or not pb.slots[1].name.startswith("DAQP warm"):
            return None
        pb.slots = pb.slots[:2]  # optctl, DAQP warm: nothing else calls DAQP or forms H
        res = peers._build_and_run(pb, work, 1)  # builds the harness (and times it once, natively)
        np.save(work / "Y.npy", pb.data[0])
        (work / "cg_child.py").write_text(_CG_CHILD)
        out = str(work / "callgrind.out")
        root = str(Path(peers.__file__).resolve().parents[2])
        r = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable,
                            str(work / "cg_child.py"), str(work), root, "2"], capture_output=True, text=True)
        if r.returncode != 0:
            raise OptctlError(f"bench alloc --callgrind: valgrind failed:\n{r.stderr[-2000:]}")
        c = _callgrind_inclusive(out)
        parts = {k: c.get(k, 0) / S for k in ("alloc8_step", "alloc8_core", "a_form", "daqp_update_ldp", "daqp_solve")}
        if not all(parts.values()):  # e.g. a_form inlined into the harness: the DAQP side is not separable
            raise OptctlError(f"bench alloc --callgrind: functions not found in the profile: {parts}")
        parts["daqp_warm"] = parts["a_form"] + parts["daqp_update_ldp"] + parts["daqp_solve"]
        parts["ratio"] = parts["alloc8_step"] / parts["daqp_warm"]
        t = res["T_ns"] / 1e3
        parts["native"] = (float(np.median(t[0])), float(np.median(t[1])))
        parts["child"] = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ""
        return parts
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)


def _main_callgrind(a) -> int:
    """``--callgrind``: prints :func:`callgrind_counts`."""
    c = callgrind_counts(a.samples, a.seed, a.keep)
    if c is None:
        print("# optctl bench alloc --callgrind: skipped (valgrind or DAQP 0.11 not available)")
        return 0
    print(f"# optctl bench alloc --callgrind: {a.samples} reachable instances (alloc_trajectory seed {a.seed}), "
          f"one pass, instructions per step (valgrind callgrind; load-independent)")
    print(f"alloc8_step (package, incl. input checks and copies of the wrapper): {c['alloc8_step']:,.0f} "
          f"(core {c['alloc8_core']:,.0f})")
    print(f"DAQP warm incl. forming H in C: {c['daqp_warm']:,.0f} (a_form {c['a_form']:,.0f}, "
          f"daqp_update_ldp {c['daqp_update_ldp']:,.0f}, daqp_solve {c['daqp_solve']:,.0f})")
    print(f"ratio alloc8 / DAQP warm: {c['ratio']:.3f}")
    print(f"native timing of the same build (one pass, load-dependent): medians {c['native'][0]:.2f} / "
          f"{c['native'][1]:.2f} us, ratio {c['native'][0] / c['native'][1]:.2f}; {c['child']}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


_FAST_BENCH_C = r"""/* alloc8's certified 2-D solver vs DAQP (C), interleaved, order rotated every step */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <string.h>
#include <time.h>
#include <sys/resource.h>
#include "api.h"
#include "afq.h"
#include "alaw.h"
#include "alloc8_core.h"
static double now_ns(void){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return (double)t.tv_sec*1e9+(double)t.tv_nsec;}
static long nivcsw(void){struct rusage r;getrusage(RUSAGE_SELF,&r);return r.ru_nivcsw;}
static int cmp(const void*a,const void*b){double x=*(const double*)a,y=*(const double*)b;return (x>y)-(x<y);}
#define NL 8
#define NK 6
static double RHO;
/* DAQP's data: H = I + 2 rho P_N, P_N = I - J (J^T J)^{-1} J^T (Cholesky; upper triangle mirrored), bounds / s */
static void form_daqp(const double*y,double*H,double*A,double*bl,double*bu){
  const double*JT=y; const double*F=y+48,*lo=y+54,*hi=y+62; double G[NK][NK],L[NK][NK],K[NK][NL],iL[NK]; int i,j,q;
  double s=1.0; for(i=0;i<NL;i++){ if(fabs(lo[i])>s)s=fabs(lo[i]); if(fabs(hi[i])>s)s=fabs(hi[i]); }
  for(i=0;i<NK;i++)for(j=0;j<=i;j++){double v=0;for(q=0;q<NL;q++)v+=JT[i*NL+q]*JT[j*NL+q];G[i][j]=v;}
  for(j=0;j<NK;j++){double d=G[j][j];for(q=0;q<j;q++)d-=L[j][q]*L[j][q];L[j][j]=sqrt(d);
    for(i=j+1;i<NK;i++){double v=G[i][j];for(q=0;q<j;q++)v-=L[i][q]*L[j][q];L[i][j]=v/L[j][j];}}
  for(i=0;i<NK;i++)iL[i]=1.0/L[i][i];
  for(q=0;q<NL;q++)for(i=0;i<NK;i++){double v=JT[i*NL+q];for(j=0;j<i;j++)v-=L[i][j]*K[j][q];K[i][q]=v*iL[i];}
  for(i=0;i<NL;i++)for(j=i;j<NL;j++){double v=0;for(q=0;q<NK;q++)v+=K[q][i]*K[q][j];
    H[i*NL+j]=H[j*NL+i]=(i==j?1.0:0.0)+2*RHO*((i==j?1.0:0.0)-v);}
  memcpy(A,JT,sizeof(double)*48);
  for(i=0;i<NL;i++){bl[i]=lo[i]/s;bu[i]=hi[i]/s;} for(i=0;i<NK;i++){bl[NL+i]=F[i]/s;bu[NL+i]=F[i]/s;}
}
static void report(const char*nm,double*t,const int*sw,long N){
  long i,m=0; double*c=malloc(sizeof(double)*N); for(i=0;i<N;i++) if(!sw[i]) c[m++]=t[i];
  qsort(t,N,sizeof(double),cmp); qsort(c,m,sizeof(double),cmp);
  printf("\"%s\": {\"median_ns\": %.1f, \"p99_ns\": %.1f, \"p999_ns\": %.1f, \"max_ns\": %.1f, "
         "\"clean_steps\": %ld, \"clean_p99_ns\": %.1f, \"clean_max_ns\": %.1f}, ",
         nm,t[N/2],t[(long)(0.99*N)],t[(long)(0.999*N)],t[N-1],m,m?c[(long)(0.99*m)]:-1.0,m?c[m-1]:-1.0);
  free(c);}
int main(int argc,char**argv){
  long N=atol(argv[1]); FILE*f=fopen(argv[2],"rb"); int S,i,m; RHO=atof(argv[3]);
  if(!f||fread(&S,sizeof(int),1,f)!=1) return 1;
  double*D=malloc(sizeof(double)*70*S); if(fread(D,sizeof(double),70*(size_t)S,f)!=(size_t)(70*S)) return 1;
  double*T[5]; int*SW[5]; for(m=0;m<5;m++){T[m]=malloc(sizeof(double)*N);SW[m]=malloc(sizeof(int)*N);}
  /* the whole alloc8 law step (certified first / exhaustive only) from the recorded states */
  FILE*fx=fopen(argv[4],"rb"); double*X=malloc(sizeof(double)*24*S), P[19];
  if(!fx||fread(X,sizeof(double),24*(size_t)S,fx)!=(size_t)(24*S)||fread(P,sizeof(double),19,fx)!=19) return 1;
  double lu[8],lx[24],lst,ldg[8],lu0[8],lx0[24],lst0,ldg0[8],lawdev=0; const double* larg[256]; double* lres[256];
  static double lw[40000]; static casadi_int liw[4000];
  { casadi_int na,nr,ni,nw; alloc_fast_qp_work(&na,&nr,&ni,&nw); if(na>256||nr>256||ni>64||nw>8192) return 3;
    alloc8_slow_work(&na,&nr,&ni,&nw); if(na>256||nr>256||ni>4000||nw>40000) return 3; /* the package core's sizes */
    alloc8x_work(&na,&nr,&ni,&nw); if(na>256||nr>256||ni>4000||nw>40000) return 3; }
  double H[64],A[48],bl[14],bu[14],fvec[8],x[8],lam[14],xw[8],lamw[14]; int sense[14];
  double w1[8],z8[8],rho=RHO; for(i=0;i<8;i++){w1[i]=1;z8[i]=0;fvec[i]=0;}
  double fo[8],ok,it; static double wk[8192]; static casadi_int iw[64]; const double* arg[256]; double* res[256];
  DAQPSettings st; daqp_default_settings(&st);
  DAQPProblem qw; DAQPWorkspace work; DAQPResult rw; int sensew[14]; double Hw[64],Aw[48],blw[14],buw[14];
  for(i=0;i<14;i++) sensew[i]= i>=8 ? 5 : 0;  /* rows 8..13: J^T x = F (active, immutable) */
  form_daqp(D,Hw,Aw,blw,buw);
  qw.n=8;qw.m=14;qw.ms=8;qw.H=Hw;qw.f=fvec;qw.A=Aw;qw.blower=blw;qw.bupper=buw;qw.sense=sensew;
  qw.break_points=NULL;qw.nh=0;qw.problem_type=0;
  memset(&work,0,sizeof(work)); double setup_t; if(setup_daqp(&qw,&work,&setup_t)<0) return 2;
  rw.x=xw; rw.lam=lamw;
  double dev_cold=0,dev_warm=0; int bad[3]={0,0,0}, maxit=0;
  for(long k=0;k<N;k++){
    const double*y=D+(k%S)*70; int r;
    for(r=0;r<5;r++){ int which=(int)((k+r)%5); double t0,t1; long c0=nivcsw();
      if(which==0){ arg[0]=y;arg[1]=y+48;arg[2]=y+54;arg[3]=y+62;arg[4]=w1;arg[5]=&rho;arg[6]=z8;
        res[0]=fo;res[1]=&ok;res[2]=&it;
        t0=now_ns(); alloc_fast_qp(arg,res,iw,wk,0); t1=now_ns();
        if(ok!=1.0) bad[0]++; if((int)it>maxit) maxit=(int)it;
      } else if(which==1){ DAQPProblem qp; DAQPResult rs;
        t0=now_ns(); form_daqp(y,H,A,bl,bu);
        for(i=0;i<14;i++) sense[i]= i>=8 ? 5 : 0;
        qp.n=8;qp.m=14;qp.ms=8;qp.H=H;qp.f=fvec;qp.A=A;qp.blower=bl;qp.bupper=bu;qp.sense=sense;
        qp.break_points=NULL;qp.nh=0;qp.problem_type=0; rs.x=x;rs.lam=lam;
        daqp_quadprog(&rs,&qp,&st); t1=now_ns(); if(rs.exitflag<1) bad[1]++;
      } else if(which>=3){ larg[0]=X+(k%S)*24; larg[1]=y; larg[2]=NULL; larg[3]=P;
        if(which==3){ lres[0]=lu;lres[1]=lx;lres[2]=&lst;lres[3]=ldg; t0=now_ns(); alloc8_core(larg,lres,liw,lw,0); t1=now_ns(); }
        else { lres[0]=lu0;lres[1]=lx0;lres[2]=&lst0;lres[3]=ldg0; t0=now_ns(); alloc8x(larg,lres,liw,lw,0); t1=now_ns(); }
      } else {
        t0=now_ns(); form_daqp(y,Hw,Aw,blw,buw);
        daqp_update_ldp(DAQP_UPDATE_Rinv+DAQP_UPDATE_M+DAQP_UPDATE_v+DAQP_UPDATE_d,&work,&qw);
        daqp_solve(&rw,&work); t1=now_ns(); if(rw.exitflag<1) bad[2]++;
      }
      T[which][k]=t1-t0; SW[which][k]=(nivcsw()!=c0);
    }
    double s=1.0; for(i=0;i<8;i++){ if(fabs(y[54+i])>s)s=fabs(y[54+i]); if(fabs(y[62+i])>s)s=fabs(y[62+i]); }
    for(i=0;i<8;i++){ double d=fabs(fo[i]/s-x[i]); if(d>dev_cold)dev_cold=d; d=fabs(fo[i]/s-xw[i]); if(d>dev_warm)dev_warm=d;
      d=fabs(lu[i]-lu0[i]); if(d>lawdev) lawdev=d; }
  }
  printf("{\"n\": %ld, ", N); report("fast",T[0],SW[0],N); report("daqp_cold",T[1],SW[1],N); report("daqp_warm",T[2],SW[2],N);
  report("law",T[3],SW[3],N); report("law_exhaustive",T[4],SW[4],N); printf("\"law_dev_N\": %.3g, ", lawdev);
  printf("\"not_ok\": [%d, %d, %d], \"max_iter_fast\": %d, \"dev_cold\": %.3g, \"dev_warm\": %.3g}\n",
         bad[0],bad[1],bad[2],maxit,dev_cold,dev_warm);
  return 0;}
"""


def _main_fast(a) -> int:
    """``--fast``: the module docstring's interleaved comparison (prints a table of ratios)."""
    import json
    import subprocess
    import tempfile
    from pathlib import Path

    import casadi as ca

    from optctl.codegen.alloc_fast import FAST_N_ITER, fast_qp_function
    from optctl.codegen.alloc_law import alloc_trajectory, allocation_law, home_jacobian

    fn = fast_qp_function(home_jacobian())
    law = allocation_law()
    Y, _ = alloc_trajectory(law, 2000, seed=a.seed, infeasible_every=0)
    print(f"# optctl bench alloc --fast: {len(Y)} reachable instances (seed {a.seed}), rho {a.rho}, "
          f"{a.solves} solves per solver, n_iter {FAST_N_ITER}; timed under the load of the machine "
          f"(compare ratios, not absolute numbers)")
    rows = []
    if a.daqp_src is None:
        print("DAQP C: skipped (pass --daqp-src DIR, the csrc folder of "
              "`pip download --no-binary daqp --no-deps daqp`)")
    else:
        src = Path(a.daqp_src)
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            cg = ca.CodeGenerator("afq.c", {"with_header": True, "prefix": "afq_"})
            cg.add(fn)
            cg.generate(str(d) + "/")
            law_x = allocation_law(n_iter=0, name="alloc8x")
            cg = ca.CodeGenerator("alaw.c", {"with_header": True, "prefix": "alaw_"})
            cg.add(law_x.function)
            cg.generate(str(d) + "/")
            from optctl.codegen.package import generate

            pkg = generate("alloc8", d / "alloc8")  # the shipped core: hand-written hot path + alloc8_slow
            xs, xk = [], law.initial_state(Y[0])
            for yk in Y:
                xs.append(xk)
                _, xk, _ = law.step(xk, yk, np.zeros(0))
            with open(d / "states.bin", "wb") as fh:
                np.concatenate([np.ravel(xs), law.default_params()]).astype(float).tofile(fh)
            with open(d / "seq.bin", "wb") as fh:
                np.array([len(Y)], np.int32).tofile(fh)
                for yk in Y:
                    np.asarray(yk[:70], float).tofile(fh)
            (d / "bench_fast.c").write_text(_FAST_BENCH_C)
            cmd = ["gcc", "-std=c99", "-O2", "-w", f"-I{src / 'include'}", f"-I{d}", str(d / "bench_fast.c"),
                   f"-I{pkg}", str(d / "afq.c"), str(d / "alaw.c"), str(pkg / "alloc8_core.c"),
                   *map(str, sorted((src / "src").glob("*.c"))), "-lm", "-o", str(d / "bench_fast")]
            subprocess.run(cmd, check=True, capture_output=True)
            r = subprocess.run([str(d / "bench_fast"), str(a.solves), str(d / "seq.bin"), repr(float(a.rho)),
                                str(d / "states.bin")],
                               capture_output=True, text=True, check=True)
        out = json.loads(r.stdout.strip().splitlines()[-1])
        print(f"C, one process, order rotated: not certified {out['not_ok'][0]}, DAQP not optimal "
              f"{out['not_ok'][1]}/{out['not_ok'][2]}, fast max iterations {out['max_iter_fast']}, "
              f"max |x_fast - x_daqp| {max(out['dev_cold'], out['dev_warm']):.2g} (scaled)")
        print(f"{'solver (C)':<34} {'median_us':>9} {'p99_us':>8} {'p99.9_us':>8} {'max_us':>8} "
              f"{'p99_clean_us':>12} {'ratio_med':>9} {'ratio_p99':>9}")
        base = out["fast"]
        for key, label in (("fast", "alloc8 certified 2-D (CasADi C)"), ("daqp_cold", "DAQP daqp_quadprog + form H"),
                           ("daqp_warm", "DAQP update_ldp+solve + form H"), ("law", "alloc8 package core (hand C)"),
                           ("law_exhaustive", "alloc8 law, exhaustive only (CasADi)")):
            v = out[key]
            print(f"{label:<34} {v['median_ns'] / 1e3:9.2f} {v['p99_ns'] / 1e3:8.2f} {v['p999_ns'] / 1e3:8.2f} "
                  f"{v['max_ns'] / 1e3:8.1f} {v['clean_p99_ns'] / 1e3:12.2f} "
                  f"{base['median_ns'] / v['median_ns']:9.2f} {base['p99_ns'] / v['p99_ns']:9.2f}")
            rows.append({"solver": key, **v})
        print("ratio = alloc8 certified / solver (<= 0.5: at least twice as fast); law steps include the "
              f"basis tracking and diagnostics, max |u_law - u_exhaustive| {out['law_dev_N']:.2g} N")
    # quadprog from Python vs the same generated C through ctypes (both pay the call overhead)
    try:
        import quadprog

        from optctl.codegen.build import compile_function

        cf = compile_function(fn)
        w1, z8 = np.ones(8), np.zeros(8)
        tq, tf, dev = [], [], 0.0
        for i in range(min(a.solves, 4000)):
            yk = Y[i % len(Y)]
            J, F, lo, hi = yk[:48].reshape(6, 8).T, yk[48:54], yk[54:62], yk[62:70]
            for which in ((0, 1) if i % 2 == 0 else (1, 0)):
                t0 = time.perf_counter()
                if which == 0:
                    f = np.asarray(cf(J, F, lo, hi, w1, a.rho, z8)[0]).ravel()
                    tf.append(time.perf_counter() - t0)
                else:
                    s = max(np.max(np.abs(lo)), np.max(np.abs(hi)), 1.0)
                    PN = np.eye(8) - J @ np.linalg.solve(J.T @ J, J.T)
                    xq = quadprog.solve_qp(np.eye(8) + 2 * a.rho * PN, z8, np.hstack([J, np.eye(8), -np.eye(8)]),
                                           np.r_[F / s, lo / s, -hi / s], meq=6)[0]
                    tq.append(time.perf_counter() - t0)
            dev = max(dev, float(np.max(np.abs(f / s - xq))))
        (fm, fp), (qm, qp) = _stats(tf), _stats(tq)
        print(f"Python calls: alloc8 certified (ctypes) median {fm:.1f} us p99 {fp:.1f} us; quadprog + form H "
              f"median {qm:.1f} us p99 {qp:.1f} us (ratio {fm / qm:.2f}); max |x - x_quadprog| {dev:.2g} (scaled)")
    except Exception as exc:  # noqa: BLE001 - a benchmark reports, it does not crash
        print(f"quadprog comparison unavailable: {exc}")
    return 0
