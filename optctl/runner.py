"""Experiment registry and runner used by the CLI.

An experiment is plant + controllers + reference + disturbances/faults + duration +
metrics. Each file in ``experiments/`` (installed as :mod:`optctl.experiments`)
defines one module-level ``EXPERIMENT``, an :class:`Experiment` instance; the
registry discovers them, so adding a file adds an experiment. Installed packages
add experiments through the entry-point group ``optctl.experiments`` (each entry
point an :class:`Experiment` or a zero-argument factory returning one), and
``module:factory`` names one anywhere on ``sys.path`` (:func:`resolve_experiment`).

Every option is validated before any work (:func:`validate_run_options`,
:func:`check_output_dir`): the duration is finite and inside
``[exp.min_duration_s, exp.max_duration_s]``, the seed is an integer in
``[0, 2**32)``, the backend is known, a rig fits the experiment
(``exp.rig_legs``), and the output folder can be written.

Results are written as

- ``metrics.json``: ``{"experiment", "seed", "duration_s", "controllers":
  {name: {metric: number, ..., "diverged": bool}}}`` (metric names carry units),
- ``timeseries.npz``: every logged signal, ``<controller>/<signal>`` keys plus a
  ``units`` table,
- ``settings.json``: tuned gains and settings (when the experiment records any),
- ``*.png`` plots and ``report.md`` (the table and the plots, for a person),
- ``manifest.json``: every other file of the run with its size and SHA-256
  (:func:`verify_run_folder` checks a folder against it).

The run folder is published atomically (:func:`write_run_folder`): everything is
written into a temporary sibling ``DIR.tmp.<pid>.<random>`` which is renamed to
``DIR`` at the end, so an interrupted or killed run leaves either a complete folder
or none (temporary siblings of dead processes are removed by the next run). A
folder holding a previous run is refused unless ``force=True``, which replaces it
(old folder renamed away, new one renamed in, old one deleted).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import math
import os
import pkgutil
import shutil
import signal
import sys
import tempfile
import time
import warnings
from abc import ABC, abstractmethod
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from optctl.exceptions import ConfigError, ExperimentError
from optctl.fsutil import TMP_MARK, atomic_write_bytes, atomic_write_json, atomic_write_text, sha256_file

__all__ = [
    "ControllerRun",
    "ExperimentResult",
    "Experiment",
    "Progress",
    "ENTRY_POINT_GROUP",
    "MAX_DURATION_S",
    "SEED_LIMIT",
    "registry",
    "get_experiment",
    "resolve_experiment",
    "load_factory",
    "validate_run_options",
    "check_output_dir",
    "write_run_folder",
    "publish_folder",
    "verify_run_folder",
    "clean_stale_siblings",
    "is_run_folder",
    "write_report",
    "run_experiment",
    "extras_wanted",
    "metrics_only",
]

#: Entry-point group of experiments contributed by installed packages.
ENTRY_POINT_GROUP = "optctl.experiments"
#: Default longest simulated duration an experiment accepts [s].
MAX_DURATION_S = 3600.0
#: Seeds are integers in ``[0, SEED_LIMIT)`` (what ``numpy`` seeds everywhere accept).
SEED_LIMIT = 2**32
#: Files whose presence marks a folder as an optctl run folder.
RUN_MARKERS = ("manifest.json", "metrics.json")
MANIFEST = "manifest.json"


@dataclass
class ControllerRun:
    """One controller's run inside an experiment.

    Attributes
    ----------
    name : str
        Controller name as it appears in ``metrics.json``.
    metrics : dict
        ``{metric_name_with_unit: float}``.
    diverged : bool
        The run was stopped by the divergence guard (metrics cover the part run).
    message : str
        Why it diverged (time and quantity), or notes.
    series : dict
        Time series, each an array whose first axis is time; ``"t_s"`` is the time.
    units : dict
        Unit of each series key.
    """

    name: str
    metrics: dict[str, float]
    diverged: bool = False
    message: str = ""
    series: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)


@dataclass
class ExperimentResult:
    """All controller runs of an experiment plus what produced them."""

    experiment: str
    seed: int
    duration_s: float
    runs: list[ControllerRun]
    extra: dict[str, Any] = field(default_factory=dict)  # tuned gains, settings

    def run(self, name: str) -> ControllerRun:
        for r in self.runs:
            if r.name == name:
                return r
        raise KeyError(f"no controller {name!r}; have {[r.name for r in self.runs]}")

    def metrics_dict(self) -> dict[str, Any]:
        def clean(v: Any) -> Any:
            if isinstance(v, (bool, np.bool_)):
                return bool(v)
            if isinstance(v, (int, np.integer)):
                return int(v)
            v = float(v)
            return v if math.isfinite(v) else None

        return {
            "experiment": self.experiment,
            "seed": int(self.seed),
            "duration_s": float(self.duration_s),
            "controllers": {
                r.name: {**{k: clean(v) for k, v in r.metrics.items()}, "diverged": bool(r.diverged)}
                for r in self.runs
            },
        }

    def table(self) -> str:
        """A plain-text comparison table (controllers as rows)."""
        keys: list[str] = []
        for r in self.runs:
            keys += [k for k in r.metrics if k not in keys]
        head = ["controller", *keys, "diverged"]
        rows = []
        for r in self.runs:
            cells = [r.name]
            for k in keys:
                v = r.metrics.get(k)
                cells.append("-" if v is None else f"{v:.4g}")
            cells.append("yes" if r.diverged else "no")
            rows.append(cells)
        widths = [max(len(str(c)) for c in col) for col in zip(head, *rows)]
        fmt = "  ".join(f"{{:<{w}}}" for w in widths)
        lines = [fmt.format(*head), fmt.format(*["-" * w for w in widths])]
        lines += [fmt.format(*r) for r in rows]
        return "\n".join(lines)

    def save(self, out_dir: str | os.PathLike[str]) -> list[Path]:
        """Write ``metrics.json``, ``timeseries.npz`` and ``settings.json`` into ``out_dir``.

        Each file is written atomically (:mod:`optctl.fsutil`); the folder is created.
        A whole run folder is published atomically by :func:`write_run_folder`.

        Returns
        -------
        list of pathlib.Path
            The files written.
        """
        import io

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {}
        units: list[str] = []
        for r in self.runs:
            for k, v in r.series.items():
                arrays[f"{r.name}/{k}"] = np.asarray(v)
                units.append(f"{r.name}/{k}={r.units.get(k, '')}")
        arrays["units"] = np.array(units)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        written = [atomic_write_bytes(out_dir / "timeseries.npz", buf.getvalue())]
        if self.extra:
            written.append(atomic_write_json(out_dir / "settings.json", self.extra, default=_json_default))
        written.append(atomic_write_json(out_dir / "metrics.json", self.metrics_dict()))
        return written


def _json_default(v: Any) -> Any:
    """``settings.json`` values: numpy arrays/scalars and paths become JSON."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.integer, np.bool_)):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    return float(v)


