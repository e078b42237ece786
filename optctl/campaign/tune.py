r"""``optctl tune``: one controller's tuning on the campaign engine.

Two routes. An experiment that tunes by the shared policy
(:func:`optctl.tuning_policy.tune`, through its ``tune(name, duration_s, seed, **kw)``
method) and whose run takes no rig (seed003/004) tunes on every run: it is served by
:mod:`optctl.campaign.policy` alone (the search here, its simulations as Dask tasks,
each worker rebuilding the experiment's ``evaluate`` itself; no cache entry). An
experiment whose run caches its tuning through :func:`optctl.tuning.tuned_gains` —
a recorded search of :mod:`optctl.tuning`, or the policy's ``tune`` called inside
``tuned_gains`` (seed000, seed001) — takes the route below, with
:func:`optctl.campaign.policy.route_policy_tuning` sending the policy's simulations to
the workers too. The rest of this docstring is that route: an experiment tunes a
controller by its procedure through :func:`optctl.tuning.tuned_gains`, cached by rig
content hash and procedure hash. :func:`tune_controller` runs that procedure for
one controller, its evaluations as batches on the engine:

- **Client** (this process): runs the experiment under
  :func:`optctl.tuning.tune_only` (the target controller re-tuned, written to its
  cache entry, the run stopped there; every other controller served as usual, from
  its cache or its own procedure) and :func:`optctl.tuning.batch_evaluations`: the
  search itself runs here, each set of independent points (all grid points; the
  trial steps of one gain) going out as one batch.
- **Workers**: a candidate is plain data — the job (experiment, rig sections,
  duration, seed, budget, the other controllers' gains) and the gains. A worker
  rebuilds the experiment's tuning cost from the job once
  (:func:`optctl.tuning.capture_search`: the same run, stopped where the search
  starts, its cost kept in the worker process) and evaluates candidates on it. No
  compiled object or closure crosses processes; generated C is compiled (by content
  hash) on the worker's own host, as in a campaign.

Since the batches are exactly the points the sequential search evaluates one after
another (:mod:`optctl.tuning`), the log, the chosen gains and the cache entry are the
sequential ones whatever the worker count (``--workers 1`` evaluates in this process,
no cluster). The gains file written (``--out``) is what ``optctl codegen --gains``
reads: one JSON object ``{gain name: value}``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

from optctl.exceptions import ConfigError, ExperimentError

__all__ = ["TuneOutcome", "tune_controller", "evaluate_candidate", "check_controller_name", "engine_tuning"]

_WORKER_COSTS: dict[str, Callable[[dict[str, float]], float]] = {}
_WORKER_COSTS_MAX = 8


@dataclass
class TuneOutcome:
    """What :func:`tune_controller` did.

    Attributes
    ----------
    gains : dict
        ``{gain: value}`` chosen by the procedure.
    cost : float
        Its cost.
    evaluations : int
        Distinct cost evaluations made.
    cache_file : Path or None
        The experiment's tuning cache entry written (what ``optctl run NAME --rig``
        then uses); ``None`` for a policy experiment (it tunes on every run).
    out : Path or None
        The gains file written (``--out``).
    wall_s : float
        Wall time of the search [s].
    workers : int
        Processes that evaluated candidates (1: in this process).
    record : dict
        The cache entry's tuning summary (a policy experiment:
        :meth:`optctl.tuning_policy.TuningResult.to_dict`).
    """

    gains: dict[str, float]
    cost: float
    evaluations: int
    cache_file: Path | None
    out: Path | None
    wall_s: float
    workers: int
    record: dict[str, Any]


def check_controller_name(name: str) -> str:
    """A controller name as the experiments spell them (letters, digits, ``-_.``)."""
    if not isinstance(name, str) or not name or len(name) > 100 or any(
            not (ch.isalnum() or ch in "-_.") for ch in name):
        raise ConfigError(f"controller {name!r}: give a controller name of the experiment (e.g. cascade-dob, pid)")
    return name


def _job_key(job: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(job, sort_keys=True, default=float).encode()).hexdigest()[:20]


def _capture_cost(job: Mapping[str, Any]) -> Callable[[dict[str, float]], float]:
    """Rebuild the job's tuning cost: the experiment's run up to the target's search."""
    from optctl.rig import Rig
    from optctl.runner import Progress, resolve_experiment
    from optctl.tuning import SearchCaptured, capture_search, fixed_gains

    exp = resolve_experiment(job["experiment"])
    kw: dict[str, Any] = {}
    if job.get("rig_sections") is not None:
        kw["rig"] = Rig(job["rig_sections"], job["rig_name"])
    if job.get("retune"):
        kw["retune"] = True
    if job.get("tune_budget") is not None:
        kw["tune_budget"] = int(job["tune_budget"])
    with fixed_gains(job.get("resolved") or {}), capture_search(job["controller"]):
        try:
            exp.run(float(job["duration_s"]), int(job["seed"]), Progress(False), **kw)
        except SearchCaptured as cap:
            return cap.cost
    raise ExperimentError(f"{job['experiment']}: its run never started the tuning search of "
                          f"{job['controller']!r} on the worker; it cannot be distributed")


