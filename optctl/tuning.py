r"""Recorded automatic gain search, shared by every experiment's tuned controllers.

Baselines (and proposed laws) are tuned by a *procedure*, never by hand: a cost
:math:`J(\theta)` — typically a closed-loop simulation of the same plant and
trajectory as the experiment, on a different noise seed — is minimised over the
gains :math:`\theta` and every evaluation is logged, so the chosen gains and how they
were found are saved with the experiment (``result.extra``).

Two searches:

- :func:`coordinate_search` — cyclic coordinate descent over multiplicative (or
  additive) steps: for each gain in turn, try ``value * factor`` for each factor,
  keep the best; repeat ``sweeps`` times; stop early when a sweep improves nothing.
  Cheap, derivative-free, robust to a non-smooth cost (saturation, divergence), and
  it starts from a documented initial guess.
- :func:`grid_search` — exhaustive over a Cartesian grid.
- :func:`grid_then_coordinate` — a coarse grid over the gains that interact most
  (e.g. PID ``Kp x Ki``: the integral gain only pays off once it is large, a flat
  region a local search from a small value never leaves), then the coordinate search
  over all gains from the best grid point. One log, one result.

Both memoise evaluations (a revisited point is not re-simulated) and treat a
non-finite cost (diverged run) as :math:`+\infty`. Deterministic: no random draws.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from optctl.exceptions import ConfigError

__all__ = ["TuningResult", "coordinate_search", "grid_search", "grid_then_coordinate", "DEFAULT_FACTORS"]

DEFAULT_FACTORS: tuple[float, ...] = (0.5, 0.7, 1.4, 2.0)


@dataclass
class TuningResult:
    """Outcome of a gain search.

    Attributes
    ----------
    gains : dict
        The best gains found.
    cost : float
        Their cost.
    log : list of dict
        Every *distinct* evaluation in order: ``{"gains": {...}, "cost": float}``.
    procedure : str
        Human-readable description (search, steps, sweeps, cost).
    seconds : float
        Wall time of the search [s].
    """

    gains: dict[str, float]
    cost: float
    log: list[dict[str, Any]] = field(default_factory=list)
    procedure: str = ""
    seconds: float = 0.0

    @property
    def evaluations(self) -> int:
        return len(self.log)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary for ``ExperimentResult.extra``."""
        c = self.cost if math.isfinite(self.cost) else None
        return {
            "gains": dict(self.gains),
            "cost": c,
            "evaluations": self.evaluations,
            "procedure": self.procedure,
            "seconds": round(self.seconds, 3),
            "log": [{"gains": e["gains"], "cost": e["cost"] if math.isfinite(e["cost"]) else None} for e in self.log],
        }


class _Memo:
    def __init__(self, cost: Callable[[dict[str, float]], float], names: Sequence[str]) -> None:
        self.cost = cost
        self.names = list(names)
        self.cache: dict[tuple, float] = {}
        self.log: list[dict[str, Any]] = []

    def __call__(self, g: Mapping[str, float]) -> float:
        key = tuple(round(float(g[k]), 12) for k in self.names)
        if key in self.cache:
            return self.cache[key]
        c = float(self.cost(dict(g)))
        if not math.isfinite(c):
            c = math.inf
        self.cache[key] = c
        self.log.append({"gains": {k: float(g[k]) for k in self.names}, "cost": c})
        return c