_EXTRAS: ContextVar[bool] = ContextVar("optctl_extras_wanted", default=True)


def extras_wanted() -> bool:
    """False inside :func:`metrics_only`: an experiment may then skip the work that feeds
    only ``ExperimentResult.extra`` (sweeps, ablation curves, paper-gain comparison runs),
    never a run of ``ExperimentResult.runs`` or any of its metrics."""
    return _EXTRAS.get()


@contextmanager
def metrics_only() -> Iterator[None]:
    """Inside the block :func:`extras_wanted` is False. A campaign sample
    (:func:`optctl.campaign.run_sample`) runs the experiment this way: its table holds
    the controllers' metrics only, so the extras would be computed and dropped."""
    token = _EXTRAS.set(False)
    try:
        yield
    finally:
        _EXTRAS.reset(token)


class Progress:
    """Progress display on stderr (one line per controller, updated in place)."""

    def __init__(self, enabled: bool = True, stream=None) -> None:
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self._label = ""
        self._t0 = time.perf_counter()
        self._last = 0.0

    def start(self, label: str) -> None:
        self._label = label
        self._t0 = time.perf_counter()
        self._last = 0.0
        self.update(0.0)

    def update(self, fraction: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if fraction < 1.0 and now - self._last < 0.2:
            return
        self._last = now
        n = int(30 * min(max(fraction, 0.0), 1.0))
        end = "\n" if fraction >= 1.0 else ""
        self.stream.write(
            f"\r  {self._label:<24} [{'#' * n}{'.' * (30 - n)}] {100 * fraction:5.1f}%  "
            f"{now - self._t0:6.1f} s{end}"
        )
        self.stream.flush()

    def done(self) -> None:
        self.update(1.0)


class Experiment(ABC):
    """A scripted comparison.

    Subclasses set ``name``, ``description``, ``default_duration_s`` and
    ``ci_duration_s`` (the shortened duration CI runs) and implement :meth:`run`;
    :meth:`plot` writes PNG files and returns their paths.

    Attributes
    ----------
    rig_legs : int or None
        Number of legs of the hydraulic-platform rig the experiment runs on; ``None``
        (default) means it does not take ``--rig``. An experiment that sets it accepts
        ``run(duration_s, seed, progress, rig=..., retune=...)``.
    min_duration_s : float
        Shortest duration [s] that yields metrics (the fade-in/settling window the
        metrics skip plus a margin of samples). The default, 1.2 s, covers the 1 s
        fade-in most experiments use plus 0.2 s (100 samples at 500 Hz) of metric
        window; experiments with another window override it.
    max_duration_s : float
        Longest duration [s] accepted (default :data:`MAX_DURATION_S`): the logged
        series of longer runs no longer fit in memory.
    """

    name: str
    description: str
    default_duration_s: float
    ci_duration_s: float
    rig_legs: int | None = None
    min_duration_s: float = 1.2
    max_duration_s: float = MAX_DURATION_S

    @abstractmethod
    def run(self, duration_s: float, seed: int, progress: Progress) -> ExperimentResult:
        """Run every controller; never raises on a diverging controller.

        Experiments with ``rig_legs`` set also accept the keywords ``rig`` (an
        :class:`optctl.Rig` or ``None`` for the built-in rig) and ``retune`` (bool).
        """

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        return []


# ---------------------------------------------------------------------------
# registry and resolution


def _as_experiment(obj: Any, where: str) -> Experiment:
    """``obj`` if it is an :class:`Experiment`, else ``obj()`` checked to be one."""
    if isinstance(obj, type) and issubclass(obj, Experiment):
        obj = obj()
    elif not isinstance(obj, Experiment):
        if not callable(obj):
            raise ExperimentError(f"{where} is a {type(obj).__name__}, not an Experiment or a factory returning one")
        try:
            obj = obj()
        except Exception as exc:  # noqa: BLE001 - user code: report it in one line
            raise ExperimentError(f"{where}() raised {type(exc).__name__}: {_one_line(exc)}") from exc
        if not isinstance(obj, Experiment):
            raise ExperimentError(
                f"{where}() returned a {type(obj).__name__}; it must return an optctl.runner.Experiment"
            )
    for attr in ("name", "description", "default_duration_s"):
        if not hasattr(obj, attr):
            raise ExperimentError(f"experiment from {where} has no {attr!r}; set it on the class")
    if not isinstance(obj.name, str) or not obj.name.strip() or any(c.isspace() for c in obj.name):
        raise ExperimentError(f"experiment from {where} has name {obj.name!r}; give a non-empty name without spaces")
    return obj


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def load_factory(spec: str) -> Any:
    """Import ``module`` and return attribute ``attr`` (dotted) of ``"module:attr"``.

    Raises
    ------
    ConfigError
        If ``spec`` is malformed, the module cannot be imported or has no such
        attribute (the message names which).
    """
    mod_name, sep, attr = spec.partition(":")
    if not sep or not mod_name or not attr or ":" in attr:
        raise ConfigError(f"{spec!r} is not of the form module:factory (e.g. mypkg.experiments:make)")
    try:
        mod = importlib.import_module(mod_name)
    except Exception as exc:  # noqa: BLE001 - ImportError and whatever the module raises
        raise ConfigError(
            f"cannot import module {mod_name!r} of {spec!r}: {type(exc).__name__}: {_one_line(exc)} "
            "(is it on PYTHONPATH?)"
        ) from exc
    obj: Any = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"module {mod_name!r} has no attribute {attr!r} (from {spec!r})")
        obj = getattr(obj, part)
    return obj


