"""Benchmark of the generated embedded C packages (``optctl bench codegen``).

For every code-generation target (or the ones named on the command line):

- **C step time**, timed in C by the package's generated ``bench_<prefix>.c``
  (``make bench``): per-step ``clock_gettime(CLOCK_MONOTONIC)`` samples along the
  recorded trajectory, median and p99 minus the median timer overhead, and the
  batch mean (total time / steps), over ``--steps`` (default 2e5, at least 1e5);
- **CasADi from Python**: the law's ``casadi.Function`` called from Python with
  numpy arguments (median and p99 over ``--py-calls``), and the same function
  through :func:`optctl.codegen.build.compile_function` (ctypes);
- **SIL step**: the package through :class:`optctl.codegen.sil.CController`
  (ctypes, including the state copies of the explicit-state protocol);
- **static RAM**: ``sizeof(<prefix>_ws)``; **code size**: ``size`` of the two
  library objects (text, data, bss).

With ``--fuzz`` each package is instead built and run under
``-fsanitize=address,undefined -fno-sanitize-recover=all`` (``make sanitize``): the
trajectory replay and ``--fuzz-steps`` (default 1e5) random and adversarial steps
(NaN, +-Inf, +-1e308, denormals, -0, sign flips, 1e-30..1e30 magnitudes, random
parameter writes, NaN state writes, resets); any sanitizer report, non-finite command
or unflagged non-finite input fails the target.

With ``--mpc`` the OSQP embedded C of the linear MPC QP (:mod:`optctl.codegen.mpc_osqp`,
``parameters='vectors'``, rho fixed at the median of the adaptive Python solver's) is
timed instead: horizon 20 for one masked leg (83 variables) and for six legs (498
variables), C solve median/p99 over ``--steps`` solves (timed in C, cycling the QPs
of a recorded 400-step closed loop with their warm starts), iterations, the Python
OSQP solve on the same data, static RAM (data + bss of the library: OSQP's workspace
is static) and code size. With ``--alloc`` the allocation QP in C: ``alloc8`` (the
closed-form CasADi core, an ordinary target) against OSQP's embedded C in
``parameters='matrices'`` mode (``P`` and ``A`` change with ``J`` every step: numeric
refactorisation per solve), rho 1 and 0.1, over 1e5 solves cycling 2000 reachable
wrenches with warm starts; with ``--daqp-src DIR`` also DAQP's C from its PyPI sdist
(``daqp_quadprog`` per step).

Output: a table on stdout and, with ``--json PATH``, every number as JSON. The
machine is shared (2 cores), so medians are the meaningful figure; p99 and max
include preemption by other processes. No goal is asserted here.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["DESCRIPTION", "main", "bench_target", "fuzz_target", "bench_mpc_osqp"]

DESCRIPTION = "generated C packages: C step median/p99, CasADi-from-Python call, SIL call, sizeof(ws), code size"


def _time_calls(fn, n: int) -> tuple[float, float]:
    t = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        t[i] = time.perf_counter_ns() - t0
    return float(np.median(t)), float(np.percentile(t, 99))


def _size(objs: list[Path]) -> dict[str, int]:
    out = subprocess.run(["size", *map(str, objs)], capture_output=True, text=True, check=True).stdout
    tot = {"text": 0, "data": 0, "bss": 0}
    for line in out.splitlines()[1:]:
        parts = line.split()
        tot["text"] += int(parts[0])
        tot["data"] += int(parts[1])
        tot["bss"] += int(parts[2])
    return tot


def bench_target(name: str, steps: int = 200_000, py_calls: int = 3000, workdir: Path | None = None) -> dict:
    """Generate, build and time target ``name``; return the numbers (ns, bytes)."""
    from optctl.codegen.build import compile_function
    from optctl.codegen.package import generate
    from optctl.codegen.sil import CController
    from optctl.codegen.targets import targets

    tmp = tempfile.TemporaryDirectory() if workdir is None else None
    root = Path(tmp.name) if tmp is not None else Path(workdir)
    try:
        t0 = time.perf_counter()
        d = generate(name, root / name)
        gen_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        gen2 = generate(name, root / (name + "_again"))
        gen_cached_s = time.perf_counter() - t0
        del gen2
        mk = subprocess.run(["make", "-s", "-C", str(d), "all", f"bench_{name}"], capture_output=True, text=True)
        if mk.returncode != 0:
            raise RuntimeError(f"make failed for {name}:\n{mk.stderr[-2000:]}")
        run = subprocess.run([str(d / f"bench_{name}"), str(steps)], capture_output=True, text=True, check=True)
        c = json.loads(run.stdout.strip().splitlines()[-1])
        law = targets()[name][1]()
        traj = json.loads((d / f"{name}.json").read_text())
        x = law.initial_state()
        p = law.default_params()
        rng = np.random.default_rng(0)
        y = rng.standard_normal(law.ny) * 1e-3
        r = rng.standard_normal(law.nr) * 1e-3
        f = law.function
        py_med, py_p99 = _time_calls(lambda: f(x, y, r, p), py_calls)
        try:
            cf = compile_function(f, check_rc=False)
            cf_med, cf_p99 = _time_calls(lambda: cf.call_flat(x, y, r, p), py_calls)
        except Exception:  # noqa: BLE001 - e.g. a graph the ctypes path cannot build
            cf_med = cf_p99 = float("nan")
        sil = CController(d, law)
        s = sil.initial_state()
        sil_med, sil_p99 = _time_calls(lambda: sil.step(s, y, r, p), py_calls)
        # the library's objects, vendored solver sources (osqp/) included
        sizes = _size([d / f"{name}.o", d / f"{name}_core.o", *sorted(d.glob("*_qp.o")), *sorted(d.glob("osqp/**/*.o"))])
        return {
            "target": name,
            "dims": traj["dims"],
            "c_steps": c["n"],
            "c_median_ns": c["median_ns"],
            "c_p99_ns": c["p99_ns"],
            "c_p99_warm_ns": c.get("p99_warm_ns", float("nan")),
            "c_max_ns": c["max_ns"],
            "c_batch_mean_ns": c["batch_mean_ns"],
            "timer_overhead_ns": c["timer_overhead_ns"],
            "casadi_py_median_ns": py_med,
            "casadi_py_p99_ns": py_p99,
            "compiled_ctypes_median_ns": cf_med,
            "sil_step_median_ns": sil_med,
            "sil_step_p99_ns": sil_p99,
            "sizeof_ws_bytes": c["sizeof_ws"],
            "code_text_bytes": sizes["text"],
            "code_data_bytes": sizes["data"],
            "code_bss_bytes": sizes["bss"],
            "generate_s": gen_s,
            "generate_cached_s": gen_cached_s,
        }
    finally:
        if tmp is not None:
            tmp.cleanup()


def fuzz_target(name: str, steps: int = 100_000) -> dict:
    """Generate target ``name`` and run ``make sanitize`` on it; return the fuzz counts."""
    from optctl.codegen.package import generate

    with tempfile.TemporaryDirectory() as tmp:
        d = generate(name, Path(tmp) / name)
        t0 = time.perf_counter()
        # an instrumented -O2 build of a MB-size core (nmpc_rti: 1.3 MB) takes longer than the
        # fuzz and ~10 GB: build such a core at -O0 (the wrapper and the rest stay as they are)
        big = (d / f"{name}_core.c").stat().st_size > 1_000_000
        r = subprocess.run(["make", "-s", "-C", str(d), "sanitize", f"FUZZ_N={steps}",
                            *(["SAN_CORE_OPT=-O0"] if big else [])], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"sanitize failed for {name}:\n{r.stdout[-1500:]}\n{r.stderr[-1500:]}")
        out = json.loads(r.stdout.strip().splitlines()[-1])
        out["seconds"] = time.perf_counter() - t0
        out["replay"] = "PASS" if "PASS" in r.stdout else "?"
        return out


def bench_mpc_osqp(n_legs: int = 1, N: int = 20, solves: int = 100_000, seed: int = 0) -> dict:
    """Generate, build and time the OSQP embedded MPC QP (``n_legs`` masked legs,
    horizon ``N``); return the numbers (ns, bytes)."""
    from optctl.codegen.mpc_osqp import embedded_rho, generate_mpc_qp, platform_mpc, record_qp_sequence

    mpc, mdl = platform_mpc(N, n=n_legs)
    seq = record_qp_sequence(mpc, mdl, 400, seed)
    rho = embedded_rho(seq)
    name = f"mpc{N}_{n_legs}leg"
    with tempfile.TemporaryDirectory() as tmp:
        d = generate_mpc_qp(mpc, Path(tmp) / name, name, rho, seq)
        mk = subprocess.run(["make", "-s", "-C", str(d), "all", f"bench_{name}"], capture_output=True, text=True)
        if mk.returncode != 0:
            raise RuntimeError(f"make failed for {name}:\n{mk.stderr[-2000:]}")
        run = subprocess.run([str(d / f"bench_{name}"), str(solves), str(d / f"{name}_seq.bin")],
                             capture_output=True, text=True, check=True)
        c = json.loads(run.stdout.strip().splitlines()[-1])
        objs = [d / f"{name}_qp.o", *sorted((d / "osqp").rglob("*.o"))]
        sizes = _size(objs)
        ws = _size([d / "osqp" / f"{name}_workspace.o"])
    # the Python OSQP (MPCQP.solve, same data, warm starts and rho) for comparison
    qp = mpc.qp
    t = []
    for k in range(len(seq["q"])):
        qp.q, qp.l, qp.u = seq["q"][k], seq["l"][k], seq["u"][k]
        t0 = time.perf_counter_ns()
        qp.solve(seq["x0"][k], seq["y0"][k], rho)
        t.append(time.perf_counter_ns() - t0)
    return {
        "target": name, "n_var": qp.n, "n_con": qp.m, "rho": rho, "c_steps": c["n"],
        "c_median_ns": c["median_ns"], "c_p99_ns": c["p99_ns"], "c_max_ns": c["max_ns"],
        "iters_median": c["iters_median"], "iters_p99": c["iters_p99"], "not_solved": c["not_solved"],
        "python_osqp_median_ns": float(np.median(t)), "python_osqp_p99_ns": float(np.percentile(t, 99)),
        "static_ram_bytes": sizes["data"] + sizes["bss"], "workspace_data_bss_bytes": ws["data"] + ws["bss"],
        "code_text_bytes": sizes["text"],
    }


def bench_alloc_osqp(solves: int = 100_000, rho: float = 1.0) -> dict:
    """OSQP embedded C (``parameters='matrices'``: P and A change with J) of the 8x6
    allocation QP along 2000 reachable shaking-table wrenches, timed in C; with the
    largest deviation of the (Python, same settings) OSQP solution from ``alloc8``."""
    from optctl.codegen.alloc_law import allocation_law
    from optctl.codegen.mpc_osqp import alloc_qp_sequence, generate_qp_matrices

    Pp, Ap, seq = alloc_qp_sequence(2000, 0)
    law = allocation_law()
    x = law.initial_state(seq["y_law"][0])
    dev = 0.0
    for yk, fo in zip(seq["y_law"][:300], seq["f_osqp_N"][:300]):
        f, x, _ = law.step(x, yk, np.zeros(0))
        dev = max(dev, float(np.max(np.abs(f - fo))))
    name = "alloc8osqp"
    with tempfile.TemporaryDirectory() as tmp:
        d = generate_qp_matrices(Pp, Ap, seq, Path(tmp) / name, name, rho, name="alloc8 QP (OSQP)")
        mk = subprocess.run(["make", "-s", "-C", str(d), "all", f"bench_{name}"], capture_output=True, text=True)
        if mk.returncode != 0:
            raise RuntimeError(f"make failed for {name}:\n{mk.stderr[-2000:]}")
        run = subprocess.run([str(d / f"bench_{name}"), str(solves), str(d / f"{name}_seq.bin")],
                             capture_output=True, text=True, check=True)
        c = json.loads(run.stdout.strip().splitlines()[-1])
        sizes = _size([d / f"{name}_qp.o", *sorted((d / "osqp").rglob("*.o"))])
    return {"target": f"{name}_rho{rho:g}", "c_steps": c["n"], "c_median_ns": c["median_ns"],
            "c_p99_ns": c["p99_ns"], "iters_median": c["iters_median"], "iters_p99": c["iters_p99"],
            "not_solved": c["not_solved"], "static_ram_bytes": sizes["data"] + sizes["bss"],
            "code_text_bytes": sizes["text"], "max_dev_from_alloc8_N": dev}


_DAQP_BENCH_C = r"""/* DAQP (C, from the PyPI sdist) on the 8x6 allocation QP sequence: daqp_quadprog per
 * step (setup incl. its own allocation + solve, as the Python call does). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <time.h>
#include "api.h"
static double now_ns(void){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return (double)t.tv_sec*1e9+(double)t.tv_nsec;}
static int cmp(const void*a,const void*b){double x=*(const double*)a,y=*(const double*)b;return (x>y)-(x<y);}
int main(int argc,char**argv){
  long N=atol(argv[1]); FILE*f=fopen(argv[2],"rb"); int hdr[1]; if(fread(hdr,sizeof(int),1,f)!=1) return 1;
  int S=hdr[0]; long rec=64+8+48+14+14+8; double*D=malloc(sizeof(double)*rec*S); if(fread(D,sizeof(double),rec*S,f)!=(size_t)(rec*S)) return 1;
  double*t=malloc(sizeof(double)*N); double x[8], lam[14]; int sense[14]; double maxdev=0; int nbad=0;
  DAQPSettings st; daqp_default_settings(&st);
  for(long k=0;k<N;k++){
    double*r=D+(k%S)*rec; DAQPProblem qp; DAQPResult res; int i;
    for(i=0;i<14;i++) sense[i]= i>=8 ? 5 : 0;  /* rows 8..13: J^T f = F (equality: active+immutable) */
    qp.n=8; qp.m=14; qp.ms=8; qp.H=r; qp.f=r+64; qp.A=r+72; qp.blower=r+120; qp.bupper=r+134; qp.sense=sense;
    qp.break_points=NULL; qp.nh=0; qp.problem_type=0;
    res.x=x; res.lam=lam;
    double t0=now_ns(); daqp_quadprog(&res,&qp,&st); t[k]=now_ns()-t0;
    if(res.exitflag<1) nbad++;
    for(i=0;i<8;i++){double d=fabs(x[i]-r[148+i]); if(d>maxdev) maxdev=d;}
  }
  qsort(t,N,sizeof(double),cmp);
  printf("{\"n\": %ld, \"median_ns\": %.1f, \"p99_ns\": %.1f, \"not_optimal\": %d, \"max_dev_scaled\": %.3g}\n",N,t[N/2],t[(long)(0.99*N)],nbad,maxdev);
  return 0;}
