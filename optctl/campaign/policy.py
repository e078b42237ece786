r"""The tuning policy's searches (:func:`optctl.tuning_policy.tune`) on the campaign engine.

Experiments that tune by the shared policy follow one contract: the experiment object
has ``tune(name, duration_s, seed, **kw) -> tuning_policy.TuningResult`` (``kw``:
``rig=``, ``tune_budget=`` where it takes them), which calls
:func:`optctl.tuning_policy.tune` exactly once and passes no ``map_fn``. Its
simulations then run with the map of the innermost
:func:`optctl.tuning_policy.parallel` block, and this module supplies one that sends
them to Dask workers:

- **Client** (this process): runs ``exp.tune(controller, ...)`` itself — the search
  (scipy's Sobol design, Nelder–Mead, range extensions) is the sequential one — inside
  ``tp.parallel(PolicyEngineMap(job, client))``. Each batch of the search's jobs
  ``(evaluate, gains, variant, seed)`` goes out as one batch of tasks; the results come
  back in the order of the jobs, so the search sees exactly what it would see
  sequentially. Jobs of any other ``evaluate`` mapped in the same block run here.
- **Workers**: a task is plain data — the job (experiment, controller, rig sections,
  duration, seed, budget, and a fingerprint of the :func:`~optctl.tuning_policy.tune`
  call) plus ``(gains, variant, seed)``. A worker rebuilds the experiment's
  ``evaluate`` once per job and process: it resolves the experiment and runs
  ``exp.tune(controller, ...)`` under :func:`optctl.tuning_policy.capture_evaluate`,
  where ``tune`` raises :class:`~optctl.tuning_policy.EvaluateCaptured` with its
  ``evaluate`` instead of searching. The closure (compiled CasADi functions, plants)
  never crosses processes; generated C is compiled by content hash on the worker's
  host, as in a campaign. A worker whose rebuilt call differs from the client's (other
  search space, budget, uncertainty set, seed: e.g. another version of the experiment
  on a remote worker) raises :class:`~optctl.exceptions.ExperimentError` instead of
  evaluating a different problem.

Since the search is the client's and every candidate's result is the same function of
plain data wherever it runs, the gains, cost and log do not depend on the worker count
(``workers=1``: everything in this process, no cluster).

Entry points: :func:`tune_policy_controller` (``optctl tune NAME CONTROLLER`` for a
policy experiment) and :func:`route_policy_tuning` (``optctl run NAME
--tune-workers K``: each ``exp.tune`` call of the run through the engine).
"""

from __future__ import annotations

import hashlib
import json
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Mapping, Sequence

from optctl import tuning_policy as tp
from optctl.exceptions import ConfigError, ExperimentError

__all__ = [
    "is_policy_experiment",
    "policy_job",
    "call_fingerprint",
    "capture_policy_evaluate",
    "evaluate_policy_job",
    "PolicyEngineMap",
    "route_policy_tuning",
]

_WORKER_EVALS: dict[str, Callable] = {}
_WORKER_EVALS_MAX = 8
_REBUILDS = [0]  # evaluates this process rebuilt (a worker: once per job, unless dropped)


def is_policy_experiment(exp: Any) -> bool:
    """Whether ``exp`` tunes by the policy contract (a ``tune(name, duration_s, seed)`` method)."""
    return callable(getattr(exp, "tune", None))


def _accepts(fn: Callable, kw: str) -> bool:
    from optctl.campaign.engine import _accepts as acc

    return acc(fn, kw)


def policy_job(experiment: str, controller: str, duration_s: float, seed: int,
               kw: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """The plain-data job a worker rebuilds ``exp.tune(controller, duration_s, seed, **kw)`` from.

    ``kw`` may hold ``rig`` (an :class:`optctl.rig.Rig`: sent as its sections), and
    numbers, strings, booleans or ``None`` (``tune_budget``, ...). Returns ``None`` if
    ``kw`` holds anything else (e.g. a sampled rig, an object): such a call cannot be
    rebuilt elsewhere and runs in this process.
    """
    from optctl.rig import Rig

    job: dict[str, Any] = {"experiment": str(experiment), "controller": str(controller),
                           "duration_s": float(duration_s), "seed": int(seed), "rig_name": None,
                           "rig_sections": None, "kw": {}}
    for k, v in dict(kw or {}).items():
        if k == "rig" and v is not None:
            if type(v) is not Rig:
                return None
            job["rig_name"], job["rig_sections"] = str(v.name), v.sections
        elif v is None or isinstance(v, (bool, int, float, str)):
            job["kw"][str(k)] = v
        else:
            return None
    return job


def _job_kw(job: Mapping[str, Any]) -> dict[str, Any]:
    kw = dict(job.get("kw") or {})
    if job.get("rig_sections") is not None:
        from optctl.rig import Rig

        kw["rig"] = Rig(job["rig_sections"], job["rig_name"] or "rig")
    return kw


def _plain(v: Any) -> Any:
    if hasattr(v, "to_dict"):
        return _plain(v.to_dict())
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, float):
        return repr(v)  # exact, and nan/inf too
    return v