def _entry_point_experiments() -> dict[str, Experiment]:
    found: dict[str, Experiment] = {}
    try:
        eps = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception:  # noqa: BLE001 - broken metadata of some installed package
        return found
    for ep in sorted(eps, key=lambda e: e.name):
        try:
            exp = _as_experiment(ep.load(), f"entry point {ep.name!r} ({ep.value})")
        except Exception as exc:  # noqa: BLE001 - one broken plugin must not hide the others
            warnings.warn(f"optctl: skipping entry point {ep.name!r} of group {ENTRY_POINT_GROUP}: "
                          f"{_one_line(exc)}", RuntimeWarning, stacklevel=2)
            continue
        found.setdefault(exp.name, exp)
    return found


def registry() -> dict[str, Experiment]:
    """Every experiment by name: :mod:`optctl.experiments`, then entry points.

    Installed packages contribute experiments through the entry-point group
    :data:`ENTRY_POINT_GROUP` (``optctl.experiments``); each entry point is an
    :class:`Experiment` instance or a zero-argument factory returning one. A built-in
    name wins over an entry point of the same name (with a warning); a broken entry
    point is skipped with a warning.
    """
    # plugin discovery by name (the experiments sit above the runner: never a static import)
    pkg = importlib.import_module("optctl.experiments")

    found: dict[str, Experiment] = {}
    for mod in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if mod.name.startswith("_"):
            continue
        m = importlib.import_module(f"{pkg.__name__}.{mod.name}")
        exp = getattr(m, "EXPERIMENT", None)
        if isinstance(exp, Experiment):
            found[exp.name] = exp
    for name, exp in _entry_point_experiments().items():
        if name in found:
            warnings.warn(f"optctl: entry point experiment {name!r} is shadowed by the built-in one",
                          RuntimeWarning, stacklevel=2)
            continue
        found[name] = exp
    return found