"""


def bench_alloc_daqp(daqp_csrc: Path, solves: int = 100_000) -> dict:
    """DAQP's C (``csrc`` folder of the PyPI sdist: ``pip download --no-binary daqp
    --no-deps daqp``) on the same 2000 allocation QPs as :func:`bench_alloc_osqp`:
    ``daqp_quadprog`` per step (setup with its own heap allocation + solve, bounds as
    simple bounds, ``J^T f = F`` as immutable active rows), timed in C; with the
    largest deviation from ``alloc8`` (scaled units)."""
    from optctl.codegen.alloc_law import allocation_law
    from optctl.codegen.mpc_osqp import alloc_qp_sequence

    _, _, seq = alloc_qp_sequence(2000, 0)
    law = allocation_law()
    x = law.initial_state(seq["y_law"][0])
    n = 8
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        with open(d / "seq.bin", "wb") as fh:
            np.array([len(seq["y_law"])], dtype=np.int32).tofile(fh)
            for yk in seq["y_law"]:
                f, x, _ = law.step(x, yk, np.zeros(0))
                J = yk[:48].reshape(6, 8).T
                F, lo, hi = yk[48:54], yk[54:62], yk[62:70]
                sc = max(np.max(np.abs(lo)), np.max(np.abs(hi)))
                PN = np.eye(n) - J @ np.linalg.solve(J.T @ J, J.T)
                H = np.eye(n) + 0.2 * PN  # rho = 0.1, w = 1 (as alloc8's defaults)
                np.concatenate([H.ravel(), np.zeros(n), J.T.ravel(), np.r_[lo / sc, F / sc],
                                np.r_[hi / sc, F / sc], f / sc]).tofile(fh)
        (d / "bench_daqp.c").write_text(_DAQP_BENCH_C)
        src = Path(daqp_csrc)
        cmd = ["gcc", "-std=c99", "-O2", "-w", f"-I{src / 'include'}", str(d / "bench_daqp.c"),
               *map(str, sorted((src / "src").glob("*.c"))), "-lm", "-o", str(d / "bench_daqp")]
        subprocess.run(cmd, check=True, capture_output=True)
        r = subprocess.run([str(d / "bench_daqp"), str(solves), str(d / "seq.bin")], capture_output=True,
                           text=True, check=True)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    return {"target": "alloc8_daqp_c", "c_steps": out["n"], "c_median_ns": out["median_ns"],
            "c_p99_ns": out["p99_ns"], "not_optimal": out["not_optimal"],
            "max_dev_from_alloc8_scaled": out["max_dev_scaled"]}


def _main_alloc(a) -> int:
    rows = []
    try:
        r = bench_target("alloc8", max(100_000, a.steps), a.py_calls)
        rows.append(r)
        print(f"alloc8 (closed form, CasADi C): C median {r['c_median_ns'] / 1e3:.2f} us, p99 "
              f"{r['c_p99_ns'] / 1e3:.2f} us over {r['c_steps']} steps (recorded trajectory, 7 % unreachable "
              f"demands), ws {r['sizeof_ws_bytes']} B, text {r['code_text_bytes']} B")
    except Exception as exc:  # noqa: BLE001
        rows.append({"target": "alloc8", "error": str(exc)})
        print(f"alloc8 FAILED: {exc}")
    for rho in (1.0, 0.1):
        try:
            r = bench_alloc_osqp(max(100_000, a.steps), rho)
            rows.append(r)
            print(f"{r['target']} (OSQP embedded C, matrices): C median {r['c_median_ns'] / 1e3:.2f} us, p99 "
                  f"{r['c_p99_ns'] / 1e3:.2f} us, iterations median {r['iters_median']:.0f} p99 "
                  f"{r['iters_p99']:.0f}, RAM {r['static_ram_bytes']} B, text {r['code_text_bytes']} B, "
                  f"max |f - f_alloc8| {r['max_dev_from_alloc8_N']:.3g} N")
        except Exception as exc:  # noqa: BLE001
            rows.append({"target": f"alloc8osqp_rho{rho:g}", "error": str(exc)})
            print(f"alloc8osqp FAILED: {exc}")
    if a.daqp_src is not None:
        try:
            r = bench_alloc_daqp(a.daqp_src, max(100_000, a.steps))
            rows.append(r)
            print(f"DAQP C (daqp_quadprog per step, heap): C median {r['c_median_ns'] / 1e3:.2f} us, p99 "
                  f"{r['c_p99_ns'] / 1e3:.2f} us, not optimal {r['not_optimal']}, max |f - f_alloc8| "
                  f"{r['max_dev_from_alloc8_scaled']:.2g} (scaled)")
        except Exception as exc:  # noqa: BLE001
            rows.append({"target": "alloc8_daqp_c", "error": str(exc)})
            print(f"DAQP C FAILED: {exc}")
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0 if all("error" not in r for r in rows) else 1


def _main_mpc(a) -> int:
    rows = []
    hdr = (f"{'artefact':16s} {'n':>5s} {'m':>5s} {'C med':>9s} {'C p99':>9s} {'iters':>6s} "
           f"{'py osqp':>9s} {'RAM [B]':>9s} {'text [B]':>9s}")
    print(hdr)
    print("-" * len(hdr))
    for legs in (1, 6):
        try:
            r = bench_mpc_osqp(legs, 20, max(100_000, a.steps) if legs == 1 else max(10_000, a.steps // 10))
        except Exception as exc:  # noqa: BLE001
            print(f"mpc20_{legs}leg FAILED: {exc}")
            rows.append({"target": f"mpc20_{legs}leg", "error": str(exc)})
            continue
        rows.append(r)
        us = lambda v: f"{v / 1000:.1f}"  # noqa: E731
        print(f"{r['target']:16s} {r['n_var']:>5d} {r['n_con']:>5d} {us(r['c_median_ns']):>9s} "
              f"{us(r['c_p99_ns']):>9s} {r['iters_median']:>6.0f} {us(r['python_osqp_median_ns']):>9s} "
              f"{r['static_ram_bytes']:>9d} {r['code_text_bytes']:>9d}")
    print("times in microseconds; C timed in C (clock_gettime) over the solves shown in the JSON")
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0 if all("error" not in r for r in rows) else 1


def main(argv: list[str] | None = None) -> int:
    """``optctl bench codegen [NAME ...] [--steps N] [--py-calls N] [--json PATH]``."""
    from optctl.codegen.targets import targets

    ap = argparse.ArgumentParser(prog="optctl bench codegen", description=DESCRIPTION)
    ap.add_argument("names", nargs="*", help="targets (default: all)")
    ap.add_argument("--steps", type=int, default=200_000, help="C steps timed (>= 1e5)")
    ap.add_argument("--py-calls", type=int, default=3000)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--fuzz", action="store_true", help="run the sanitizer fuzz instead of timing")
    ap.add_argument("--fuzz-steps", type=int, default=100_000)
    ap.add_argument("--mpc", action="store_true", help="time the OSQP embedded MPC QP (1 and 6 legs, N=20)")
    ap.add_argument("--alloc", action="store_true",
                    help="allocation QP in C: alloc8 (closed form) vs OSQP embedded (matrices mode)")
    ap.add_argument("--daqp-src", type=Path, default=None,
                    help="with --alloc: DAQP's csrc folder (PyPI sdist) to time DAQP's C too")
    a = ap.parse_args(argv)
    if a.mpc:
        return _main_mpc(a)
    if a.alloc:
        return _main_alloc(a)
    steps = max(100_000, a.steps)
    names = a.names or sorted(targets())
    if a.fuzz and a.mpc:
        from optctl.codegen.mpc_osqp import fuzz_mpc_target

        bad = False
        for legs, cases in ((1, max(100_000, a.fuzz_steps)), (6, 10_000)):
            r = fuzz_mpc_target(legs, cases, 1)
            print(f"{r['target']:24s} cases {cases}  violations {r.get('violations')}  sanitizer report "
                  f"{r.get('sanitizer_report')}  ok {r.get('ok')}  degraded {r.get('positive')}  negative "
                  f"{r.get('negative')}  ({r.get('seconds', float('nan')):.1f} s)")
            bad = bad or bool(r.get("violations")) or bool(r.get("sanitizer_report"))
        return 1 if bad else 0
    if a.fuzz:
        rows = []
        for n in names:
            try:
                row = {"target": n, **fuzz_target(n, max(100_000, a.fuzz_steps))}
                print(f"{n:24s} replay {row['replay']}  steps {row['steps']}  ok {row['ok']}  degraded "
                      f"{row['degraded']}  error {row['error']}  nonfinite-in {row['nonfinite_inputs']}  "
                      f"param-writes {row['param_changes']}  ({row['seconds']:.1f} s)")
            except Exception as exc:  # noqa: BLE001
                row = {"target": n, "error": str(exc)}
                print(f"{n:24s} FAILED: {exc}")
            rows.append(row)
        if a.json is not None:
            a.json.write_text(json.dumps(rows, indent=1) + "\n")
        return 0 if all(isinstance(r.get("error", 0), int) for r in rows) else 1
    rows = []
    hdr = (f"{'target':24s} {'C med':>8s} {'C p99':>8s} {'p99 warm':>9s} {'C mean':>8s} {'casadi py':>10s} "
           f"{'ctypes':>8s} {'SIL':>8s} {'ws [B]':>8s} {'text [B]':>9s} {'gen [s]':>8s} {'cached':>7s}")
    print(hdr)
    print("-" * len(hdr))
    for n in names:
        try:
            row = bench_target(n, steps, a.py_calls)
        except Exception as exc:  # noqa: BLE001 - report and continue with the others
            print(f"{n:24s} FAILED: {exc}")
            rows.append({"target": n, "error": str(exc)})
            continue
        rows.append(row)
        us = lambda v: f"{v / 1000:.3f}"  # noqa: E731
        print(f"{n:24s} {us(row['c_median_ns']):>8s} {us(row['c_p99_ns']):>8s} {us(row['c_p99_warm_ns']):>9s} "
              f"{us(row['c_batch_mean_ns']):>8s} "
              f"{us(row['casadi_py_median_ns']):>10s} {us(row['compiled_ctypes_median_ns']):>8s} "
              f"{us(row['sil_step_median_ns']):>8s} {row['sizeof_ws_bytes']:>8d} {row['code_text_bytes']:>9d} "
              f"{row['generate_s']:>8.2f} {row['generate_cached_s']:>7.3f}")
    print("times in microseconds; C timed in C over", steps, "steps (clock_gettime, overhead subtracted);")
    print("p99 warm: without the first step of each pass over the recorded trajectory (a cold start)")
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0 if all("error" not in r for r in rows) else 1
