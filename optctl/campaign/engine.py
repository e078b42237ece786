r"""Monte Carlo campaigns of an experiment on ``dask.distributed``.

A campaign runs experiment ``NAME`` over ``N`` samples; sample ``i`` is a plant drawn
from the ``--vary`` specifications (:mod:`optctl.campaign.spec`) and a noise seed,
both from ``(seed, i)`` alone. What a sample needs travels as plain data (the
:class:`CampaignSpec` as a dict and the index); every worker rebuilds the rig, plant
and laws itself and compiles generated C by content hash into *its own* cache
(``$OPTCTL_CACHE_DIR`` or ``~/.cache/optctl`` of the worker's host): nothing assumes
a folder shared with the client, so a remote cluster runs the same code unchanged.

**The plant a sample runs on.** The controllers, the reference and the metrics see
the *nominal* rig (its design model, neutral pose and rig scale: the controller does
not know the sampled values, which is what robustness means); only the simulated
plant is built from the nominal rig with the sampled values
(:class:`SampledRig`). The gains are the nominal rig's, fixed for the whole campaign
(:func:`optctl.tuning.fixed_gains`): tuned once on the nominal rig by the experiment's
recorded procedure (cached by rig content hash as always), or given, and stored in
``campaign.json`` so a resumed campaign and ``optctl run NAME --campaign DIR
--sample i`` use the same numbers.

**Compiled once per campaign, not per sample.** A sampled plant is *parametric*
(:class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant` with
``parametric=True``): its physical numbers — payload mass, COM and inertia, bulk
modulus, valve flow gain, friction, leakage, volumes, null bias, everything a
``--vary`` of ``body``/``cylinder``/``valve``/``fluid`` reaches — are an input
``theta`` of its compiled maps and of the fused loop (:mod:`optctl.sim.fused`), not
constants of the generated C. The content key of a compiled object is then the
plant's *structure* (joint geometry, leg count, rates, sensors, imperfection levels)
and the law: every sample of a campaign runs the same compiled fused loop per
controller, compiled by the first sample that needs it on each host (by content
hash into that host's cache; a compile already on disk is loaded). A ``--vary`` that
changes the structure (joint geometry) still works, at one compile per sample. With
``plant_compiled=False`` (short campaigns, :data:`VM_BELOW_S`) the sampled plant runs
in the CasADi VM in the Python loop instead (no compile at all).

**Output folder** ``DIR``:

- ``campaign.json``: the specification (experiment, rig sections and hash, ``--vary``,
  samples, seed, duration, gains) and the nominal run's metrics;
- ``samples/NNNNNN.json``: one file per finished sample, written atomically when its
  result arrives (:func:`optctl.fsutil.atomic_write_json`): the rows on disk. An
  interrupted campaign keeps them; ``resume=True`` runs only the missing ones;
- ``samples.csv``, ``summary.json``, ``report.md`` and ``plots/``: gathered from the
  sample files at the end (:mod:`optctl.campaign.report`).

A sample that raises is a row with ``status = failed`` and the reason; a sample whose
worker dies is retried on another worker by the scheduler and, after the scheduler's
allowed failures, recorded as failed (``KilledWorker``) — never a lost campaign.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import os
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from optctl.exceptions import ConfigError, ExperimentError
from optctl.fsutil import atomic_write_json

from optctl.campaign.spec import VarySpec, check_against_rig, default_vary, draw_sample, parse_vary

__all__ = [
    "CampaignSpec",
    "CampaignResult",
    "SampledRig",
    "make_spec",
    "load_spec",
    "sample_result",
    "run_sample",
    "run_campaign",
    "read_sample_records",
    "MAX_SAMPLES",
    "VM_BELOW_S",
    "SPEC_FILE",
    "SAMPLES_DIR",
    "CODE_PACKAGES",
    "code_digest",
]

MAX_SAMPLES = 1_000_000
#: ``plant_compiled="auto"``: the sampled plants run in the CasADi virtual machine when
#: the campaign simulates less than this per controller (samples x duration) [s], else
#: they are compiled (once per campaign: parametric plant, one fused loop per law).
#: The VM's Python loop costs ~3 s of wall time per simulated second on this machine
#: (2 shared cores); compiling pays from ~20 simulated seconds per controller on.
#: Measured (seed001-dob-cascade, 6 controllers x 4 s, in one process, load average
#: 6-7): per sample 17.1 / 17.9 s with a plant compiled per sample (the old path), now
#: 48.2 s for the first sample (the parametric plant and the fused loops compiled once)
#: and 10.4 / 8.8 s for the next ones, metrics identical to the old path.
VM_BELOW_S = 20.0
SPEC_FILE = "campaign.json"
SAMPLES_DIR = "samples"
#: The packages whose files make up :func:`code_digest` (the code a sample runs).
CODE_PACKAGES = ("optctl", "optctl.models", "optctl.estimators", "optctl.experiments")
_CODE_SUFFIXES = (".py", ".toml", ".json", ".c", ".h")
_CODE_DIGEST: str | None = None


def code_digest(cached: bool = True) -> str:
    """Digest of the optctl code on disk (cached per process unless ``cached=False``).

    SHA-256 over the relative path and content of every ``.py``, ``.toml``, ``.json``,
    ``.c`` and ``.h`` file of :data:`CODE_PACKAGES` (the laws, plants, experiments, their
    recorded gains and the rig files), each named by package and path inside it (the
    same for a source checkout and an installed copy), first 16 hex digits. A campaign stores the
    client's digest; a worker running other code returns its samples as failed rows
    instead of mixing numbers of two versions into one table, and ``resume`` refuses
    a folder written by other code. A sample rerun alone (``optctl run --campaign``)
    says so when the digests differ.

    A worker keeps the digest of its first call (it imported its modules then); the
    client computes it afresh for every campaign (``cached=False``): the files its new
    workers will import.
    """
    global _CODE_DIGEST
    if _CODE_DIGEST is None or not cached:
        import importlib.util

        h = hashlib.sha256()
        seen: set[Path] = set()
        for pkg in CODE_PACKAGES:
            spec = importlib.util.find_spec(pkg)
            for root in list(spec.submodule_search_locations or []) if spec else []:
                root_p = Path(root).resolve()
                if root_p in seen:
                    continue
                seen.add(root_p)
                # a code package inside this one (installed layout: optctl/models) is hashed
                # under its own name, as in the source layout (models/): same code, same digest
                nested = {q[len(pkg) + 1:].split(".")[0] for q in CODE_PACKAGES if q.startswith(pkg + ".")}
                files = sorted(f for f in root_p.rglob("*") if f.suffix in _CODE_SUFFIXES and f.is_file()
                               and "__pycache__" not in f.parts
                               and f.relative_to(root_p).parts[0] not in nested
                               and not any(part.startswith(".") for part in f.relative_to(root_p).parts))
                for f in files:
                    h.update(f"{pkg}/{f.relative_to(root_p).as_posix()}\0".encode())
                    h.update(f.read_bytes())
                    h.update(b"\0")
        _CODE_DIGEST = h.hexdigest()[:16]
    return _CODE_DIGEST


@dataclass(frozen=True)
class CampaignSpec:
    """Everything that defines a campaign's samples (plain data: sent to the workers).

    Attributes
    ----------
    experiment : str
        Registry name or ``module:factory``.
    rig_name : str or None
        Nominal rig's name (``None``: the experiment takes no rig; only the noise
        seed varies).
    rig_sections : dict or None
        The nominal rig's validated sections.
    rig_hash : str or None
        Its content hash.
    vary : tuple of str
        Canonical ``--vary`` specifications.
    samples : int
    seed : int
        Campaign seed; sample ``i`` draws from ``SeedSequence([seed, i])``.
    duration_s : float
    gains : dict
        ``{controller: {gain: value}}`` fixed for every sample (the nominal rig's).
    plant_compiled : bool
        The sampled plants are compiled to C (parametric: one compiled plant and one
        fused loop per law for the whole campaign) or run in the CasADi virtual
        machine in the Python loop (no compile, much slower per simulated second);
        see :data:`VM_BELOW_S`.
    code : str or None
        :func:`code_digest` of the client that made the specification (``None``: a
        campaign written before it was recorded; not checked).
    """

    experiment: str
    rig_name: str | None
    rig_sections: dict[str, Any] | None
    rig_hash: str | None
    vary: tuple[str, ...]
    samples: int
    seed: int
    duration_s: float
    gains: dict[str, dict[str, float]] = field(default_factory=dict)
    plant_compiled: bool = True
    code: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["vary"] = list(self.vary)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CampaignSpec":
        return cls(experiment=str(d["experiment"]), rig_name=d.get("rig_name"), rig_sections=d.get("rig_sections"),
                   rig_hash=d.get("rig_hash"), vary=tuple(d.get("vary", ())), samples=int(d["samples"]),
                   seed=int(d["seed"]), duration_s=float(d["duration_s"]),
                   gains={c: {k: float(v) for k, v in g.items()} for c, g in dict(d.get("gains") or {}).items()},
                   plant_compiled=bool(d.get("plant_compiled", True)), code=d.get("code"))

    def specs(self) -> list[VarySpec]:
        return [parse_vary(t) for t in self.vary]

    def identity(self) -> dict[str, Any]:
        """What two runs of one campaign must share (all but ``samples``, ``gains`` and ``code``)."""
        return {"experiment": self.experiment, "rig_hash": self.rig_hash, "vary": list(self.vary),
                "seed": self.seed, "duration_s": self.duration_s}

    @property
    def key(self) -> str:
        """Short digest of :meth:`identity` and the gains (task keys, file headers)."""
        blob = json.dumps({**self.identity(), "gains": self.gains, "plant_compiled": self.plant_compiled,
                           **({"code": self.code} if self.code is not None else {})}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------
# the sampled plant


class _SampledPlant:
    """The plant of a sampled rig presented with the nominal design.

    Everything is the wrapped plant's (built from the sampled rig: its true body,
    cylinders, sensors) except ``design``, the nominal design model the controllers,
    references and metrics use. A parametric compiled plant keeps its fused-loop hooks
    (the fused loop's content key is its structure: one compile per law for the whole
    campaign); with ``fused=False`` (the CasADi-VM plant) they are hidden and the
    simulator runs its Python loop (no compile).
    """

    _HIDDEN = ("fused_period", "truth_from_vector", "check_vector", "fused_theta")

    def __init__(self, plant: Any, design: Any, fused: bool = False) -> None:
        self.__dict__["plant"] = plant
        self.__dict__["design"] = design
        self.__dict__["fused"] = bool(fused)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or (name in self._HIDDEN and not self.__dict__["fused"]):
            raise AttributeError(name)
        return getattr(self.__dict__["plant"], name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self.__dict__["plant"], name, value)


def _rig_class():
    from optctl.rig import Rig

    return Rig


class SampledRig:
    """A rig as a campaign sample presents it to an experiment.

    Every attribute and method is the nominal rig's (name, sections, content hash,
    design platform, references, laws) except :meth:`plant`, which builds the plant
    from the nominal rig with ``overrides`` (``section__key`` values) applied and
    shows it the nominal design (:class:`_SampledPlant`). With no overrides it is the
    nominal rig's plant itself.

    Parameters
    ----------
    nominal : optctl.Rig
    overrides : mapping
        ``{"section__key": value}`` of this sample.
    """

    def __init__(self, nominal: Any, overrides: Mapping[str, Any], compiled: bool = True) -> None:
        self.__dict__["nominal"] = nominal
        self.__dict__["compiled"] = bool(compiled)
        self.__dict__["overrides"] = dict(overrides)
        self.__dict__["true_rig"] = nominal.with_(**overrides) if overrides else nominal

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.__dict__["nominal"], name)

    def plant(self, **kw: Any) -> Any:
        """The sampled plant (nominal design shown; see the class docstring): parametric
        (its physical numbers an input of its compiled code, :mod:`optctl.sim.fused`),
        compiled and fused, or in the CasADi VM (``compiled=False``)."""
        true_rig = self.__dict__["true_rig"]
        if not self.__dict__["overrides"]:
            return true_rig.plant(**kw)
        kw.setdefault("compiled", self.__dict__["compiled"])
        kw.setdefault("parametric", True)
        plant = true_rig.plant(**kw)
        fused = bool(kw["compiled"]) and getattr(plant, "fused_theta", None) is not None
        return _SampledPlant(plant, self.__dict__["nominal"].platform(), fused=fused)

    def with_(self, **overrides: Any) -> "SampledRig":
        """Nominal and sampled rig both with ``overrides`` replaced (the sample's values kept)."""
        nominal = self.__dict__["nominal"].with_(**overrides)
        return SampledRig(nominal, {**overrides, **self.__dict__["overrides"]}, self.__dict__["compiled"])


# ---------------------------------------------------------------------------
# building and loading a specification


def _experiment(name: str):
    from optctl.runner import resolve_experiment

    return resolve_experiment(name)


def _accepts(fn: Callable, kw: str) -> bool:
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return kw in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


def make_spec(experiment: str, *, samples: int, rig: Any = None, vary: Sequence[str] | None = None,
              duration_s: float | None = None, seed: int = 0,
              gains: Mapping[str, Mapping[str, float]] | None = None) -> tuple[CampaignSpec, Any, Any]:
    """Validate every campaign option before any work.

    Returns
    -------
    (CampaignSpec, Experiment, Rig or None)
        The specification (``gains`` as given, ``{}`` if none), the experiment and
        the nominal rig.

    Raises
    ------
    ConfigError, ExperimentError
        One line naming the option and what to give.
    """
    from optctl.runner import validate_run_options

    exp = _experiment(experiment)
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_SAMPLES:
        raise ConfigError(f"--samples must be an integer in 1 .. {MAX_SAMPLES}, got {samples!r}")
    legs = getattr(exp, "rig_legs", None)
    if legs is not None and rig is None:
        rig = _rig_class().builtin("zju6dof" if legs == 6 else "shaking_table")
    elif rig is not None and not isinstance(rig, _rig_class()):
        rig = _rig_class().coerce(rig)
    dur, seed = validate_run_options(exp, duration_s, seed, "casadi", rig)
    texts = default_vary(exp) if vary is None else tuple(vary)
    specs = [parse_vary(t) for t in texts]
    if specs and rig is None:
        raise ExperimentError(f"experiment {exp.name} runs on its built-in plant only (no --rig): it cannot vary "
                              f"plant parameters; drop --vary (the campaign then varies the noise seed)")
    if rig is not None:
        check_against_rig(specs, rig.sections)
    if specs and not _accepts(exp.run, "rig"):
        raise ExperimentError(f"experiment {exp.name}: its run() takes no rig=, so plant parameters cannot vary")
    g = {str(c): {str(k): float(v) for k, v in dict(gs).items()} for c, gs in dict(gains or {}).items()}
    for c, gs in g.items():
        bad = [k for k, v in gs.items() if not math.isfinite(v)]
        if bad:
            raise ConfigError(f"gains of {c}: {', '.join(bad)} not finite; give finite numbers")
    spec = CampaignSpec(exp.name if ":" not in experiment else experiment,
                        None if rig is None else str(rig.name), None if rig is None else rig.sections,
                        None if rig is None else str(rig.content_hash), tuple(s.text for s in specs),
                        int(samples), int(seed), float(dur), g, code=code_digest(cached=False))
    return spec, exp, rig


def load_spec(out_dir: str | os.PathLike[str]) -> tuple[CampaignSpec, dict[str, Any]]:
    """The specification stored in ``DIR/campaign.json`` and the whole record."""
    p = Path(out_dir) / SPEC_FILE
    try:
        rec = json.loads(p.read_text())
        return CampaignSpec.from_dict(rec["spec"]), rec
    except FileNotFoundError:
        raise ConfigError(f"{p} not found: give the folder of a campaign (optctl sweep ... --out DIR)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{p} is unreadable ({type(exc).__name__}: {exc}); rerun the campaign") from None


def _nominal_rig(spec: CampaignSpec):
    if spec.rig_sections is None:
        return None
    return _rig_class()(spec.rig_sections, spec.rig_name or "rig")


# ---------------------------------------------------------------------------
# one sample (runs on a worker)


def _clean(v: Any) -> Any:
    if isinstance(v, bool):
        return v
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def sample_result(spec: CampaignSpec, index: int, exp: Any = None, extras: bool = True):
    """Run sample ``index`` of ``spec``: ``(ExperimentResult, noise_seed, {section.key: value})``.

    ``extras=False`` (a campaign's task, :func:`run_sample`) runs the experiment under
    :func:`optctl.runner.metrics_only`: the same runs and metrics, without the work that
    feeds only ``extra`` (a sample rerun alone keeps it). Raises whatever the
    experiment raises (:func:`run_sample` turns it into a row).
    """
    from optctl.runner import Progress, metrics_only
    from optctl.tuning import fixed_gains

    exp = _experiment(spec.experiment) if exp is None else exp
    nominal = _nominal_rig(spec)
    specs = spec.specs()
    noise_seed, values = draw_sample(spec.seed, index, specs, nominal.sections if nominal is not None else {})
    kw: dict[str, Any] = {}
    if nominal is not None:
        kw["rig"] = SampledRig(nominal, {k.replace(".", "__", 1): v for k, v in values.items()},
                               spec.plant_compiled)
    with fixed_gains(spec.gains) if spec.gains else nullcontext(), nullcontext() if extras else metrics_only():
        res = exp.run(spec.duration_s, noise_seed, Progress(False), **kw)
    return res, noise_seed, values


def run_sample(spec_dict: Mapping[str, Any], index: int) -> dict[str, Any]:
    """One sample as a record (the task a worker runs; never raises for the sample's faults).

    Returns
    -------
    dict
        ``{"sample", "noise_seed", "params", "status" ("ok" | "failed"), "reason",
        "controllers": {name: {metric: value, "diverged": bool, "reason": str}},
        "elapsed_s", "host"}``.
    """
    import socket

    t0 = time.perf_counter()
    spec = CampaignSpec.from_dict(spec_dict)
    rec: dict[str, Any] = {"sample": int(index), "noise_seed": None, "params": {}, "status": "ok", "reason": "",
                           "controllers": {}}
    try:
        nominal = _nominal_rig(spec)
        rec["noise_seed"], rec["params"] = draw_sample(spec.seed, index, spec.specs(),
                                                       nominal.sections if nominal is not None else {})
        if spec.code is not None and spec.code != code_digest():
            raise ExperimentError(f"this worker runs other optctl code (digest {code_digest()}) than the "
                                  f"campaign's ({spec.code}); install the same optctl on every worker")
        res, _, _ = sample_result(spec, index, extras=False)
        for r in res.runs:
            row = {k: _clean(v) for k, v in r.metrics.items()}
            row["diverged"] = bool(r.diverged)
            row["reason"] = " ".join(str(r.message).split()) if r.diverged else ""
            rec["controllers"][r.name] = row
    except Exception as exc:  # noqa: BLE001 - a failed sample is a row with its reason
        rec["status"] = "failed"
        rec["reason"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500]
    rec["elapsed_s"] = time.perf_counter() - t0
    rec["host"] = socket.gethostname()
    return rec


def _failed_record(spec: CampaignSpec, index: int, reason: str) -> dict[str, Any]:
    nominal = _nominal_rig(spec)
    noise_seed, values = draw_sample(spec.seed, index, spec.specs(), nominal.sections if nominal is not None else {})
    return {"sample": int(index), "noise_seed": noise_seed, "params": values, "status": "failed",
            "reason": reason[:500], "controllers": {}, "elapsed_s": None, "host": None}


# ---------------------------------------------------------------------------
# the campaign (client side)


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did.

    Attributes
    ----------
    out_dir : Path
    spec : CampaignSpec
    records : list of dict
        Every sample record on disk, by index.
    ran : int
        Samples run by this call (the others were on disk: ``resume``).
    failed : int
        Records with ``status == "failed"``.
    wall_s : float
        Wall time of this call's sample phase [s].
    files : dict
        ``{"table", "summary", "report"}`` paths.
    """

    out_dir: Path
    spec: CampaignSpec
    records: list[dict[str, Any]]
    ran: int
    failed: int
    wall_s: float
    files: dict[str, Path]


def _sample_path(out: Path, i: int) -> Path:
    return out / SAMPLES_DIR / f"{i:06d}.json"


def read_sample_records(out_dir: str | os.PathLike[str], spec: CampaignSpec) -> dict[int, dict[str, Any]]:
    """The sample records on disk that belong to ``spec`` (unreadable or foreign ones skipped)."""
    found: dict[int, dict[str, Any]] = {}
    d = Path(out_dir) / SAMPLES_DIR
    if not d.is_dir():
        return found
    for p in sorted(d.glob("*.json")):
        try:
            rec = json.loads(p.read_text())
            i = int(rec["sample"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if rec.get("campaign") == spec.key and 0 <= i < spec.samples and p.name == f"{i:06d}.json":
            found[i] = rec
    return found


def _check_out(out: Path, resume: bool) -> bool:
    """True if ``out`` holds a campaign; refuse a folder that cannot receive one."""
    from optctl.runner import check_output_dir

    holds = (out / SPEC_FILE).is_file()
    if holds and not resume:
        raise ConfigError(f"--out {out} already holds a campaign; pass --resume to continue it, "
                          "or choose another folder")
    if resume and not holds:
        if out.exists() and any(out.iterdir()):
            raise ConfigError(f"--resume: {out} holds no campaign ({SPEC_FILE} missing); "
                              "give the folder of an interrupted campaign")
        return False
    if not holds:
        check_output_dir(out, option="--out", is_ours=lambda p: False, what="a campaign")
    return holds


def _nominal(spec: CampaignSpec, exp: Any, rig: Any, tune_budget: int | None, progress: bool):
    """Run the nominal rig once (tuning its gains unless ``spec.gains``): ``(gains, metrics)``."""
    from optctl.runner import Progress
    from optctl.tuning import fixed_gains

    kw: dict[str, Any] = {}
    if rig is not None:
        kw["rig"] = rig
        if tune_budget is not None and _accepts(exp.run, "tune_budget"):
            kw["tune_budget"] = int(tune_budget)
    with fixed_gains(spec.gains) if spec.gains else nullcontext():
        res = exp.run(spec.duration_s, spec.seed, Progress(progress), **kw)
    gains = spec.gains or {c: {k: float(v) for k, v in g.items()}
                           for c, g in dict(res.extra.get("gains") or {}).items()}
    return gains, res.metrics_dict()["controllers"]


#: Dask settings of the local clusters the engine starts (``--workers K``; a cluster given
#: by ``--scheduler`` keeps its own). Each worker process runs one task at a time on one
#: thread; these keep the rest of the process out of its way. Measured with
#: ``optctl bench sweep``'s interleaved same-sample timing (seed001-dob-cascade, 4 s, 8
#: samples, load average 5-6 on 2 cores), CPU of the worker process per sample against a
#: bare process with the same thread settings: +7.2 % with Dask's defaults, +3.0 % with
#: these; the event-loop thread's CPU over the run fell from 1.05 s to 0.15 s. Per key:
#:
#: - ``worker.profile.enabled``: off — the statistical profiler samples the task's stack
#:   every 10 ms on the worker's event loop (holding the GIL), for a dashboard the
#:   engine does not start;
#: - ``admin.system-monitor.interval`` 2 s, ``admin.tick.interval`` 1 s: dashboard
#:   statistics and blocked-loop warnings, 0.5 s / 20 ms by default;
#: - ``worker.memory.monitor-interval`` 1 s (default 100 ms): memory limits still
#:   enforced, checked once a second (a sample holds a few MB);
#: - ``nanny.pre-spawn-environ``: one BLAS/OpenMP thread per worker as Dask's default
#:   (K workers on K cores; a second OpenBLAS thread cost +24 % CPU per sample under
#:   load, same measurement), without ``MALLOC_TRIM_THRESHOLD_=65536`` (returning freed
#:   memory to the OS on every large free: +1.6 % CPU for these compute-bound tasks).
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.pre-spawn-environ": {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1},
}


def _make_client(workers: int | None, scheduler: str | None):
    import logging

    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({type(exc).__name__}: {exc}); "
                              "start one with `dask scheduler` or drop --scheduler for a local cluster") from None
    n = workers or os.cpu_count() or 1
    # the workers started now get these; one the nanny restarts (after a crash) starts with
    # the defaults of this process's config (Dask's): a few per cent slower, same results
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_campaign(
    experiment: str,
    out_dir: str | os.PathLike[str],
    *,
    samples: int,
    rig: Any = None,
    vary: Sequence[str] | None = None,
    duration_s: float | None = None,
    seed: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    resume: bool = False,
    gains: Mapping[str, Mapping[str, float]] | None = None,
    tune_budget: int | None = None,
    plant_compiled: bool | str = "auto",
    progress: bool = True,
    report: bool = True,
) -> CampaignResult:
    """Run a campaign and write ``out_dir`` (module docstring).

    Parameters
    ----------
    experiment : str
        Experiment name or ``module:factory``.
    samples : int
        Number of samples ``N``; sample ``i`` for ``0 <= i < N``.
    rig : optctl.Rig or path, optional
        Nominal rig (default: the experiment's built-in rig).
    vary : sequence of str, optional
        ``--vary`` specifications (default: the experiment's uncertainty set,
        :func:`optctl.campaign.spec.default_vary`; ``[]``: only the noise seed).
    duration_s, seed
        Simulated time of every sample [s] and the campaign seed.
    workers : int, optional
        Worker processes of the local cluster (default: the number of cores).
    scheduler : str, optional
        ``tcp://host:port`` of a running Dask scheduler (instead of a local cluster).
    client : dask.distributed.Client, optional
        Use this client (neither ``workers`` nor ``scheduler``).
    resume : bool
        Continue the campaign in ``out_dir``: samples already on disk are kept, the
        stored gains reused; the options must match the stored ones (``samples`` may
        grow).
    gains : mapping, optional
        ``{controller: {gain: value}}`` to use instead of tuning the nominal rig.
    tune_budget : int, optional
        Cap on the distinct evaluations of each of the nominal rig's searches.
    plant_compiled : bool or "auto"
        Compile the sampled plants to C (once per campaign), or run them in the CasADi
        VM; ``"auto"``: the VM when ``samples x duration`` is below :data:`VM_BELOW_S`.
    progress : bool
        Live progress bar (tqdm) with finished/failed counts and ETA on stderr.
    report : bool
        Write ``report.md`` with plots (``samples.csv`` and ``summary.json`` always).

    Raises
    ------
    ConfigError, ExperimentError
        Before any work, for any invalid option.
    KeyboardInterrupt
        After writing the table of the samples finished so far.
    """
    from optctl.campaign.report import write_outputs

    if sum(x is not None for x in (workers, scheduler, client)) > 1:
        raise ConfigError("give at most one of --workers and --scheduler")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"--workers must be an integer >= 1, got {workers!r}")
    if tune_budget is not None and (isinstance(tune_budget, bool) or not isinstance(tune_budget, int)
                                    or tune_budget < 1):
        raise ConfigError(f"--tune-budget must be an integer >= 1, got {tune_budget!r}")
    if plant_compiled not in (True, False, "auto"):
        raise ConfigError(f"plant_compiled must be True, False or 'auto', got {plant_compiled!r}")
    out = Path(os.path.abspath(os.fspath(out_dir)))
    spec, exp, nominal_rig = make_spec(experiment, samples=samples, rig=rig, vary=vary, duration_s=duration_s,
                                       seed=seed, gains=gains)
    holds = _check_out(out, resume)
    nominal_metrics: dict[str, Any] | None = None
    if holds:
        old, old_rec = load_spec(out)
        if old.identity() != spec.identity():
            diff = [k for k, v in spec.identity().items() if old.identity()[k] != v]
            raise ConfigError(f"--resume: {out} holds a campaign with other {', '.join(diff)}; "
                              "give the same options, or choose another folder")
        if spec.gains and spec.gains != old.gains:
            raise ConfigError(f"--resume: the given gains differ from the campaign's in {out / SPEC_FILE}")
        if old.code is not None and old.code != spec.code:
            raise ConfigError(f"--resume: {out} was written by other optctl code (digest {old.code}, this one "
                              f"{spec.code}): its rows would mix two versions; rerun into a new folder")
        spec = CampaignSpec(**{**asdict(old), "samples": max(spec.samples, old.samples), "vary": old.vary})
        nominal_metrics = old_rec.get("nominal")
    else:
        g, nominal_metrics = _nominal(spec, exp, nominal_rig, tune_budget, progress)
        compiled = (spec.samples * spec.duration_s >= VM_BELOW_S if plant_compiled == "auto"
                    else bool(plant_compiled))
        spec = CampaignSpec(**{**asdict(spec), "vary": spec.vary, "gains": g, "plant_compiled": compiled})
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / SPEC_FILE, {"spec": spec.to_dict(), "key": spec.key, "nominal": nominal_metrics,
                                        "sample_command": f"optctl run {spec.experiment} --campaign {out} "
                                                          "--sample I"}, indent=1)
    (out / SAMPLES_DIR).mkdir(exist_ok=True)
    done = read_sample_records(out, spec)
    todo = [i for i in range(spec.samples) if i not in done]
    t0 = time.perf_counter()
    ran = 0
    interrupted = False
    if todo:
        try:
            ran = _run_batch(spec, out, todo, done, workers, scheduler, client, progress)
        except KeyboardInterrupt:
            interrupted = True
    wall = time.perf_counter() - t0
    records = [done[i] for i in sorted(done)]
    files = write_outputs(out, spec, records, nominal_metrics, report=report and not interrupted)
    if interrupted:
        raise KeyboardInterrupt
    failed = sum(r["status"] == "failed" for r in records)
    return CampaignResult(out, spec, records, ran, failed, wall, files)


def _run_batch(spec: CampaignSpec, out: Path, todo: list[int], done: dict[int, dict[str, Any]],
               workers: int | None, scheduler: str | None, client: Any, progress: bool) -> int:
    """Submit ``todo``, write each record as it arrives; returns how many ran."""
    from dask.distributed import as_completed

    own_client, cluster = (client, None) if client is not None else _make_client(workers, scheduler)
    bar = None
    ran = 0
    futures = []
    try:
        sd = spec.to_dict()
        futures = [own_client.submit(run_sample, sd, i, key=f"optctl-sample-{spec.key}-{i}", pure=False)
                   for i in todo]
        index = {f.key: i for f, i in zip(futures, todo)}
        failed = sum(r["status"] == "failed" for r in done.values())
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=spec.samples, initial=len(done), unit="sample", desc=spec.experiment,
                       dynamic_ncols=True, smoothing=0.1)
            bar.set_postfix(finished=len(done), failed=failed)
        for fut in as_completed(futures):
            i = index[fut.key]
            if fut.status == "finished":
                rec = fut.result()
            else:
                try:
                    exc = fut.exception()
                except Exception as e:  # noqa: BLE001 - cancelled by the scheduler: still a row
                    exc = e
                rec = _failed_record(spec, i, f"{type(exc).__name__}: {' '.join(str(exc).split())}")
            rec["campaign"] = spec.key
            atomic_write_json(_sample_path(out, i), rec, indent=1)
            done[i] = rec
            ran += 1
            failed += rec["status"] == "failed"
            fut.release()
            if bar is not None:
                bar.update(1)
                bar.set_postfix(finished=len(done), failed=failed)
    finally:
        if bar is not None:
            bar.close()
        for f in futures:
            if not f.done():
                f.cancel()
        if client is None:
            own_client.close()
            if cluster is not None:
                cluster.close()
    return ran