def get_experiment(name: str) -> Experiment:
    """The registered experiment ``name`` (:class:`ExperimentError` listing the known ones)."""
    reg = registry()
    if name not in reg:
        raise ExperimentError(
            f"unknown experiment {name!r}; known experiments: {', '.join(sorted(reg))} "
            "(or module:factory for your own)"
        )
    return reg[name]


def resolve_experiment(exp_or_name: Experiment | str) -> Experiment:
    """An :class:`Experiment` from an instance, a registry name or ``"module:factory"``.

    ``"module:factory"`` imports ``module`` (from ``sys.path``/``PYTHONPATH``) and
    calls ``factory()``, which must return an :class:`Experiment` (an instance or a
    subclass is accepted as is).
    """
    if isinstance(exp_or_name, Experiment):
        return _as_experiment(exp_or_name, type(exp_or_name).__name__)
    if not isinstance(exp_or_name, str):
        raise ExperimentError(
            f"experiment must be an Experiment, a name or module:factory, got {type(exp_or_name).__name__}"
        )
    if ":" in exp_or_name:
        return _as_experiment(load_factory(exp_or_name), exp_or_name)
    return get_experiment(exp_or_name)


# ---------------------------------------------------------------------------
# option validation


def _validate_duration(exp: Experiment, duration_s: Any) -> float:
    lo = float(getattr(exp, "min_duration_s", Experiment.min_duration_s))
    hi = float(getattr(exp, "max_duration_s", Experiment.max_duration_s))
    given = duration_s
    if duration_s is None:
        duration_s = exp.default_duration_s
    if isinstance(duration_s, (bool, np.bool_)):
        raise ConfigError(f"--duration must be a number of seconds, got {given!r}")
    try:
        dur = float(duration_s)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"--duration must be a number of seconds, got {given!r}") from None
    if not (math.isfinite(dur) and lo <= dur <= hi):
        what = "the default duration of " if given is None else ""
        raise ConfigError(
            f"--duration must be between {lo:g} and {hi:g} s for {exp.name} "
            f"(shortest that yields metrics .. longest accepted), got {what}{duration_s!r}"
        )
    return dur