def coordinate_search(
    cost: Callable[[dict[str, float]], float],
    x0: Mapping[str, float],
    *,
    factors: Mapping[str, Sequence[float]] | Sequence[float] = DEFAULT_FACTORS,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    sweeps: int = 2,
    additive: Sequence[str] = (),
    refine: Sequence[float] = (),
    refine_sweeps: int = 1,
    stages: Sequence[tuple[Sequence[float], int]] | None = None,
    description: str = "",
) -> TuningResult:
    """Cyclic coordinate search over multiplicative steps, optionally refined.

    Parameters
    ----------
    cost : callable
        ``cost(gains: dict) -> float`` (lower is better; ``inf``/``nan`` = failed).
    x0 : mapping
        Initial gains; the search order is the mapping order.
    factors : sequence or mapping of sequences
        Trial multipliers of the current value (per gain if a mapping). For gains in
        ``additive`` they are added instead (for gains that may be 0).
    bounds : mapping, optional
        ``{name: (lo, hi)}``; trials outside are skipped.
    sweeps : int
        Maximum number of passes over all gains (stops early without improvement).
    refine : sequence of float
        Finer factors (same for every gain) for up to ``refine_sweeps`` further passes
        once the coarse passes are done (e.g. ``(0.7, 1.4)`` after ``(0.25, ..., 4)``).
    stages : sequence of (factors, sweeps), optional
        Coarse-to-fine schedule, e.g. ``[((1/16, 1/4, 4, 16), 2), ((0.5, 2), 2),
        ((0.7, 1.4), 1)]``: wide steps first so a flat region of the cost (a gain
        that only matters once it is large) does not trap the search. Overrides
        ``factors``/``sweeps``/``refine``.
    description : str
        What the cost is (stored in the procedure text).

    Returns
    -------
    TuningResult
    """
    if sweeps < 1:
        raise ConfigError(f"coordinate_search: sweeps must be >= 1, got {sweeps}")
    if not x0:
        raise ConfigError("coordinate_search: x0 must name at least one gain")
    names = list(x0)
    fac = {k: tuple(factors[k]) for k in names} if isinstance(factors, Mapping) else {k: tuple(factors) for k in names}
    bounds = dict(bounds or {})
    t0 = time.perf_counter()
    J = _Memo(cost, names)
    best = {k: float(v) for k, v in x0.items()}
    best_c = J(best)
    if stages is not None:
        if not stages or any(n < 1 or not f for f, n in stages):
            raise ConfigError("coordinate_search: stages must be non-empty (factors, sweeps >= 1) pairs")
        plan = [({k: tuple(f) for k in names}, int(n)) for f, n in stages]
    else:
        plan = [(fac, sweeps)]
        if refine:
            plan.append(({k: tuple(refine) for k in names}, refine_sweeps))
    for stage_fac, n_sweeps in plan:
        for _ in range(n_sweeps):
            improved = False
            for k in names:
                base = best[k]
                for f in stage_fac[k]:
                    trial = dict(best)
                    trial[k] = base + f if k in additive else base * f
                    lo, hi = bounds.get(k, (-math.inf, math.inf))
                    if not lo <= trial[k] <= hi:
                        continue
                    c = J(trial)
                    if c < best_c:
                        best, best_c, improved = trial, c, True
            if not improved:
                break
    if stages is not None:
        proc = (
            f"coordinate search over {names}, multiplicative stages "
            f"{[(tuple(round(x, 4) for x in f), int(n)) for f, n in stages]} (factors, max sweeps; a stage "
            f"ends early when a sweep improves nothing), from {dict(x0)}"
        )
        if description:
            proc += f"; cost: {description}"
        return TuningResult(best, best_c, J.log, proc, time.perf_counter() - t0)
    proc = (
        f"coordinate search over {names}, steps {dict(fac)} "
        f"({'additive for ' + str(list(additive)) if additive else 'multiplicative'}), "
        f"<= {sweeps} sweeps"
        + (f", then factors {tuple(refine)} for <= {refine_sweeps} sweeps" if refine else "")
        + f", from {dict(x0)}"
    )
    if description:
        proc += f"; cost: {description}"
    return TuningResult(best, best_c, J.log, proc, time.perf_counter() - t0)


def grid_search(
    cost: Callable[[dict[str, float]], float],
    grid: Mapping[str, Sequence[float]],
    *,
    description: str = "",
) -> TuningResult:
    """Exhaustive search over the Cartesian product of ``grid`` (first best wins ties)."""
    if not grid or any(len(v) == 0 for v in grid.values()):
        raise ConfigError("grid_search: every gain needs at least one grid value")
    names = list(grid)
    t0 = time.perf_counter()
    J = _Memo(cost, names)
    best: dict[str, float] | None = None
    best_c = math.inf
    for combo in itertools.product(*(grid[k] for k in names)):
        g = {k: float(v) for k, v in zip(names, combo)}
        c = J(g)
        if best is None or c < best_c:
            best, best_c = g, c
    proc = f"grid search over {dict((k, list(v)) for k, v in grid.items())}"
    if description:
        proc += f"; cost: {description}"
    return TuningResult(best or {}, best_c, J.log, proc, time.perf_counter() - t0)


def grid_then_coordinate(
    cost: Callable[[dict[str, float]], float],
    grid: Mapping[str, Sequence[float]],
    x0: Mapping[str, float],
    *,
    stages: Sequence[tuple[Sequence[float], int]],
    description: str = "",
) -> TuningResult:
    """Grid over some gains (others at ``x0``), then :func:`coordinate_search` over all.

    Parameters
    ----------
    grid : mapping
        ``{name: values}`` for a subset of the gains in ``x0``.
    x0 : mapping
        Every gain with its initial value (grid gains' values are ignored).
    stages : sequence of (factors, sweeps)
        Coordinate-search schedule after the grid.
    """
    unknown = [k for k in grid if k not in x0]
    if unknown:
        raise ConfigError(f"grid_then_coordinate: grid gains {unknown} are not in x0 {list(x0)}")
    t0 = time.perf_counter()
    names = list(x0)
    J = _Memo(cost, names)
    fixed = {k: float(v) for k, v in x0.items() if k not in grid}
    g = grid_search(lambda gg: J({k: {**fixed, **gg}[k] for k in names}), grid)
    start = {k: {**fixed, **g.gains}[k] for k in names}
    r = coordinate_search(J, start, stages=stages)
    proc = (
        f"grid over {dict((k, list(v)) for k, v in grid.items())} with the other gains at "
        f"{fixed}; then {r.procedure}"
    )
    if description:
        proc += f"; cost: {description}"
    best = min(J.log, key=lambda e: e["cost"])
    return TuningResult(dict(best["gains"]), best["cost"], J.log, proc, time.perf_counter() - t0)