def evaluate_candidate(job: Mapping[str, Any], gains: Mapping[str, float]) -> float:
    """The task a worker runs: the cost of ``gains`` in ``job``'s tuning procedure.

    The cost is rebuilt once per job in the worker process (:func:`_capture_cost`) and
    kept (a few jobs, least recently used dropped).
    """
    key = _job_key(job)
    cost = _WORKER_COSTS.pop(key, None)
    if cost is None:
        cost = _capture_cost(job)
    _WORKER_COSTS[key] = cost
    while len(_WORKER_COSTS) > _WORKER_COSTS_MAX:
        del _WORKER_COSTS[next(iter(_WORKER_COSTS))]
    c = float(cost(dict(gains)))
    return c if math.isfinite(c) else math.inf


class _EngineMap:
    """``map_fn(cost, [gains])`` of :func:`optctl.tuning.batch_evaluations` on the engine."""

    def __init__(self, job: dict[str, Any], rec: dict[str, Any], client: Any, bar: Any) -> None:
        self.job = job
        self.rec = rec
        self.client = client
        self.bar = bar
        self.batches = 0

    def note_bound(self, bound: int) -> None:
        if self.bar is not None and bound and self.bar.total != bound:
            self.bar.total = int(bound)
            self.bar.refresh()

    def _tick(self) -> None:
        if self.bar is not None:
            self.bar.update(1)

    def __call__(self, cost: Callable, gains_list: Sequence[Mapping[str, float]]) -> list[float]:
        self.batches += 1
        if self.client is None:  # one worker: this process, the client's own cost
            out = []
            for g in gains_list:
                c = float(cost(dict(g)))
                out.append(c if math.isfinite(c) else math.inf)
                self._tick()
            return out
        from dask.distributed import as_completed

        controller = self.job.get("controller") or self.rec.get("current")
        if controller is None:  # a search outside tuned_gains (nothing to rebuild it from): here
            return [c if math.isfinite(c) else math.inf for c in (float(cost(dict(g))) for g in gains_list)]
        job = {**self.job, "controller": controller,
               "resolved": {c: dict(g) for c, g in self.rec["resolved"].items() if g is not None and c != controller}}
        futs = [self.client.submit(evaluate_candidate, job, dict(g), pure=False) for g in gains_list]
        pos = {f.key: i for i, f in enumerate(futs)}
        out: list[float] = [math.inf] * len(futs)
        try:
            for f in as_completed(futs):
                out[pos[f.key]] = float(f.result())  # a worker's error is the search's error
                self._tick()
        finally:
            for f in futs:
                if not f.done():
                    f.cancel()
        return out


def _check_out(out: str | os.PathLike[str] | None) -> Path | None:
    if out is None:
        return None
    out_path = Path(os.path.abspath(os.fspath(out)))
    if out_path.is_dir():
        raise ConfigError(f"--out {out_path}: is a folder; give a file name (gains.json)")
    if not out_path.parent.is_dir():
        raise ConfigError(f"--out {out_path}: folder {out_path.parent} does not exist; create it first")
    return out_path