def _validate_seed(seed: Any) -> int:
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        if isinstance(seed, (float, np.floating)) and math.isfinite(seed) and float(seed).is_integer():
            seed = int(seed)
        else:
            raise ConfigError(f"--seed must be an integer in [0, 2**32) = 0 .. {SEED_LIMIT - 1}, got {seed!r}")
    seed = int(seed)
    if not 0 <= seed < SEED_LIMIT:
        raise ConfigError(f"--seed must be an integer in [0, 2**32) = 0 .. {SEED_LIMIT - 1}, got {seed}")
    return seed


def _load_rig(rig: Any) -> Any:
    if isinstance(rig, (str, os.PathLike)):
        from optctl.rig import Rig

        return Rig.from_toml(rig)
    return rig


def validate_run_options(
    exp: Experiment,
    duration_s: Any = None,
    seed: Any = 0,
    backend: str = "casadi",
    rig: Any = None,
    retune: bool = False,
    tune_budget: Any = None,
) -> tuple[float, int]:
    """Check every run option of ``exp`` before any work.

    Returns
    -------
    (float, int)
        The duration [s] (``exp.default_duration_s`` when ``None``) and the seed.

    Raises
    ------
    ConfigError
        A value outside its accepted range (the message states the range).
    ExperimentError
        A rig given to an experiment that takes none (``exp.rig_legs is None``), or a
        rig whose number of legs differs from ``exp.rig_legs``.
    """
    from optctl.runtime import BACKENDS

    dur = _validate_duration(exp, duration_s)
    seed = _validate_seed(seed)
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ConfigError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    legs = getattr(exp, "rig_legs", None)
    if retune and legs is None:
        raise ExperimentError(f"experiment {exp.name} does not take --retune: it runs on its built-in plant only")
    if tune_budget is not None:
        if legs is None:
            raise ExperimentError(f"experiment {exp.name} does not take --tune-budget: it runs on its built-in plant only")
        if isinstance(tune_budget, bool) or not isinstance(tune_budget, (int, np.integer)) or not 1 <= tune_budget <= 100000:
            raise ConfigError(f"--tune-budget must be an integer in [1, 100000] evaluations, got {tune_budget!r}")
    if rig is not None:
        if legs is None:
            raise ExperimentError(
                f"experiment {exp.name} does not take --rig: it runs on its built-in plant only "
                "(experiments that take one: see optctl list)"
            )
        n = getattr(rig, "n_legs", None)
        if n != legs:
            raise ExperimentError(
                f"experiment {exp.name} needs a {legs}-leg rig; rig {getattr(rig, 'name', rig)!r} "
                f"({getattr(rig, 'source', '?')}) has {n} legs"
            )
    return dur, seed


# ---------------------------------------------------------------------------
# run folders: checked before work, published atomically


