"""Campaign engine speed: samples/s on 1 and 2 local workers, speed-up, engine overhead.

Runs the same campaign (``optctl sweep``) on a local Dask cluster of 1, then 2 worker
processes (each into its own temporary folder, the nominal gains tuned once and then
fixed), and reports for each the wall time of the sample phase (cluster start
included), samples/s and the speed-up of 2 workers over 1. The two campaigns' tables
are compared byte for byte (they must be identical).

**Engine overhead per sample** (the goal's number), measured warm and interleaved: a
1-worker Dask cluster and a plain spawned process without Dask (the *bare* side:
:func:`optctl.campaign.sample_result`, the experiment's own ``simulate`` calls, no
Dask, no record, no files) each run sample 0 first (its one-time warm-up: imports,
compiled code loaded, per-process caches — reported apart), then samples ``1..K``
alternately in ABBA order (bare, engine, engine, bare, ...) so the machine's load
moves both sides alike. The engine side is the task a campaign submits
(:func:`optctl.campaign.run_sample`) timed from this process (scheduling, pickling,
the record included); the bare side is timed the same way (a round trip to its
process). ``overhead = sum(engine) / sum(bare) - 1`` over the same samples, in wall
time and in the CPU time of the two processes (all threads: the Dask worker's event
loop, heartbeats and monitors count). Neither side runs in this process, which hosts
the cluster's scheduler.

The per-sample times of the campaigns themselves include each worker's first-sample
warm-up (imports, compiled code loaded: 2.35 s against 1.2 s per warm sample, measured
below), once per process; this bench compared them with warm bare runs before (+12.1 %
on 8 samples, session 4), which counted that warm-up as a per-sample cost. The rest was
Dask's worker defaults (the statistical stack profiler every 10 ms on the worker's
event loop, 100 ms memory and 500 ms system monitors, ``MALLOC_TRIM_THRESHOLD_``),
which the engine's local clusters now turn down
(:data:`optctl.campaign.engine.LOCAL_CLUSTER_CONFIG`). Measured (seed001-dob-cascade,
``--duration 4``, campaign seed 0, samples 1..8 rotating between a bare process, a
worker with Dask's defaults and one with the engine's settings, load average 3.0-3.4 on
2 cores): worker-process CPU per sample +8.6 % with Dask's defaults, +2.7 % with the
engine's (its event-loop thread 0.76 s -> 0.10 s over the run); ``optctl bench sweep
--samples 8 --duration 4 --bare 8`` (load 3.9-4.2): wall -1.7 %, CPU +2.7 %; at load
6.3-6.4 (``--bare 7``): wall +2.1 %, inside the task +1.5 %, CPU +2.0 %.

Measured 2026-12-24 (``optctl bench sweep --samples 200 --duration 4 --bare 6`` from a
pip-installed copy nobody edited, code digest ``dfcc20f5169959c3``; the samples run
:func:`optctl.runner.metrics_only`, 3.4 s each): 1 worker 1156 s, 2 workers 451 s, the
two tables identical; engine overhead +2.2 % wall, +1.9 % inside the task, +2.3 % CPU
(load 2.0 -> 1.4). The 2.56x speed-up of that run is not a clean number: a CI run
shared the cores during the 1-worker campaign (its samples took 5.8 s against 4.5 s
on 2 workers); session 5's quieter run gave 1.95x. Comparing the tables showed two
defects, both fixed: the table's header took the nominal run's metrics (the 2-worker
campaign, given the 1-worker one's gains, has no ``robust_ok_tuning_seed``), and an
edit of the checkout between the two campaigns changes the second one's samples
(hence the code digest, :func:`optctl.campaign.code_digest`).

Goals (issue 16): speed-up >= 1.8 on 2 workers, overhead <= 5 %. On a shared machine
the numbers include whatever else runs; the load average is printed.

Usage: ``optctl bench sweep [--experiment NAME] [--samples N] [--duration S]
[--vary SPEC ... | --vary none] [--bare K] [--tune-budget N] [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Sequence

__all__ = ["DESCRIPTION", "main", "measure_overhead"]

DESCRIPTION = "campaign engine (optctl sweep on Dask): samples/s on 1 and 2 workers, speed-up, overhead vs bare runs"


def _bare_sample(spec_dict: dict, index: int) -> dict:
    """Bare side: the sample's experiment run alone (no Dask, no record)."""
    from optctl.campaign import sample_result
    from optctl.campaign.engine import CampaignSpec

    t0 = time.perf_counter()
    sample_result(CampaignSpec.from_dict(spec_dict), index, extras=False)  # the work of a campaign task
    return {"inside_s": time.perf_counter() - t0}


