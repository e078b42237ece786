r"""Fault injection for the closed loop: a declarative schedule and a plant wrapper.

A :class:`Fault` says *what* fails (its ``kind``), *when* (``start_s <= t < end_s``),
*where* (``channel``: a measurement index for sensor faults, a leg index for valve and
leg faults) and *how much* (``magnitude``, in the unit of the kind). A
:class:`FaultyPlant` wraps any :class:`optctl.sim.loop.Plant` and applies the
schedule:

===================  =====================================  ===========================
kind                 physical meaning                       ``magnitude``
===================  =====================================  ===========================
``sensor_dropout``   the transducer's samples stop; the     unused (leave ``nan``)
                     acquisition holds the last reading
``sensor_stuck``     the transducer reads a constant        the reading, channel unit
                     (frozen electronics, a rail)
``sensor_noise``     extra white noise on the reading       std, channel unit
                     (EMI, a failing cable screen)
``sensor_nan``       broken wire / invalid sample: NaN      unused (leave ``nan``)
``valve_stuck``      the servo-valve spool seizes at a      opening in [-1, 1]
                     fraction of its stroke (silt lock      (+ extends)
                     after a torque-motor hard-over)
``supply_loss``      the power unit's supply pressure       remaining fraction in
                     drops (pump / accumulator loss)        (0, 1], e.g. 0.5
``leg_bypass``       a leg loses force: a cross-port leak   leak coefficient
                     (piston-seal blow-by, open bypass)     [m^3/(s Pa)], >= 0
===================  =====================================  ===========================

Sensor faults act in :meth:`FaultyPlant.measure` after the plant's own sensor model
(noise, quantisation, low-pass), i.e. on what the controller receives; they work on
any plant. Valve, supply and leg faults act on the physics in
:meth:`FaultyPlant.advance` through the plant-fault input of
:func:`optctl.sim.hydraulic_platform.build_plant_functions` (supply pressure scale on
every metering land, frozen spool dynamics, extra cross-port leakage): they need a
:class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant`. A seized spool is
placed at ``magnitude`` at the fault onset with zero spool velocity, and its
dynamics stay frozen until ``end_s``; the healthy fault vector reproduces the
healthy plant bit for bit.

Nothing is hidden: the time is part of the state. The wrapper's plant state is
``[x_plant, k]`` (``k`` = the sample index, so ``t = k dt_s`` exactly) and its sensor
state ``[s_plant, y_last, have_last]`` (the last reported measurement, for the hold).
The extra sensor noise of ``sensor_noise`` is drawn from a generator seeded by
``(fault.seed, k, fault index)``, so it does not shift the plant's own noise stream:
before the onset a faulty run is identical to the healthy one.
:meth:`FaultyPlant.truth` logs ``fault_active`` (one 0/1 flag per fault) next to
the plant's true signals. The wrapper has no fused compiled loop, so
:func:`optctl.sim.simulate` runs it in the Python loop (same results, slower).

``docs/faults.md`` lists the expected closed-loop outcome of each fault;
``tests/test_faults.py`` asserts them on the 6-leg platform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from optctl.exceptions import ConfigError
from optctl.sim.loop import Plant

__all__ = ["FAULT_KINDS", "SENSOR_FAULTS", "PLANT_FAULTS", "Fault", "FaultyPlant"]

SENSOR_FAULTS = ("sensor_dropout", "sensor_stuck", "sensor_noise", "sensor_nan")
PLANT_FAULTS = ("valve_stuck", "supply_loss", "leg_bypass")
FAULT_KINDS = SENSOR_FAULTS + PLANT_FAULTS
_NO_MAGNITUDE = ("sensor_dropout", "sensor_nan")
_EPS_S = 1e-9  # time comparison tolerance [s]


@dataclass(frozen=True)
class Fault:
    """One scheduled fault; see the module table for ``kind`` and ``magnitude``.

    Attributes
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    start_s, end_s : float
        Active for ``start_s <= t < end_s`` [s]; ``end_s = inf`` = permanent.
    channel : int
        Measurement index (sensor faults) or leg index, 0-based (``valve_stuck``,
        ``leg_bypass``); ignored by ``supply_loss``.
    magnitude : float
        Size of the fault, in the unit of its kind.
    seed : int
        Seed of the extra noise (``sensor_noise`` only).
    """

    kind: str
    start_s: float
    end_s: float = math.inf
    channel: int = 0
    magnitude: float = math.nan
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"fault kind {self.kind!r} is unknown; use one of {', '.join(FAULT_KINDS)}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ConfigError(f"fault {self.kind}: start_s must be finite and >= 0, got {self.start_s}")
        if not self.end_s > self.start_s:
            raise ConfigError(f"fault {self.kind}: end_s ({self.end_s}) must be > start_s ({self.start_s})")
        if int(self.channel) != self.channel or self.channel < 0:
            raise ConfigError(f"fault {self.kind}: channel must be an integer >= 0, got {self.channel}")
        m = self.magnitude
        if self.kind in _NO_MAGNITUDE:
            if not math.isnan(m):
                raise ConfigError(f"fault {self.kind} takes no magnitude; leave it unset (nan), got {m}")
            return
        if not math.isfinite(m):
            raise ConfigError(f"fault {self.kind}: magnitude must be finite, got {m}")
        if self.kind == "sensor_noise" and m < 0:
            raise ConfigError(f"fault sensor_noise: magnitude is a standard deviation, must be >= 0, got {m}")
        if self.kind == "valve_stuck" and abs(m) > 1:
            raise ConfigError(f"fault valve_stuck: magnitude is a spool opening in [-1, 1], got {m}")
        if self.kind == "supply_loss" and not 0 < m <= 1:
            raise ConfigError(f"fault supply_loss: magnitude is the remaining supply fraction in (0, 1], got {m}")
        if self.kind == "leg_bypass" and m < 0:
            raise ConfigError(f"fault leg_bypass: magnitude is a leak coefficient [m^3/(s Pa)], must be >= 0, got {m}")

    def active(self, t_s: float) -> bool:
        """Whether the fault acts at time ``t_s``."""
        return self.start_s - _EPS_S <= t_s < self.end_s - _EPS_S


class FaultyPlant(Plant):
    """``plant`` with the fault schedule ``faults`` applied (a :class:`Plant` itself).

    Parameters
    ----------
    plant : Plant
        The healthy plant (any ``optctl.sim`` plant for sensor faults; a
        :class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant` whose
        ``advance`` is not overridden for valve, supply and leg faults).
    faults : sequence of Fault

    Raises
    ------
    ConfigError
        A channel or leg out of range, or a plant fault on a plant without
        plant-fault inputs.
    """

    def __init__(self, plant: Plant, faults: Sequence[Fault]) -> None:
        self.plant = plant
        self.faults = tuple(faults)
        for f in self.faults:
            if not isinstance(f, Fault):
                raise ConfigError(f"faults must be Fault objects, got {type(f).__name__}")
        self.dt_s = plant.dt_s
        self.nu = plant.nu
        self.nw = plant.nw
        ny = getattr(plant, "ny", None)
        self._step_fault = None
        for f in self.faults:
            if f.kind in SENSOR_FAULTS and ny is not None and f.channel >= ny:
                raise ConfigError(f"fault {f.kind}: channel {f.channel} is out of range, the plant measures {ny} values")
        if any(f.kind in PLANT_FAULTS for f in self.faults):
            self._setup_plant_faults()

    # -- plant faults (physics) ------------------------------------------------------
    def _setup_plant_faults(self) -> None:
        from optctl.codegen.build import compile_function
        from optctl.sim.hydraulic_platform import HydraulicPlatformPlant, build_plant_functions

        p = self.plant
        if not isinstance(p, HydraulicPlatformPlant) or type(p).advance is not HydraulicPlatformPlant.advance:
            raise ConfigError(
                f"valve, supply and leg faults need a HydraulicPlatformPlant with its own advance(); "
                f"{type(p).__name__} has no plant-fault inputs (use sensor faults only)"
            )
        for f in self.faults:
            if f.kind in ("valve_stuck", "leg_bypass") and f.channel >= p.n:
                raise ConfigError(f"fault {f.kind}: leg {f.channel} is out of range, the plant has {p.n} legs (0-based)")
        self.n_legs = p.n
        step_f, _ = build_plant_functions(p.true_platform, p.cylinders, p.u_bias, p.dt_s, p.n_sub,
                                          name="hpp_fault", fault_inputs=True,
                                          imperfections=getattr(p, "imperfections", None))
        self._step_fault = compile_function(step_f)

    def fault_vector(self, t_s: float) -> np.ndarray:
        """Plant-fault input ``[supply_scale, spool_free (n), bypass_Ct (n)]`` at ``t_s``."""
        n = self.n_legs
        f = np.concatenate([[1.0], np.ones(n), np.zeros(n)])
        for fl in self.faults:
            if not fl.active(t_s):
                continue
            if fl.kind == "supply_loss":
                f[0] = min(f[0], fl.magnitude)
            elif fl.kind == "valve_stuck":
                f[1 + fl.channel] = 0.0
            elif fl.kind == "leg_bypass":
                f[1 + n + fl.channel] += fl.magnitude
        return f

    # -- state layout ----------------------------------------------------------------
    def _split(self, x: np.ndarray) -> tuple[np.ndarray, int]:
        # keep the same inner array object for the same outer one: the inner plant
        # caches its output map on the identity of the state it is given
        memo = getattr(self, "_memo", None)
        if memo is not None and memo[0] is x:
            return memo[1], memo[2]
        xi, k = np.asarray(x[:-1]), int(round(float(x[-1])))
        self._memo = (x, xi, k)
        return xi, k

    def _join(self, xi: np.ndarray, k: int) -> np.ndarray:
        x = np.concatenate([xi, [float(k)]])
        self._memo = (x, xi, k)
        return x

    def time_of(self, x: np.ndarray) -> float:
        """Time [s] of wrapper state ``x``."""
        return self._split(x)[1] * self.dt_s

    def active_flags(self, t_s: float) -> np.ndarray:
        """0/1 per fault: active at ``t_s``."""
        return np.array([1.0 if f.active(t_s) else 0.0 for f in self.faults])

    # -- Plant interface -------------------------------------------------------------
    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return self._join(np.asarray(self.plant.initial_state(rng), dtype=float), 0)

    def initial_sensor_state(self, x0: np.ndarray) -> np.ndarray:
        xi, _ = self._split(x0)
        s = np.asarray(self.plant.initial_sensor_state(xi), dtype=float)
        ny = getattr(self.plant, "ny", None)
        if ny is None:
            ny = len(self.plant.measure(xi, s, np.random.default_rng(0))[0])
        self._ns = s.size
        return np.concatenate([s, np.zeros(ny), [0.0]])

    def measure(self, x, s, rng):
        xi, k = self._split(x)
        ns = self._ns
        y, s_in = self.plant.measure(xi, s[:ns], rng)
        y = np.array(y, dtype=float)
        ny = y.size
        y_last, have = s[ns : ns + ny], s[-1] != 0
        t = k * self.dt_s
        for j, f in enumerate(self.faults):
            if f.kind not in SENSOR_FAULTS or not f.active(t):
                continue
            c = f.channel
            if f.kind == "sensor_dropout":
                if have:
                    y[c] = y_last[c]
            elif f.kind == "sensor_stuck":
                y[c] = f.magnitude
            elif f.kind == "sensor_noise":
                y[c] += f.magnitude * np.random.default_rng([f.seed, k, j]).standard_normal()
            elif f.kind == "sensor_nan":
                y[c] = math.nan
        return y, np.concatenate([np.asarray(s_in, dtype=float), y, [1.0]])

    def advance(self, x, u, w):
        xi, k = self._split(x)
        t = k * self.dt_s
        if self._step_fault is None or not any(f.kind in PLANT_FAULTS and f.active(t) for f in self.faults):
            return self._join(np.asarray(self.plant.advance(xi, u, w), dtype=float), k + 1)
        p, n = self.plant, self.n_legs
        xi = xi.copy()
        for f in self.faults:
            if f.kind == "valve_stuck" and f.active(t) and not f.active(t - self.dt_s):
                xi[13 + 2 * n + f.channel] = f.magnitude  # the spool seizes here ...
                xi[13 + 3 * n + f.channel] = 0.0  # ... at rest
        u = np.asarray(u, dtype=float)
        w = np.asarray(w, dtype=float)
        # the output map reads the last held command and wrench, as after advance()
        p._u_last, p._w_last = u, w
        xn = np.asarray(self._step_fault(xi, u, w, self.fault_vector(t)), dtype=float).reshape(-1)
        return self._join(xn, k + 1)

    def truth(self, x):
        xi, k = self._split(x)
        d = dict(self.plant.truth(xi))
        d["fault_active"] = self.active_flags(k * self.dt_s)
        return d

    def check(self, x):
        xi, _ = self._split(x)
        return self.plant.check(xi)

    def __getattr__(self, name):
        # layout helpers of the wrapped plant (design, n, y_names, ...); never the
        # fused-loop hooks, which would bypass the faults
        if name in ("fused_period", "truth_from_vector", "check_vector") or name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.__dict__["plant"], name)