def is_run_folder(path: str | os.PathLike[str]) -> bool:
    """``path`` is a folder holding an optctl run (``manifest.json`` or ``metrics.json``)."""
    p = Path(path)
    return p.is_dir() and any((p / m).exists() for m in RUN_MARKERS)


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def check_output_dir(
    out_dir: str | os.PathLike[str],
    force: bool = False,
    *,
    option: str = "--out",
    is_ours: Callable[[Path], bool] = is_run_folder,
    what: str = "a previous run",
) -> Path:
    """Check before any work that ``out_dir`` can receive a run folder.

    ``out_dir`` must not be a file; if it exists it must be empty, or hold
    ``what`` (``is_ours``) and ``force`` be true (it is then replaced at the end);
    its nearest existing ancestor must be a folder in which this process can create
    a folder (probed by creating and removing one). Nothing is created.

    Returns
    -------
    pathlib.Path
        ``out_dir`` made absolute.

    Raises
    ------
    ConfigError
        One line saying what is wrong and what to do.
    """
    out = Path(os.path.abspath(os.fspath(out_dir)))
    if os.path.lexists(out):
        if not out.is_dir():
            raise ConfigError(f"{option} {out} is a file, not a folder; give a folder path")
        try:
            entries = [e for e in os.listdir(out)]
        except OSError as exc:
            raise ConfigError(f"{option} {out} cannot be read: {exc.strerror}; choose another folder") from None
        if entries:
            if not is_ours(out):
                raise ConfigError(
                    f"{option} {out} is a non-empty folder that does not hold {what}; "
                    "choose a new or empty folder (optctl never deletes files it did not write)"
                )
            if not force:
                raise ConfigError(
                    f"{option} {out} already holds {what}; pass --force to replace it, or choose another folder"
                )
    anc = _nearest_existing(out.parent)
    if not anc.is_dir():
        raise ConfigError(f"{option} {out}: {anc} is a file, not a folder; give a path under a folder")
    try:
        probe = tempfile.mkdtemp(prefix=f".optctl-probe{TMP_MARK}{os.getpid()}.", dir=anc)
        os.rmdir(probe)
    except OSError as exc:
        raise ConfigError(
            f"{option} {out}: cannot create folders in {anc} ({exc.strerror}); choose a writable location"
        ) from None
    return out


def _tmp_sibling_pid(name: str, stem: str) -> int | None:
    """The pid in ``<stem>.tmp.<pid>.<rand>[.old]``, or ``None`` if ``name`` is not one."""
    pre = f"{stem}{TMP_MARK}"
    if not name.startswith(pre):
        return None
    pid = name[len(pre):].split(".", 1)[0]
    return int(pid) if pid.isdigit() else None


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def clean_stale_siblings(out_dir: str | os.PathLike[str], older_than_s: float = 24 * 3600.0) -> int:
    """Remove temporary siblings ``DIR.tmp.<pid>.*`` left by killed writers of ``out_dir``.

    A sibling is stale when its process is gone, or (pid reused) when it is older
    than ``older_than_s``. Returns the number removed; errors are ignored.
    """
    out = Path(os.path.abspath(os.fspath(out_dir)))
    try:
        entries = list(out.parent.iterdir())
    except OSError:
        return 0
    n = 0
    now = time.time()
    for p in entries:
        pid = _tmp_sibling_pid(p.name, out.name)
        if pid is None or pid == os.getpid():
            continue
        try:
            old = now - p.lstat().st_mtime > older_than_s
            if _pid_alive(pid) and not old:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            n += 1
        except OSError:
            pass
    return n


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def _signals_deferred() -> Iterator[None]:
    """Defer SIGINT/SIGTERM/SIGHUP (main thread) so a rename sequence completes."""
    sigs = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, OSError, ValueError):
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _new_tmp_sibling(out: Path) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f"{out.name}{TMP_MARK}{os.getpid()}.", dir=out.parent))