def _pid() -> int:
    return os.getpid()


def _cpu(pid: int) -> float:
    import psutil

    t = psutil.Process(pid).cpu_times()
    return float(t.user + t.system)


def measure_overhead(spec_dict: dict, samples: Sequence[int], warm: int = 0) -> dict:
    """Interleaved same-sample timing of the engine's task against a bare run (module docstring).

    Parameters
    ----------
    spec_dict : dict
        :meth:`optctl.campaign.CampaignSpec.to_dict` of a campaign (gains fixed).
    samples : sequence of int
        The samples timed on both sides (each once per side).
    warm : int
        The sample each side runs first, untimed (its warm-up is reported).

    Returns
    -------
    dict
        ``engine_s`` / ``bare_s`` (lists, round trips from this process),
        ``engine_cpu_s`` / ``bare_cpu_s`` (process CPU per sample), ``engine_inside_s``
        / ``bare_inside_s`` (timed inside the task), ``warm_s`` (first sample, each side),
        ``overhead_wall`` / ``overhead_cpu`` (fractions), ``load`` (1-min load averages
        before and after).
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from optctl.campaign import run_sample
    from optctl.campaign.engine import _make_client

    from optctl.campaign.engine import LOCAL_CLUSTER_CONFIG

    load0 = os.getloadavg()[0]
    client, cluster = _make_client(1, None)
    # the bare process starts with the worker's thread settings (one BLAS thread: the
    # faster setting for these runs), inherited like the worker's from this process
    env = {k: str(v) for k, v in LOCAL_CLUSTER_CONFIG["distributed.nanny.pre-spawn-environ"].items()}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))
    try:
        try:
            bpid = pool.submit(_pid).result()  # spawns the process now, with ``env``
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        wpid = next(iter(client.run(_pid).values()))

        def engine(i):
            c0 = _cpu(wpid)
            t0 = time.perf_counter()
            rec = client.submit(run_sample, spec_dict, i, pure=False).result()
            return time.perf_counter() - t0, _cpu(wpid) - c0, rec["elapsed_s"]

        def bare(i):
            c0 = _cpu(bpid)
            t0 = time.perf_counter()
            r = pool.submit(_bare_sample, spec_dict, i).result()
            return time.perf_counter() - t0, _cpu(bpid) - c0, r["inside_s"]

        sides = {"engine": engine, "bare": bare}
        warm_s = {k: f(warm)[0] for k, f in sides.items()}
        got: dict[str, list[tuple[float, float, float]]] = {"engine": [], "bare": []}
        for n, i in enumerate(samples):
            order = ("bare", "engine") if n % 2 == 0 else ("engine", "bare")
            for k in order:
                got[k].append(sides[k](i))
    finally:
        pool.shutdown()
        client.close()
        if cluster is not None:
            cluster.close()
    out: dict = {"samples": list(samples), "warm_s": warm_s, "load": [load0, os.getloadavg()[0]]}
    for k, rows in got.items():
        out[f"{k}_s"] = [r[0] for r in rows]
        out[f"{k}_cpu_s"] = [r[1] for r in rows]
        out[f"{k}_inside_s"] = [r[2] for r in rows]
    out["overhead_wall"] = sum(out["engine_s"]) / sum(out["bare_s"]) - 1
    out["overhead_cpu"] = sum(out["engine_cpu_s"]) / sum(out["bare_cpu_s"]) - 1
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="optctl bench sweep", description=DESCRIPTION)
    ap.add_argument("--experiment", default="seed001-dob-cascade", help="experiment (default seed001-dob-cascade)")
    ap.add_argument("--samples", type=int, default=200, help="samples per campaign (default 200)")
    ap.add_argument("--duration", type=float, default=4.0, help="simulated time per sample [s] (default 4)")
    ap.add_argument("--vary", action="append", default=None,
                    help="--vary of the campaign (default: the experiment's uncertainty set; none: seed only)")
    ap.add_argument("--bare", type=int, default=6,
                    help="samples timed interleaved, bare and on the engine, for the overhead (default 6)")
    ap.add_argument("--tune-budget", type=int, default=None, help="cap on the nominal rig's gain searches")
    ap.add_argument("--seed", type=int, default=0, help="campaign seed")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep the two campaign folders here (w1/, w2/) instead of a temporary folder")
    a = ap.parse_args(argv)
    if a.keep is not None and a.keep.exists() and any(a.keep.iterdir()):
        print(f"optctl bench sweep: error: --keep {a.keep} is not empty; give a new or empty folder")
        return 2

    from optctl.campaign import load_spec, run_campaign

    vary = None if a.vary is None else ([] if a.vary == ["none"] else a.vary)
    rows = []
    gains = None
    tables = []
    codes: list[str | None] = []
    with (nullcontext(str(a.keep)) if a.keep is not None
          else tempfile.TemporaryDirectory(prefix="optctl-bench-sweep-")) as tmp:
        for k in (1, 2):
            out = Path(tmp) / f"w{k}"
            t0 = time.perf_counter()
            res = run_campaign(a.experiment, out, samples=a.samples, vary=vary, duration_s=a.duration, seed=a.seed,
                               workers=k, gains=gains, tune_budget=a.tune_budget, progress=True, report=False)
            total = time.perf_counter() - t0
            gains = res.spec.gains
            codes.append(res.spec.code)
            tables.append((out / "samples.csv").read_bytes())
            busy = [r["elapsed_s"] for r in res.records if r.get("elapsed_s") is not None]
            rows.append((k, res.wall_s, total, a.samples / res.wall_s, sum(busy) / max(len(busy), 1), res.failed))
        spec, _ = load_spec(Path(tmp) / "w1")
    n_ov = max(0, min(a.bare, a.samples - 1))
    ov = measure_overhead(spec.to_dict(), range(1, n_ov + 1)) if n_ov else None
    print(f"\n{a.experiment}: {a.samples} samples x {a.duration:g} s, vary {list(spec.vary) or 'noise seed only'}, "
          f"{('sampled plants ' + ('parametric, one compiled fused loop per controller for the campaign' if spec.plant_compiled else 'in the CasADi VM')) if spec.vary else 'nominal plant (fused compiled loop)'}; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'workers':>7} {'sample phase [s]':>17} {'total [s]':>10} {'samples/s':>10} {'s/sample (worker)':>18} "
          f"{'failed':>7}")
    for k, wall, total, rate, per, failed in rows:
        print(f"{k:>7} {wall:>17.2f} {total:>10.2f} {rate:>10.3f} {per:>18.2f} {failed:>7}")
    print(f"speed-up 2 workers / 1 worker: {rows[1][3] / rows[0][3]:.2f}x (goal >= 1.8x)")
    if ov is not None:
        n = len(ov["samples"])
        print(f"engine overhead, samples 1..{n} interleaved (ABBA), warm, each side in its own process "
              f"(load {ov['load'][0]:.1f} -> {ov['load'][1]:.1f}):")
        print(f"  wall per sample: engine {sum(ov['engine_s']) / n:.3f} s vs bare {sum(ov['bare_s']) / n:.3f} s "
              f"-> {100 * ov['overhead_wall']:+.1f} % (goal <= 5 %)")
        ei, bi = sum(ov["engine_inside_s"]) / n, sum(ov["bare_inside_s"]) / n
        print(f"  inside the task (a campaign queues tasks ahead: no round trip between samples): "
              f"engine {ei:.3f} s vs bare {bi:.3f} s -> {100 * (ei / bi - 1):+.1f} %")
        print(f"  process CPU per sample: engine {sum(ov['engine_cpu_s']) / n:.3f} s vs bare "
              f"{sum(ov['bare_cpu_s']) / n:.3f} s -> {100 * ov['overhead_cpu']:+.1f} %")
        print(f"  first sample (one-time warm-up per process, not counted): engine {ov['warm_s']['engine']:.2f} s, "
              f"bare {ov['warm_s']['bare']:.2f} s")
    if codes[0] != codes[1]:
        # the optctl files changed on disk between the two campaigns (an edit while the bench
        # ran): the tables come from two versions and their comparison says nothing
        print(f"the optctl code changed between the two campaigns (digest {codes[0]} -> {codes[1]}): "
              "the tables are not comparable; rerun on a checkout nobody edits")
        return 1
    print(f"1-worker and 2-worker tables identical: {'yes' if tables[0] == tables[1] else 'NO'} "
          f"(code digest {codes[0]})")
    return 0 if tables[0] == tables[1] else 1