def tune_controller(
    experiment: str,
    controller: str,
    *,
    rig: Any = None,
    duration_s: float | None = None,
    seed: int = 0,
    budget: int | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    out: str | os.PathLike[str] | None = None,
    progress: bool = True,
) -> TuneOutcome:
    """Run ``experiment``'s tuning of ``controller`` (module docstring).

    Parameters
    ----------
    experiment : str
        Experiment name or ``module:factory``: a policy experiment (a ``tune`` method,
        :mod:`optctl.campaign.policy`; ``rig`` and ``budget`` only if its ``tune``
        takes ``rig=`` / ``tune_budget=``), or one whose tuning goes through
        :func:`optctl.tuning.tuned_gains` (it takes ``rig=``).
    controller : str
        The controller to tune.
    rig : optctl.Rig or path, optional
        Rig (default: the experiment's built-in rig).
    duration_s : float, optional
        The run length the gains are for (part of the procedure: the tuning run is
        ``min(tuning length, duration)``; default the experiment's default duration,
        what ``optctl run NAME --rig FILE`` uses).
    seed : int
        Run seed (the procedure's noise seed derives from it, as in ``optctl run``).
    budget : int, optional
        Cap on distinct evaluations of the search (cached apart from the full one).
    workers : int, optional
        Local worker processes (default: the number of cores; 1: in this process).
    scheduler : str, optional
        ``tcp://host:port`` of a running Dask scheduler.
    client : dask.distributed.Client, optional
        Use this client.
    out : path, optional
        Write the gains ``{gain: value}`` there (the format of ``optctl codegen --gains``).
    progress : bool
        tqdm bar of evaluations on stderr.

    Raises
    ------
    ConfigError, ExperimentError
        Invalid options (before any work), or the experiment does not tune
        ``controller`` through a recorded search.
    """
    from optctl.campaign.engine import _accepts, _experiment, _make_client, _rig_class
    from optctl.fsutil import atomic_write_json
    from optctl.runner import Progress, validate_run_options
    from optctl.tuning import TuneDone, batch_evaluations, tune_only

    check_controller_name(controller)
    exp = _experiment(experiment)
    if sum(x is not None for x in (workers, scheduler, client)) > 1:
        raise ConfigError("give at most one of --workers and --scheduler")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"--workers must be an integer >= 1, got {workers!r}")
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, int) or budget < 1):
        raise ConfigError(f"--budget must be an integer >= 1, got {budget!r}")
    out_path = _check_out(out)
    from optctl.campaign.policy import is_policy_experiment, tune_policy_controller

    policy = is_policy_experiment(exp)
    if policy and not _accepts(exp.run, "rig"):  # tunes by the policy on every run: no cache (campaign.policy)
        if rig is not None and not isinstance(rig, _rig_class()):
            rig = _rig_class().coerce(rig)
        res, wall, n = tune_policy_controller(exp, exp.name if ":" not in experiment else experiment, controller,
                                              rig=rig, duration_s=duration_s, seed=seed, budget=budget,
                                              workers=workers, scheduler=scheduler, client=client, progress=progress)
        gains = {k: float(v) for k, v in res.gains.items()}
        if out_path is not None:
            from optctl.fsutil import atomic_write_json

            atomic_write_json(out_path, gains, indent=1)
        # no cache entry: a policy experiment tunes on every run
        return TuneOutcome(gains, float(res.cost) if math.isfinite(res.cost) else math.inf, len(res.log), None,
                           out_path, wall, n, res.to_dict())
    known = getattr(exp, "controllers", None)
    if policy and known is not None and controller not in tuple(known):
        raise ConfigError(f"controller {controller!r}: experiment {exp.name} has {', '.join(known)}; "
                          "give one of those")
    if not _accepts(exp.run, "rig"):
        raise ExperimentError(f"experiment {exp.name}: its run() takes no rig=, so it has no cached tuning "
                              "procedure to run; tune it with optctl run --retune")
    if budget is not None and not _accepts(exp.run, "tune_budget"):
        raise ExperimentError(f"experiment {exp.name}: its run() takes no tune_budget=; drop --budget")
    legs = getattr(exp, "rig_legs", None)
    if rig is None:
        if legs is None:
            raise ExperimentError(f"experiment {exp.name} runs on its built-in plant only: no rig to tune on")
        rig = _rig_class().builtin("zju6dof" if legs == 6 else "shaking_table")
    elif not isinstance(rig, _rig_class()):
        rig = _rig_class().coerce(rig)
    dur = float(getattr(exp, "default_duration_s", 0.0) or 0.0) if duration_s is None else duration_s
    dur, seed = validate_run_options(exp, dur if dur > 0 else None, seed, "casadi", rig)
    if policy:  # the policy's tune knows the controller? (cheap: up to its tp.tune call, before any work)
        from optctl.campaign.policy import capture_policy_evaluate

        ckw = {k: v for k, v in (("rig", rig), ("tune_budget", budget)) if v is not None and _accepts(exp.tune, k)}
        capture_policy_evaluate(exp, controller, dur, seed, ckw)
    name = exp.name if ":" not in experiment else experiment
    job = {"experiment": name, "rig_name": str(rig.name), "rig_sections": rig.sections, "controller": controller,
           "duration_s": float(dur), "seed": int(seed), "tune_budget": budget}
    own, cluster = (client, None) if client is not None else (None, None)
    n_workers = 1
    if client is None and not (workers == 1 and scheduler is None):
        if workers is None and scheduler is None and (os.cpu_count() or 1) == 1:
            pass  # one core: this process
        else:
            own, cluster = _make_client(workers, scheduler)
    if own is not None:
        n_workers = max(1, len(own.scheduler_info().get("workers", {})))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=None, unit="eval", desc=f"tune {name}/{controller}", dynamic_ncols=True)
    kw: dict[str, Any] = {"rig": rig}
    if budget is not None:
        kw["tune_budget"] = int(budget)
    t0 = time.perf_counter()
    done = None
    try:
        # a policy experiment whose run caches its tuning (tp.tune inside tuned_gains): the
        # cache entry is written here, the policy's simulations go to the workers
        from optctl.campaign.policy import route_policy_tuning

        with tune_only(controller) as rec:
            mf = _EngineMap(job, rec, own, bar)
            with batch_evaluations(mf), route_policy_tuning(exp, name, own):
                try:
                    exp.run(float(dur), int(seed), Progress(False), **kw)
                except TuneDone as d:
                    done = d.gains
    finally:
        if bar is not None:
            bar.close()
        if client is None and own is not None:
            own.close()
            if cluster is not None:
                cluster.close()
    wall = time.perf_counter() - t0
    if done is None:
        met = sorted(rec["resolved"])
        raise ExperimentError(f"experiment {name} tunes no controller {controller!r} by a recorded search"
                              + (f"; it tunes {', '.join(met)}" if met else "") + "; give one of those")
    if out_path is not None:
        atomic_write_json(out_path, {k: float(v) for k, v in done.gains.items()}, indent=1)
    t = done.tuning or {}
    cost = t.get("cost")
    if cost is None:  # a policy record keeps an infeasible search's cost as null
        cost = math.inf if t.get("robust_ok") is False else math.nan
    return TuneOutcome(dict(done.gains), float(cost), len(t.get("log") or []),
                       Path(done.path), out_path, wall, n_workers, t)