def publish_folder(tmp: Path, out: Path, force: bool = False) -> Path:
    """Rename the finished folder ``tmp`` to ``out`` (a sibling), atomically.

    ``out`` absent or empty: one :func:`os.rename`. ``out`` holding something and
    ``force``: ``out`` is renamed away to ``<out>.tmp.<pid>.<rand>.old``, ``tmp``
    renamed in, the old one deleted; signals are deferred during the two renames,
    and a kill between them leaves no ``out`` (never a mixed one).
    """
    tmp, out = Path(tmp), Path(out)
    with _signals_deferred():
        try:
            os.rename(tmp, out)  # absent or empty target: atomic
        except OSError:
            if not os.path.lexists(out):
                raise
            if not force:
                raise ConfigError(f"{out} appeared during the run and holds files; pass --force to replace it") from None
            old = Path(f"{tmp}.old")
            os.rename(out, old)
            os.rename(tmp, out)
            _fsync_dir(out.parent)
            shutil.rmtree(old, ignore_errors=True)
        _fsync_dir(out.parent)
    return out


def write_run_folder(
    result: ExperimentResult,
    exp: Experiment,
    out_dir: str | os.PathLike[str],
    plot: bool = True,
    force: bool = False,
) -> Path:
    """Write ``result`` (files, plots, report, manifest) as the run folder ``out_dir``.

    Everything goes into a temporary sibling ``DIR.tmp.<pid>.<random>``;
    ``manifest.json`` (every file with its size and SHA-256) is written last and the
    folder renamed into place (:func:`publish_folder`). On any error or interrupt the
    temporary folder is removed and ``out_dir`` is left as it was.
    """
    out = check_output_dir(out_dir, force)
    clean_stale_siblings(out)
    tmp = _new_tmp_sibling(out)
    try:
        result.save(tmp)
        plots = exp.plot(result, tmp) if plot else []
        plots = [tmp / Path(p).name for p in plots]
        write_report(result, exp, tmp, plots)
        for p in [p for p in tmp.rglob("*") if TMP_MARK in p.name and p.is_file()]:
            p.unlink(missing_ok=True)  # a temporary file some writer left midway
        files = sorted(p for p in tmp.rglob("*") if p.is_file() and p.name != MANIFEST)
        manifest = {
            "experiment": result.experiment,
            "seed": int(result.seed),
            "duration_s": float(result.duration_s),
            "files": {
                p.relative_to(tmp).as_posix(): {"bytes": p.stat().st_size, "sha256": sha256_file(p)}
                for p in files
            },
        }
        atomic_write_json(tmp / MANIFEST, manifest)
        _fsync_dir(tmp)
        publish_folder(tmp, out, force)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def verify_run_folder(out_dir: str | os.PathLike[str]) -> list[str]:
    """Problems of a run folder against its ``manifest.json`` (empty list: complete).

    Checks that the manifest exists, that every listed file exists with its size and
    SHA-256, and that the folder holds no file the manifest does not list.
    """
    import json

    out = Path(out_dir)
    mf = out / MANIFEST
    if not mf.is_file():
        return [f"{mf} is missing"]
    try:
        listed = json.loads(mf.read_text())["files"]
    except (ValueError, KeyError, TypeError) as exc:
        return [f"{mf} is unreadable: {exc}"]
    problems = []
    for rel, meta in sorted(listed.items()):
        p = out / rel
        if not p.is_file():
            problems.append(f"{rel}: missing")
        elif p.stat().st_size != meta["bytes"] or sha256_file(p) != meta["sha256"]:
            problems.append(f"{rel}: size or sha256 differs from the manifest")
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out).as_posix()
        if p.is_file() and rel != MANIFEST and rel not in listed:
            problems.append(f"{rel}: not listed in the manifest")
    return problems


def write_report(result: ExperimentResult, exp: Experiment, out_dir: Path, plots: list[Path]) -> None:
    """Write ``report.md`` (description, table, notes, plots) into ``out_dir``."""
    lines = [
        f"# {exp.name}",
        "",
        exp.description,
        "",
        f"seed {result.seed}, duration {result.duration_s:g} s",
        "",
        "```",
        result.table(),
        "```",
        "",
    ]
    for r in result.runs:
        if r.diverged or r.message:
            lines.append(f"- {r.name}: {r.message}")
    lines += [f"![{p.stem}]({p.name})" for p in plots]
    atomic_write_text(Path(out_dir) / "report.md", "\n".join(lines) + "\n")