def call_fingerprint(call: Mapping[str, Any]) -> str:
    """Digest of a :func:`~optctl.tuning_policy.tune` call's arguments (``EvaluateCaptured.call``).

    Client and worker compare it: the worker's rebuilt ``evaluate`` belongs to the same
    search problem (space, start, uncertainty set, budget, seed, bounds, method).
    """
    blob = json.dumps(_plain(dict(call)), sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def capture_policy_evaluate(exp: Any, controller: str, duration_s: float, seed: int,
                            kw: Mapping[str, Any] | None = None) -> tp.EvaluateCaptured:
    """Run ``exp.tune(controller, duration_s, seed, **kw)`` up to its call of
    :func:`~optctl.tuning_policy.tune` and return what that call received.

    Raises
    ------
    ConfigError
        The experiment does not know ``controller`` (its ``tune`` raised ``KeyError``).
    ExperimentError
        Its ``tune`` returned without calling :func:`optctl.tuning_policy.tune`.
    """
    name = getattr(exp, "name", type(exp).__name__)
    with tp.capture_evaluate():
        try:
            exp.tune(controller, float(duration_s), int(seed), **dict(kw or {}))
        except tp.EvaluateCaptured as cap:
            return cap
        except KeyError as exc:
            raise ConfigError(f"controller {controller!r}: experiment {name} has no such controller "
                              f"(its tune() raised KeyError: {exc})") from None
    raise ExperimentError(f"experiment {name}: tune({controller!r}, ...) returned without calling "
                          "optctl.tuning_policy.tune; it cannot be run through the engine")


def _job_key(job: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(job, sort_keys=True, default=repr).encode()).hexdigest()[:20]


def _worker_evaluate(job: Mapping[str, Any]) -> Callable:
    from optctl.runner import resolve_experiment

    exp = resolve_experiment(job["experiment"])
    cap = capture_policy_evaluate(exp, job["controller"], job["duration_s"], job["seed"], _job_kw(job))
    fp = call_fingerprint(cap.call)
    if job.get("fingerprint") is not None and fp != job["fingerprint"]:
        raise ExperimentError(f"{job['experiment']} / {job['controller']}: the worker rebuilt another tuning "
                              f"problem than the client's (call fingerprint {fp} vs {job['fingerprint']}): "
                              "run the same optctl and experiment code on every worker")
    return cap.evaluate


def evaluate_policy_job(job: Mapping[str, Any], gains: Mapping[str, float], variant: tp.PlantVariant,
                        seed: int) -> dict[str, Any]:
    """The task a worker runs: :func:`optctl.tuning_policy.run_job` of ``(evaluate, gains,
    variant, seed)`` with ``evaluate`` rebuilt from ``job`` (once per job and process;
    a few kept, least recently used dropped)."""
    key = _job_key(job)
    ev = _WORKER_EVALS.pop(key, None)
    if ev is None:
        ev = _worker_evaluate(job)
        _REBUILDS[0] += 1
    _WORKER_EVALS[key] = ev
    while len(_WORKER_EVALS) > _WORKER_EVALS_MAX:
        del _WORKER_EVALS[next(iter(_WORKER_EVALS))]
    return tp.run_job((ev, dict(gains), variant, int(seed)))


class PolicyEngineMap:
    """``map_fn`` for :func:`optctl.tuning_policy.parallel`: a search's jobs as Dask tasks.

    A batch of two or more jobs whose ``evaluate`` is the one of the
    :func:`~optctl.tuning_policy.tune` call in progress
    (:func:`~optctl.tuning_policy.current_tune`) becomes :func:`evaluate_policy_job` tasks
    on ``client``; any other batch (another ``evaluate``, no client, or a single job —
    a Nelder–Mead step's nominal run: nothing to run beside it, the workers idle, so it
    runs here without a round trip) runs in this process. Results keep the order of
    the jobs.

    Parameters
    ----------
    job : dict
        :func:`policy_job` of the ``exp.tune`` call this map serves.
    client : dask.distributed.Client or None
        ``None``: every job in this process.
    bar : tqdm bar, optional
        Advanced by one per finished simulation.
    """

    def __init__(self, job: Mapping[str, Any] | None, client: Any, bar: Any = None) -> None:
        self.job = None if job is None else dict(job)
        self.client = client
        self.bar = bar
        self.remote = 0  # simulations run on workers
        self.local = 0  # simulations run in this process

    def _tick(self) -> None:
        if self.bar is not None:
            self.bar.update(1)

    def __call__(self, fn: Callable, jobs: Sequence[tuple]) -> list[dict[str, Any]]:
        jobs = list(jobs)
        cur = tp.current_tune()
        if (self.client is None or self.job is None or fn is not tp.run_job or cur is None or len(jobs) < 2
                or any(j[0] is not cur[0] for j in jobs)):
            out = []
            for j in jobs:
                out.append(fn(j))
                self.local += 1
                self._tick()
            return out
        from dask.distributed import as_completed

        job = {**self.job, "fingerprint": call_fingerprint(cur[1])}
        futs = [self.client.submit(evaluate_policy_job, job, dict(g), v, int(s), pure=False) for _, g, v, s in jobs]
        pos = {f.key: i for i, f in enumerate(futs)}
        out: list[Any] = [None] * len(futs)
        try:
            for f in as_completed(futs):
                out[pos[f.key]] = f.result()  # a worker's error (ConfigError, ExperimentError) is the search's
                self.remote += 1
                self._tick()
        finally:
            for f in futs:
                if not f.done():
                    f.cancel()
        return out


@contextmanager
def route_policy_tuning(exp: Any, experiment: str, client: Any) -> Iterator[None]:
    """Inside the block, every ``exp.tune(name, duration_s, seed, **kw)`` call (what the
    experiment's ``run`` makes per controller) runs its search with a
    :class:`PolicyEngineMap` on ``client``.

    The instance's ``tune`` is wrapped for the block (restored after it); a call whose
    ``kw`` cannot be sent as plain data (:func:`policy_job`) runs in this process.
    Nothing changes for an experiment without ``tune`` or with ``client=None``.
    """
    if client is None or not is_policy_experiment(exp):
        yield
        return
    had = "tune" in vars(exp)
    own = vars(exp).get("tune")
    orig = exp.tune

    def routed(name: str, duration_s: float, seed: int, **kw: Any):
        job = policy_job(experiment, name, duration_s, seed, kw)
        with tp.parallel(PolicyEngineMap(job, client)):
            return orig(name, duration_s, seed, **kw)

    exp.tune = routed
    try:
        yield
    finally:
        if had:
            exp.tune = own
        else:
            del exp.tune


def tune_policy_controller(exp: Any, experiment: str, controller: str, *, rig: Any, duration_s: float | None,
                           seed: int, budget: int | None, workers: int | None, scheduler: str | None,
                           client: Any, progress: bool) -> tuple[tp.TuningResult, float, int]:
    """The search of :func:`optctl.campaign.tune.tune_controller` for a policy experiment
    (module docstring): ``(result, wall time [s], worker processes)``.

    Validates (before any cluster starts): the controller against ``exp.controllers``,
    ``--rig`` and ``--budget`` against what ``exp.tune`` takes, the duration and seed;
    then captures the call once here (the experiment really reaches
    :func:`optctl.tuning_policy.tune`).
    """
    from optctl.campaign.engine import _make_client
    from optctl.runner import validate_run_options

    name = getattr(exp, "name", experiment)
    known = getattr(exp, "controllers", None)
    if known is not None and controller not in tuple(known):
        raise ConfigError(f"controller {controller!r}: experiment {name} tunes {', '.join(known)}; give one of those")
    kw: dict[str, Any] = {}
    if rig is not None:
        if not _accepts(exp.tune, "rig"):
            raise ExperimentError(f"experiment {name}: its tune() takes no rig= (it runs on its built-in plant); "
                                  "drop --rig")
        kw["rig"] = rig
    if budget is not None:
        if not _accepts(exp.tune, "tune_budget"):
            raise ExperimentError(f"experiment {name}: its tune() takes no tune_budget=; drop --budget")
        kw["tune_budget"] = int(budget)
    dur, seed = validate_run_options(exp, duration_s, seed, "casadi", rig)
    capture_policy_evaluate(exp, controller, dur, seed, kw)  # reaches tp.tune: before any cluster starts
    job = policy_job(experiment, controller, dur, seed, kw)
    if job is None:
        raise ConfigError(f"--rig: give a rig file (optctl.Rig) for {name}")
    own, cluster = (client, None)
    if client is None and not (workers == 1 and scheduler is None):
        import os

        if not (workers is None and scheduler is None and (os.cpu_count() or 1) == 1):
            own, cluster = _make_client(workers, scheduler)
    n_workers = 1 if own is None else max(1, len(own.scheduler_info().get("workers", {})))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=None, unit="sim", desc=f"tune {experiment}/{controller}", dynamic_ncols=True)
    t0 = time.perf_counter()
    try:
        with tp.parallel(PolicyEngineMap(job, own, bar)):
            res = exp.tune(controller, dur, seed, **kw)
    finally:
        if bar is not None:
            bar.close()
        if client is None and own is not None:
            own.close()
            if cluster is not None:
                cluster.close()
    wall = time.perf_counter() - t0
    if not isinstance(res, tp.TuningResult):
        raise ExperimentError(f"experiment {name}: tune() returned {type(res).__name__}, "
                              "not an optctl.tuning_policy.TuningResult")
    return res, wall, n_workers
