"""Experiment registry and runner used by the CLI.

An experiment is plant + controllers + reference + disturbances/faults + duration +
metrics. Each file in ``experiments/`` (installed as :mod:`optctl.experiments`)
defines one module-level ``EXPERIMENT``, an :class:`Experiment` instance; the
registry discovers them, so adding a file adds an experiment.

Results are written as

- ``metrics.json``: ``{"experiment", "seed", "duration_s", "controllers":
  {name: {metric: number, ..., "diverged": bool}}}`` (metric names carry units),
- ``timeseries.npz``: every logged signal, ``<controller>/<signal>`` keys plus a
  ``units`` table,
- ``*.png`` plots and ``report.md`` (the table and the plots, for a person).
"""

from __future__ import annotations

import importlib
import json
import math
import pkgutil
import sys
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from optctl.exceptions import ExperimentError

__all__ = [
    "ControllerRun",
    "ExperimentResult",
    "Experiment",
    "Progress",
    "registry",
    "get_experiment",
    "run_experiment",
]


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

    def save(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "metrics.json").write_text(json.dumps(self.metrics_dict(), indent=2) + "\n")
        arrays: dict[str, np.ndarray] = {}
        units: list[str] = []
        for r in self.runs:
            for k, v in r.series.items():
                arrays[f"{r.name}/{k}"] = np.asarray(v)
                units.append(f"{r.name}/{k}={r.units.get(k, '')}")
        arrays["units"] = np.array(units)
        np.savez_compressed(out_dir / "timeseries.npz", **arrays)
        if self.extra:
            (out_dir / "settings.json").write_text(json.dumps(self.extra, indent=2, default=float) + "\n")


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
    """

    name: str
    description: str
    default_duration_s: float
    ci_duration_s: float

    @abstractmethod
    def run(self, duration_s: float, seed: int, progress: Progress) -> ExperimentResult:
        """Run every controller; never raises on a diverging controller."""

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        return []


def registry() -> dict[str, Experiment]:
    """Every experiment in :mod:`optctl.experiments`, by name."""
    import optctl.experiments as pkg

    found: dict[str, Experiment] = {}
    for mod in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if mod.name.startswith("_"):
            continue
        m = importlib.import_module(f"{pkg.__name__}.{mod.name}")
        exp = getattr(m, "EXPERIMENT", None)
        if isinstance(exp, Experiment):
            found[exp.name] = exp
    return found


def get_experiment(name: str) -> Experiment:
    reg = registry()
    if name not in reg:
        raise ExperimentError(
            f"unknown experiment {name!r}; known experiments: {', '.join(sorted(reg))}"
        )
    return reg[name]


def write_report(result: ExperimentResult, exp: Experiment, out_dir: Path, plots: list[Path]) -> None:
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
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")


def run_experiment(
    name: str,
    out_dir: Path | None,
    duration_s: float | None = None,
    seed: int = 0,
    progress: bool = True,
    plot: bool = True,
    on_result: Callable[[ExperimentResult], None] | None = None,
    backend: str = "casadi",
) -> ExperimentResult:
    """Run experiment ``name`` and write its files to ``out_dir`` (if given).

    ``backend`` selects how CasADi laws run in every closed loop of the experiment
    (``"casadi"`` or ``"c"``, the generated embedded C; see
    :data:`optctl.sim.loop.CONTROLLER_BACKEND`).
    """
    from optctl.sim.loop import BACKENDS, CONTROLLER_BACKEND

    exp = get_experiment(name)
    dur = exp.default_duration_s if duration_s is None else float(duration_s)
    if not dur > 0:
        raise ExperimentError(f"--duration must be > 0 s, got {duration_s}")
    if backend not in BACKENDS:
        raise ExperimentError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
    token = CONTROLLER_BACKEND.set(backend)
    try:
        result = exp.run(dur, int(seed), Progress(progress))
    finally:
        CONTROLLER_BACKEND.reset(token)
    result.extra.setdefault("backend", backend)
    if on_result is not None:
        on_result(result)
    if out_dir is not None:
        result.save(out_dir)
        plots = exp.plot(result, out_dir) if plot else []
        write_report(result, exp, out_dir, plots)
    return result