# ---------------------------------------------------------------------------
# running


def run_experiment(
    exp_or_name: Experiment | str,
    out_dir: str | os.PathLike[str] | None,
    duration_s: float | None = None,
    seed: int = 0,
    progress: bool = True,
    plot: bool = True,
    on_result: Callable[[ExperimentResult], None] | None = None,
    backend: str = "casadi",
    rig: Any = None,
    retune: bool = False,
    force: bool = False,
    tune_budget: int | None = None,
) -> ExperimentResult:
    """Run an experiment and write its run folder to ``out_dir`` (if given).

    Parameters
    ----------
    exp_or_name : Experiment or str
        An experiment object, a registry name or ``"module:factory"``
        (:func:`resolve_experiment`).
    out_dir : path or None
        Run folder to publish (atomically, :func:`write_run_folder`); ``None`` writes
        nothing.
    duration_s : float, optional
        Simulated time [s], in ``[exp.min_duration_s, exp.max_duration_s]``; default
        ``exp.default_duration_s``.
    seed : int
        Noise/disturbance seed in ``[0, 2**32)``.
    progress, plot : bool
        Progress display on stderr; PNG plots.
    on_result : callable, optional
        Called with the result before it is written.
    backend : {"casadi", "c"}
        How CasADi laws run in every closed loop of the experiment (``"c"``: the
        generated embedded C; see :mod:`optctl.runtime`).
    rig : optctl.Rig or path, optional
        Run on this rig instead of the built-in one (only experiments with
        ``rig_legs``; the rig must have that many legs). A path is loaded with
        :meth:`optctl.Rig.from_toml`.
    retune : bool
        Re-run the experiment's tuning procedure instead of using cached gains.
    force : bool
        Replace an ``out_dir`` that holds a previous run.
    tune_budget : int, optional
        Cap each tuning search of the experiment at this many evaluations (a quick look
        on a new rig; the result is cached under its own procedure hash, never in place
        of the full procedure's, and ``settings.json`` records the budget).

    Raises
    ------
    ConfigError, ExperimentError
        Before any work, for any invalid option (see :func:`validate_run_options`,
        :func:`check_output_dir`).
    """
    from optctl.runtime import CONTROLLER_BACKEND

    exp = resolve_experiment(exp_or_name)
    rig = _load_rig(rig)
    dur, seed = validate_run_options(exp, duration_s, seed, backend, rig, retune, tune_budget)
    if backend == "c":
        import optctl.codegen.sil  # noqa: F401  (registers the "c" controller backend, optctl.runtime)
    if out_dir is not None:
        check_output_dir(out_dir, force)
    token = CONTROLLER_BACKEND.set(backend)
    try:
        if rig is None and not retune and tune_budget is None:
            result = exp.run(dur, seed, Progress(progress))
        elif tune_budget is None:
            result = exp.run(dur, seed, Progress(progress), rig=rig, retune=bool(retune))
        else:
            result = exp.run(dur, seed, Progress(progress), rig=rig, retune=bool(retune),
                             tune_budget=int(tune_budget))
            result.extra.setdefault("tune_budget", int(tune_budget))
    finally:
        CONTROLLER_BACKEND.reset(token)
    result.extra.setdefault("backend", backend)
    if rig is not None:
        result.extra.setdefault("rig", {
            "name": getattr(rig, "name", None), "source": str(getattr(rig, "source", "")),
            "n_legs": getattr(rig, "n_legs", None), "content_hash": getattr(rig, "content_hash", None),
        })
    if on_result is not None:
        on_result(result)
    if out_dir is not None:
        write_run_folder(result, exp, out_dir, plot=plot, force=force)
    return result