@contextmanager
def engine_tuning(experiment: str, *, rig: Any = None, duration_s: float, seed: int, retune: bool = False,
                  tune_budget: int | None = None, workers: int | None = 1,
                  scheduler: str | None = None, exp: Any = None) -> Iterator[None]:
    """An ordinary run's tuning through the engine.

    Inside the block, every search an experiment runs through
    :func:`optctl.tuning.tuned_gains` sends its batches
    (:func:`optctl.tuning.batch_evaluations`) to ``workers`` local Dask worker
    processes (or ``scheduler``), each rebuilding the cost from the run's own options
    (the same ``experiment``, ``rig``, ``duration_s``, ``seed``, ``retune``,
    ``tune_budget`` as the run in the block); and, given the experiment object ``exp``
    the block's run uses, every ``exp.tune(...)`` call of a policy experiment
    (:func:`optctl.tuning_policy.tune`) sends its simulations there too
    (:func:`optctl.campaign.policy.route_policy_tuning`). ``workers=1`` and no
    scheduler: nothing changes (the run tunes sequentially in this process, as always).
    """
    from optctl.campaign.engine import _make_client
    from optctl.campaign.policy import route_policy_tuning
    from optctl.tuning import batch_evaluations, record_tuning

    if scheduler is None and (workers is None or workers == 1):
        yield
        return
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"--tune-workers must be an integer >= 1, got {workers!r}")
    job = {"experiment": experiment, "rig_name": None if rig is None else str(rig.name),
           "rig_sections": None if rig is None else rig.sections, "controller": None,
           "duration_s": float(duration_s), "seed": int(seed), "tune_budget": tune_budget, "retune": bool(retune)}
    client, cluster = _make_client(workers, scheduler)
    try:
        with record_tuning() as rec, batch_evaluations(_EngineMap(job, rec, client, None)), \
                route_policy_tuning(exp, experiment, client):
            yield
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
