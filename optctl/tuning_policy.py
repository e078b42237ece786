r"""One tuning policy for every experiment: robust, roughness-bounded, library search.

Issue #15 section 3. Every tuned controller of every experiment is tuned by
:func:`tune` under the same rules:

1. **Cost** — the experiment's own tracking metric (``rmse_joint_mm``,
   ``max_task_mm``, ...) on the *nominal* plant, on a tuning noise seed
   ``seed + TUNING_SEED_OFFSET`` (never the reported seed).
2. **Robustness constraint** — the candidate must stay stable with bounded error on
   every plant of an :class:`UncertaintySet`, stated once here with the reason for
   each variant: :data:`HYDRAULIC_SET` (payload +50 %, bulk modulus x 0.6, valve flow
   gain +15 % and -15 %, loop gain x 2) for the hydraulic platforms and
   :data:`PLANAR_SET` (inertia, friction, torque constant, loop gain x 2) for the
   planar 3-RRR. "Bounded" is ``error <= error_bound`` (the experiment states the
   bound, in the unit of its error signal) and "stable" is: the run did not leave
   the plant's envelope (:meth:`optctl.sim.loop.Plant.check`) and every value is
   finite. A candidate violating it is infeasible, however good its nominal cost.
3. **Roughness budget** — the valve command's content above :data:`ROUGHNESS_FC_HZ`
   (:func:`roughness`, normalised to full scale) must not exceed
   :data:`ROUGHNESS_BUDGET`, one number for every controller, from hardware practice
   (see :func:`roughness`), judged on the nominal run.
4. **Search** — a maintained library (``scipy``) in normalised log-gain coordinates,
   infeasible candidates ordered after every feasible one (by their violation, so
   the search is led back). The default (``method="auto"`` = ``"qmc-nm"``: a
   scrambled Sobol design from :mod:`scipy.stats.qmc`, evaluated as one batch, then
   bounded Nelder–Mead from its best point, :func:`scipy.optimize.minimize`) was
   chosen by a measurement against the hand-written
   :func:`optctl.tuning.grid_then_coordinate` on the PID of ``pid-sine`` under this
   policy (``docs/tuning.md``): at 55 candidates 0.550 mm vs 0.721 mm RMS, and
   0.175 vs 0.194 mm for ``pid-ff`` at the procedure's budget (the hand-written search
   is ahead below ~25-30 candidates). Plain Nelder–Mead and differential evolution
   are available too.
5. **Range extension** — an optimum within ``edge_tol`` (normalised) of a range edge
   that is not a hard limit moves that edge by ``extend_factor`` and the search runs
   again from the optimum (at most ``max_extensions`` times); every extension is logged.

How the variants are realised (plant-construction options, never controller hacks):
the controller is always built from the *nominal* design; only the simulated plant
changes. Hydraulic: :meth:`PlantVariant.hydraulic_plant` builds the plant from the
rig with its sections overridden (:meth:`optctl.rig.Rig.with_`: ``body m_payload_kg``,
``fluid beta_e_Pa``, ``valve Q_rated_m3_s``), the payload through ``payload_kg`` when
the experiment gives one. Loop gain x 2: :class:`CommandGainPlant`, a gain block on
the command *between* the controller and the plant's valve — the valve then
saturates ``2 u`` at its own ``u_max`` exactly as it saturates any command, so the
margin run is honest for any law (a gain margin of 2 on whatever loop the law closes,
with the real actuator limit). Planar: :meth:`PlantVariant.planar_plant` scales the
plant's ``[plant_mismatch]`` factors (inertia and mass, friction), and a torque
constant ``k`` as a command gain ``k`` on a drive whose torque limit is ``k
tau_max`` — the torque is then ``k sat(u)``, the current limit unchanged.

Parallel evaluation: every simulation is an independent job ``(evaluate, gains,
variant, seed)`` run by :func:`run_job`; :func:`tune` hands batches of jobs to
``map_fn(run_job, jobs)``. Without ``map_fn``, :func:`tune` (and :func:`assess`) use
the map of the innermost :func:`parallel` block (a :mod:`contextvars` variable; the
builtin :func:`map` outside any block), so a caller routes an experiment's tuning to
other processes without changing the experiment: ``with tp.parallel(m):
exp.tune(...)``. A Dask client's ``lambda f, jobs: client.gather(client.map(f,
list(jobs)))`` runs the jobs on a cluster; ``evaluate`` must then be picklable (a
module-level function or a :func:`functools.partial` of one). For ``evaluate``
closures over compiled objects (what the experiments write), the campaign engine
(:mod:`optctl.campaign.policy`) sends plain data instead: each worker rebuilds the
closure by running the experiment's ``tune`` under :func:`capture_evaluate`, where
:func:`tune` raises :class:`EvaluateCaptured` with its ``evaluate`` instead of
searching. Variants are only simulated for candidates whose
nominal cost beats the best robust candidate so far (they cannot be chosen
otherwise): the nominal runs of a batch go out as one map, then the variant runs
of the promising candidates as a second one.

Worked example (a joint PID on the 6-DOF platform; the evaluation is what an
experiment already does, with the variant deciding the plant)::

    from functools import partial
    import numpy as np
    from optctl.rig import Rig
    from optctl.laws.pid import joint_pid_law, pid_params
    from optctl.sim import simulate
    from optctl.sim.metrics import rms, peak
    from optctl import tuning_policy as tp

    def evaluate(gains, variant, seed, *, rig_name="zju6dof", duration_s=3.0):
        rig = Rig.builtin(rig_name)
        plant = variant.cached_hydraulic_plant(rig, mismatch=True, mismatch_seed=0)
        law = joint_pid_law(6, rig.dt_s).compiled()
        ref = rig.heave(duration_s, amplitude_m=0.05).joint
        tr = simulate(plant, law, ref, seed=seed,
                      params=pid_params(6, gains["Kp"], gains["Ki"], gains["Kd"]))
        e = tr.ref[:, :6] - tr.truth["q"]
        return tp.summarise(tr, metric=1e3 * rms(e), error=1e3 * peak(e), u_full_scale=1.0)

    res = tp.tune(partial(evaluate), {"Kp": (5, 400), "Ki": (1, 3000), "Kd": (1e-3, 1)},
                  initial={"Kp": 20, "Ki": 10, "Kd": 0.05}, uncertainty=tp.HYDRAULIC_SET,
                  budget=60, seed=0, error_bound=20.0)   # 20 mm: 40 % of the amplitude
    res.gains, res.cost, res.robust_ok, res.variants["bulk_modulus_x0.6"]
    settings["tuning"]["pid"] = res.to_dict()             # policy, log, extensions
    metrics["pid"].update(res.metrics())                  # robust_ok, roughness, ...

Report the paper's gains beside the tuned ones with :func:`assess` (same
uncertainty set, same budget, any seed).
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from optctl.exceptions import ConfigError
from optctl.tuning import TuningResult as _BaseTuningResult

__all__ = [
    "PlantVariant",
    "UncertaintySet",
    "HYDRAULIC_SET",
    "PLANAR_SET",
    "NOMINAL",
    "CommandGainPlant",
    "ROUGHNESS_FC_HZ",
    "ROUGHNESS_BUDGET",
    "TUNING_SEED_OFFSET",
    "roughness",
    "summarise",
    "GainRange",
    "PolicyObjective",
    "TuningResult",
    "Assessment",
    "run_job",
    "parallel",
    "active_map",
    "capture_evaluate",
    "current_tune",
    "EvaluateCaptured",
    "assess",
    "tune",
    "METHODS",
    "DEFAULT_METHOD",
]

#: The tuning runs use noise seed ``seed + TUNING_SEED_OFFSET`` (never the reported seed).
TUNING_SEED_OFFSET = 1000

#: [Hz] Roughness is the command content above this frequency (see :func:`roughness`).
ROUGHNESS_FC_HZ = 100.0

#: [-] Budget of :func:`roughness`: RMS of the command above ``ROUGHNESS_FC_HZ``, as a
#: fraction of the command's full scale (see :func:`roughness` for where it comes from).
ROUGHNESS_BUDGET = 0.02

_PENALTY = 1.0e12  # search value of an infeasible candidate: _PENALTY + violation (> any feasible cost)


# -- the uncertainty set --------------------------------------------------------------------


@dataclass(frozen=True)
class PlantVariant:
    """One plant of an uncertainty set: relative changes of the *nominal* plant.

    Every factor is 1 for the nominal plant. The controller never sees a variant (it
    keeps the nominal design); only the simulated plant is built differently
    (module docstring).

    Attributes
    ----------
    name : str
        Identifier (a key of :attr:`TuningResult.variants`).
    reason : str
        Why the variant is in the set (reported with the policy).
    payload_scale, bulk_modulus_scale, flow_gain_scale : float
        Hydraulic platform: payload mass, effective bulk modulus, valve flow gain
        (rated flow) factors [-].
    inertia_scale, friction_scale, torque_constant_scale : float
        Planar 3-RRR: link masses and inertias, Coulomb and viscous friction, drive
        torque constant factors [-].
    loop_gain : float
        Gain block on the command before the plant's actuator (:class:`CommandGainPlant`).
    """

    name: str
    reason: str = ""
    payload_scale: float = 1.0
    bulk_modulus_scale: float = 1.0
    flow_gain_scale: float = 1.0
    inertia_scale: float = 1.0
    friction_scale: float = 1.0
    torque_constant_scale: float = 1.0
    loop_gain: float = 1.0

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if k in ("name", "reason"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"plant variant {self.name!r}: {k} must be a finite number > 0, got {v!r}")

    @property
    def is_nominal(self) -> bool:
        """Whether every factor is 1."""
        return all(v == 1.0 for k, v in asdict(self).items() if k not in ("name", "reason"))

    def factors(self) -> dict[str, float]:
        """The factors that differ from 1."""
        return {k: float(v) for k, v in asdict(self).items() if k not in ("name", "reason") and v != 1.0}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: name, reason and the factors that differ from 1."""
        return {"name": self.name, "reason": self.reason, "factors": self.factors()}

    def with_loop_gain(self, plant):
        """``plant`` behind this variant's loop-gain block (:class:`CommandGainPlant`;
        ``plant`` itself for a loop gain of 1). For plants built by an experiment's own
        code (any :class:`~optctl.sim.loop.Plant`)."""
        return plant if self.loop_gain == 1.0 else CommandGainPlant(plant, self.loop_gain)

    def hydraulic_plant(self, rig, *, plant_cls=None, **plant_kw):
        """The hydraulic platform plant of this variant.

        Parameters
        ----------
        rig : optctl.rig.Rig
            The nominal rig (the controllers keep its design model).
        plant_cls : type, optional
            Plant class built as ``plant_cls(rig_variant.platform(), dt_s=rig.dt_s,
            **plant_kw)``; default :class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant`
            (the contact plants take the same arguments after their environment).
        **plant_kw
            The nominal plant's keywords (``mismatch``, ``mismatch_seed``,
            ``payload_kg``, ...). A given ``payload_kg`` is scaled by
            ``payload_scale``; otherwise the rig's ``[body] m_payload_kg`` is.

        Raises
        ------
        ConfigError
            The variant sets planar factors (inertia, friction, torque constant).
        """
        if self.inertia_scale != 1.0 or self.friction_scale != 1.0 or self.torque_constant_scale != 1.0:
            raise ConfigError(f"plant variant {self.name!r} changes planar parameters "
                              f"({self.factors()}); use planar_plant() or a hydraulic variant")
        if plant_cls is None:
            from optctl.sim.hydraulic_platform import HydraulicPlatformPlant as plant_cls
        sec = rig.sections
        over: dict[str, float] = {}
        kw = dict(plant_kw)
        if self.payload_scale != 1.0:
            if kw.get("payload_kg") is not None:
                kw["payload_kg"] = float(kw["payload_kg"]) * self.payload_scale
            else:
                over["body__m_payload_kg"] = float(sec["body"]["m_payload_kg"]) * self.payload_scale
        if self.bulk_modulus_scale != 1.0:
            over["fluid__beta_e_Pa"] = float(sec["fluid"]["beta_e_Pa"]) * self.bulk_modulus_scale
        if self.flow_gain_scale != 1.0:
            over["valve__Q_rated_m3_s"] = float(sec["valve"]["Q_rated_m3_s"]) * self.flow_gain_scale
        r = rig.with_(**over) if over else rig
        kw.setdefault("dt_s", rig.dt_s)
        return self.with_loop_gain(plant_cls(r.platform(), **kw))

    def cached_hydraulic_plant(self, rig, *, plant_cls=None, **plant_kw):
        """:meth:`hydraulic_plant`, built once per process for the same content.

        Keyed by the plant class, the rig's content hash, the variant and the plant
        keywords (plain data only: numbers, strings, sequences, arrays, dataclasses
        such as :class:`~optctl.sim.hydraulic_platform.MismatchSpec`); keywords that are
        not plain data (a callable, an object) are never cached: the plant is built.
        For ``evaluate`` functions run as independent jobs: a worker builds (and
        loads the compiled code of) each variant once, not once per candidate.
        """
        key = _plant_key("hydraulic", plant_cls, rig.content_hash, self, plant_kw)
        if key is None:
            return self.hydraulic_plant(rig, plant_cls=plant_cls, **plant_kw)
        plant = _PLANTS.pop(key, None)
        if plant is None:
            plant = self.hydraulic_plant(rig, plant_cls=plant_cls, **plant_kw)
        _PLANTS[key] = plant  # most recently used last
        while len(_PLANTS) > _PLANTS_SIZE:
            del _PLANTS[next(iter(_PLANTS))]
        return plant

    def planar_plant(self, params, q_e0, **plant_kw):
        """The planar 3-RRR plant (:class:`~optctl.sim.planar_plant.PlanarPlant`) of this variant.

        ``params`` are the nominal :class:`~optctl.models.planar3rrr.Planar3RRRParams`
        (the controllers keep them); the plant's ``[plant_mismatch]`` factors are
        scaled (``inertia_scale``: masses and inertias incl. the rotor;
        ``friction_scale``: Coulomb and viscous), a torque constant ``k`` is a command
        gain ``k`` on a drive limited at ``k tau_max`` (torque ``k sat(u)``).

        Raises
        ------
        ConfigError
            The variant sets hydraulic factors, or ``mismatch=False`` is asked for
            with an inertia/friction change (the factors live in ``[plant_mismatch]``).
        """
        from optctl.sim.planar_plant import PlanarPlant

        if self.payload_scale != 1.0 or self.bulk_modulus_scale != 1.0 or self.flow_gain_scale != 1.0:
            raise ConfigError(f"plant variant {self.name!r} changes hydraulic parameters "
                              f"({self.factors()}); use hydraulic_plant() or a planar variant")
        p = params
        if self.inertia_scale != 1.0 or self.friction_scale != 1.0:
            if plant_kw.get("mismatch", True) is False:
                raise ConfigError(f"plant variant {self.name!r}: inertia/friction variants scale "
                                  "[plant_mismatch]; build the plant with mismatch=True")
            m = dict(p.mismatch)
            for k in ("mass_factor", "inertia_factor", "rotor_factor"):
                m[k] = float(m[k]) * self.inertia_scale
            for k in ("f_c_factor", "f_v_factor"):
                m[k] = float(m[k]) * self.friction_scale
            p = replace(p, mismatch=m)
        k = self.torque_constant_scale
        if k != 1.0:
            p = replace(p, tau_max_Nm=p.tau_max_Nm * k)
        plant = PlanarPlant(p, q_e0, **plant_kw)
        gain = self.loop_gain * k
        return plant if gain == 1.0 else CommandGainPlant(plant, gain)


_PLANTS: dict[str, Any] = {}
_PLANTS_SIZE = 16  # plants kept per process (least recently used dropped)


def _plain(v: Any) -> Any:
    """Canonical plain data of ``v`` (for content keys), or raise TypeError."""
    import dataclasses

    if v is None or isinstance(v, (bool, str, int)):
        return v
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in sorted(v.items(), key=lambda kv: str(kv[0]))}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {"__type__": f"{type(v).__module__}.{type(v).__qualname__}",
                **{f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}}
    raise TypeError(type(v).__name__)


def _plant_key(kind: str, cls: Any, content: str, variant: "PlantVariant", kw: Mapping[str, Any]) -> str | None:
    import hashlib
    import json

    try:
        data = {"kind": kind, "cls": None if cls is None else f"{cls.__module__}.{cls.__qualname__}",
                "content": content, "variant": _plain(variant), "kw": _plain(dict(kw))}
    except TypeError:
        return None
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


NOMINAL = PlantVariant("nominal", "the plant the cost is measured on")


@dataclass(frozen=True)
class UncertaintySet:
    """Named plant variants (the first is the nominal plant), stated once with reasons."""

    name: str
    variants: tuple[PlantVariant, ...]

    def __post_init__(self) -> None:
        if not self.variants or not self.variants[0].is_nominal:
            raise ConfigError(f"uncertainty set {self.name!r}: the first variant must be the nominal plant")
        names = [v.name for v in self.variants]
        if len(set(names)) != len(names):
            raise ConfigError(f"uncertainty set {self.name!r}: variant names repeat: {names}")

    @property
    def nominal(self) -> PlantVariant:
        return self.variants[0]

    @property
    def others(self) -> tuple[PlantVariant, ...]:
        """The variants a candidate must survive besides the nominal plant."""
        return self.variants[1:]

    def __getitem__(self, name: str) -> PlantVariant:
        for v in self.variants:
            if v.name == name:
                return v
        raise ConfigError(f"uncertainty set {self.name!r} has no variant {name!r}; "
                          f"variants: {[v.name for v in self.variants]}")

    def subset(self, names: Sequence[str], name: str | None = None) -> "UncertaintySet":
        """The nominal plant and the named variants (e.g. for a cheap test)."""
        return UncertaintySet(name or f"{self.name}[{','.join(names)}]",
                              (self.nominal, *(self[n] for n in names if n != self.nominal.name)))

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "variants": [v.to_dict() for v in self.variants]}


#: The hydraulic platforms' uncertainty set (issue #15 section 3).
HYDRAULIC_SET = UncertaintySet("hydraulic", (
    NOMINAL,
    PlantVariant("payload_+50%", "a payload half again as heavy as the file's (fixtures, specimens, "
                 "what users load): lower load resonance, larger gravity and inertial force",
                 payload_scale=1.5),
    PlantVariant("bulk_modulus_x0.6", "entrained air and soft hoses: the effective bulk modulus of a "
                 "real circuit is often well below the oil's; lower hydraulic stiffness and resonance",
                 bulk_modulus_scale=0.6),
    PlantVariant("flow_gain_+15%", "valve flow gain tolerance, supply pressure and temperature: "
                 "a valve flowing more than rated raises the loop gain", flow_gain_scale=1.15),
    PlantVariant("flow_gain_-15%", "worn or cold valve, low supply: less flow per command, slower "
                 "legs and larger errors", flow_gain_scale=0.85),
    PlantVariant("loop_gain_x2", "gain margin of 2 on whatever loop the law closes: a x2 block "
                 "between the command and the valve, which saturates it at its own limit", loop_gain=2.0),
))

#: The planar 3-RRR's uncertainty set (seeds 003, 004; issue #18).
PLANAR_SET = UncertaintySet("planar", (
    NOMINAL,
    PlantVariant("inertia_+30%", "tooling or payload at the end effector and modelling error: link "
                 "masses and inertias (and rotor) 30 % above the plant's", inertia_scale=1.3),
    PlantVariant("friction_x1.5", "cold or worn harmonic drives: Coulomb and viscous friction half "
                 "again as large", friction_scale=1.5),
    PlantVariant("torque_constant_+15%", "motor torque constant tolerance and drive calibration: more "
                 "torque per command", torque_constant_scale=1.15),
    PlantVariant("torque_constant_-15%", "hot magnets and drive calibration: less torque per command "
                 "(and a lower torque limit)", torque_constant_scale=0.85),
    PlantVariant("loop_gain_x2", "gain margin of 2: a x2 block between the command and the drive, "
                 "which saturates it at its own torque limit", loop_gain=2.0),
))


class CommandGainPlant:
    """A plant whose actuator receives ``gain x`` the controller's command.

    The block sits between the controller and the plant: the plant's own actuator
    (the servo valve's ``u_max`` saturation, the drive's torque limit) then limits
    ``gain u`` exactly as it limits any command. Everything else is the wrapped
    plant's (delegated). With a plant that supports the fused loop
    (:mod:`optctl.sim.fused`) the wrapper does too: the period map is the plant's
    with the law's command output multiplied by ``gain`` (the logged ``u`` is then the
    command at the valve, ``gain`` times the controller's).

    Parameters
    ----------
    plant : optctl.sim.loop.Plant
    gain : float
        Command gain [-] (> 0).
    """

    def __init__(self, plant, gain: float) -> None:
        if not (isinstance(gain, (int, float)) and math.isfinite(gain) and gain > 0):
            raise ConfigError(f"CommandGainPlant: gain must be a finite number > 0, got {gain!r}")
        self.__dict__["plant"] = plant
        self.__dict__["gain"] = float(gain)

    def __getattr__(self, name: str) -> Any:
        plant = self.__dict__.get("plant")
        if plant is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(plant, name)

    def initial_state(self, rng):
        return self.plant.initial_state(rng)

    def initial_sensor_state(self, x0):
        return self.plant.initial_sensor_state(x0)

    def measure(self, x, s, rng):
        return self.plant.measure(x, s, rng)

    def truth(self, x):
        return self.plant.truth(x)

    def check(self, x):
        return self.plant.check(x)

    def advance(self, x, u, w):
        return self.plant.advance(x, self.gain * np.asarray(u, dtype=float), w)

    @property
    def fused_period(self):
        """The wrapped plant's fused period map with the law's command multiplied by
        ``gain`` (absent, as :func:`hasattr` sees it, when the wrapped plant has none)."""
        if not hasattr(self.plant, "fused_period"):
            raise AttributeError("fused_period")
        return self._fused_period

    def _fused_period(self, law, delay: int = 0):
        import casadi as ca

        f = law.function
        xs = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(4)]
        u, xn, st, dg = f(*xs)
        g = ca.Function(f"{f.name()}_x{self.gain:g}".replace(".", "p"), xs, [self.gain * u, xn, st, dg],
                        [f.name_in(i) for i in range(4)], [f.name_out(i) for i in range(4)])

        return self.plant.fused_period(_GainedLaw(law, g), delay)


class _GainedLaw:
    """``law`` with its step function replaced by the gained one (everything else delegated)."""

    def __init__(self, law, function) -> None:
        self.__dict__["_law"] = law
        self.__dict__["function"] = function

    def __getattr__(self, name: str) -> Any:
        law = self.__dict__.get("_law")
        if law is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(law, name)


def _register_plant() -> None:
    from optctl.sim.loop import Plant

    Plant.register(CommandGainPlant)  # a Plant by behaviour (every method delegated)


_register_plant()


# -- roughness ------------------------------------------------------------------------------


def roughness(u, dt_s: float, *, f_c_Hz: float = ROUGHNESS_FC_HZ, u_full_scale: float = 1.0) -> float:
    r"""Valve-command roughness: RMS of the command's content above ``f_c_Hz`` / full scale.

    .. math::

        \rho = \frac{1}{u_{fs}} \sqrt{\frac{1}{m}\sum_{j=1}^{m}
               \overline{\big(\mathcal{H}_{f > f_c}\,u_j\big)^2}}

    over the ``m`` command channels, where :math:`\mathcal{H}_{f>f_c}` keeps the DFT
    bins above ``f_c_Hz`` of each channel after the straight line through its first
    and last sample is removed (so the jump between the ends of a non-periodic
    record does not leak into the high band), and the mean square follows from
    Parseval's relation.

    Why this measure and :data:`ROUGHNESS_BUDGET` = 0.02 above :data:`ROUGHNESS_FC_HZ`
    = 100 Hz (hardware practice, the same for every controller):

    * Command content above the servo valve's bandwidth (a J661-class two-stage
      valve is -90 deg at ~100 Hz; ``[valve] omega_v_rad_s = 628``) moves the spool
      hardly at all, so it is not control effort: it is torque-motor current that
      heats the coils, drives the flapper/nozzle or pilot stage and the spool lands
      back and forth (wear, erosion of the metering edges, silting at the null) and
      is heard as valve noise. Reference motions of these rigs are below ~5 Hz and
      their position loops below ~20 Hz, so a well-behaved law has almost nothing
      there; what it has is sensor noise amplified by its gains.
    * The largest such content deliberately applied to servo valves in practice is a
      *dither*, used (when at all) at a few per cent of rated current above the valve
      bandwidth; amplifier manuals warn that larger dither makes the hydraulics pulse
      audibly. 2 % RMS of full scale (about 2.8 % amplitude for a sinusoid) is the
      upper end of that practice, so a law needing more is not one a lab would run.
      This is a representative engineering value, not a datasheet figure; it is one
      constant for every controller and experiment, never derived from a
      controller's own level.

    The same definition applies to a torque command of an electric drive (planar
    3-RRR: full scale ``tau_max``), whose current loop bandwidth is of the same order.

    Parameters
    ----------
    u : array_like, shape (N,) or (N, m)
        Command samples (one row per control period).
    dt_s : float
        Sample period [s]; ``f_c_Hz`` must be below the Nyquist frequency ``1/(2 dt_s)``.
    f_c_Hz : float
        Cut-off [Hz].
    u_full_scale : float
        Full-scale command (normalised valve: 1).

    Returns
    -------
    float
        Roughness [-] (``inf`` for a non-finite command, ``0`` for fewer than 4 samples).
    """
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ConfigError(f"roughness: dt_s must be a finite number > 0, got {dt_s!r}")
    nyq = 0.5 / dt_s
    if not 0 < f_c_Hz < nyq:
        raise ConfigError(f"roughness: f_c_Hz = {f_c_Hz} must lie in (0, {nyq:g}) Hz, the Nyquist "
                          f"frequency of dt_s = {dt_s} s")
    if not u_full_scale > 0:
        raise ConfigError(f"roughness: u_full_scale must be > 0, got {u_full_scale!r}")
    x = np.asarray(u, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ConfigError(f"roughness: u must be (N,) or (N, m), got shape {x.shape}")
    N = x.shape[0]
    if N < 4:
        return 0.0
    if not np.all(np.isfinite(x)):
        return math.inf
    ramp = np.linspace(0.0, 1.0, N)[:, None]
    x = x - (x[:1] + ramp * (x[-1:] - x[:1]))
    X = np.fft.rfft(x, axis=0)
    f = np.fft.rfftfreq(N, dt_s)
    w = np.full(f.size, 2.0)
    w[0] = 1.0
    if N % 2 == 0:
        w[-1] = 1.0
    hf = f > f_c_Hz
    ms = (w[hf, None] * np.abs(X[hf]) ** 2).sum(axis=0) / N**2  # mean square per channel (Parseval)
    return float(math.sqrt(float(np.mean(ms)))) / float(u_full_scale)


def summarise(trace, *, metric: float, error: float, u_full_scale: float = 1.0,
              f_c_Hz: float = ROUGHNESS_FC_HZ, **extra: float) -> dict[str, Any]:
    """What ``evaluate`` returns, from a simulated :class:`~optctl.sim.trace.Trace`.

    Parameters
    ----------
    trace : Trace
        The run (its ``u``, ``t_s``, ``diverged`` and ``message`` are read).
    metric : float
        The experiment's tracking metric on this run (lower is better).
    error : float
        Peak error for the bounded-error test, in the unit of ``error_bound``.
    u_full_scale : float
        Full-scale command for :func:`roughness`.
    **extra
        Further numbers to keep in the log (e.g. ``sat_fraction``).
    """
    dt = float(trace.t_s[1] - trace.t_s[0]) if len(trace.t_s) > 1 else 1.0
    rho = roughness(trace.u, dt, f_c_Hz=f_c_Hz, u_full_scale=u_full_scale) if len(trace.t_s) > 4 else math.inf
    return {"metric": float(metric), "error": float(error), "diverged": bool(trace.diverged),
            "roughness": rho, "message": str(trace.message), **{k: float(v) for k, v in extra.items()}}


# -- the objective --------------------------------------------------------------------------


@dataclass(frozen=True)
class GainRange:
    """Search range of one gain.

    Attributes
    ----------
    lo, hi : float
        Current range (``lo < hi``; both > 0 when ``log``).
    log : bool
        Search ``log(gain)`` (default: gains are scale parameters).
    hard_lo, hard_hi : float or None
        Limits the range may never be extended past (physics, sign); ``None``: none
        (a log range never goes to or below 0 either way).
    """

    lo: float
    hi: float
    log: bool = True
    hard_lo: float | None = None
    hard_hi: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo < self.hi):
            raise ConfigError(f"gain range: need finite lo < hi, got ({self.lo}, {self.hi})")
        if self.log and self.lo <= 0:
            raise ConfigError(f"gain range ({self.lo}, {self.hi}): a log range needs lo > 0 (use log=False)")

    @classmethod
    def coerce(cls, name: str, v: Any) -> "GainRange":
        if isinstance(v, GainRange):
            return v
        try:
            lo, hi = (float(x) for x in v)
        except (TypeError, ValueError):
            raise ConfigError(f"search space: gain {name!r} needs (lo, hi) or a GainRange, got {v!r}") from None
        try:
            return cls(lo, hi)
        except ConfigError as e:
            raise ConfigError(f"search space: gain {name!r}: {e}") from None

    def _t(self, v: float) -> float:
        return math.log(v) if self.log else v

    def to_unit(self, v: float) -> float:
        """Normalised coordinate of ``v`` (0 at ``lo``, 1 at ``hi``)."""
        return (self._t(v) - self._t(self.lo)) / (self._t(self.hi) - self._t(self.lo))

    def from_unit(self, z: float) -> float:
        z = min(1.0, max(0.0, float(z)))
        t = self._t(self.lo) + z * (self._t(self.hi) - self._t(self.lo))
        return math.exp(t) if self.log else t

    def extended(self, side: str, factor: float) -> "GainRange | None":
        """The range with edge ``side`` ('lo'/'hi') moved out by ``factor`` (log: times;
        linear: by ``factor - 1`` widths); ``None`` if a hard limit forbids it."""
        if self.log:
            lo, hi = (self.lo / factor, self.hi) if side == "lo" else (self.lo, self.hi * factor)
        else:
            d = (factor - 1.0) * (self.hi - self.lo)
            lo, hi = (self.lo - d, self.hi) if side == "lo" else (self.lo, self.hi + d)
        if side == "lo" and self.hard_lo is not None:
            if self.lo <= self.hard_lo:
                return None
            lo = max(lo, self.hard_lo)
        if side == "hi" and self.hard_hi is not None:
            if self.hi >= self.hard_hi:
                return None
            hi = min(hi, self.hard_hi)
        return replace(self, lo=lo, hi=hi)

    def to_dict(self) -> dict[str, Any]:
        return {"lo": self.lo, "hi": self.hi, "log": self.log, "hard_lo": self.hard_lo, "hard_hi": self.hard_hi}


def run_job(job: tuple) -> dict[str, Any]:
    """Run one simulation job ``(evaluate, gains, variant, seed)``; what ``map_fn`` maps.

    An exception inside ``evaluate`` is returned as a failed run (``diverged``,
    ``message``) instead of ending the search: one broken candidate is data.
    """
    evaluate, gains, variant, seed = job
    try:
        out = dict(evaluate(dict(gains), variant, int(seed)))
    except ConfigError:
        raise
    except Exception as e:  # noqa: BLE001 - a failing candidate is a result, not a crash
        return {"metric": math.inf, "error": math.inf, "diverged": True, "roughness": math.inf,
                "message": f"evaluate raised {type(e).__name__}: {e}"}
    missing = [k for k in ("metric", "error", "diverged") if k not in out]
    if missing:
        raise ConfigError(f"evaluate returned {sorted(out)}: it must return 'metric', 'error', 'diverged' "
                          f"(and 'roughness' on the nominal plant): use tuning_policy.summarise(trace, ...)")
    return out


# -- where the jobs run: the active map, the capture of evaluate ----------------------------

_MAP_FN: ContextVar[Callable | None] = ContextVar("optctl_tuning_policy_map", default=None)
_CAPTURE: ContextVar[bool] = ContextVar("optctl_tuning_policy_capture", default=False)
_CURRENT: ContextVar[tuple[Callable, dict[str, Any]] | None] = ContextVar("optctl_tuning_policy_current",
                                                                          default=None)


@contextmanager
def parallel(map_fn: Callable[[Callable, list[tuple]], Iterable[Mapping[str, Any]]]) -> Iterator[None]:
    """Inside the block, :func:`tune` and :func:`assess` called without ``map_fn`` run
    their jobs with ``map_fn(run_job, jobs)`` (results in the order of ``jobs``).

    Blocks nest (the innermost wins) and are local to the thread / task
    (:mod:`contextvars`). Outside any block the map is the builtin :func:`map`.

    Parameters
    ----------
    map_fn : callable
        ``map_fn(run_job, jobs) -> iterable of results``; jobs are ``(evaluate, gains,
        variant, seed)`` tuples (:func:`run_job`).

    Raises
    ------
    ConfigError
        ``map_fn`` is not callable.
    """
    if not callable(map_fn):
        raise ConfigError(f"tuning_policy.parallel: map_fn must be callable, got {type(map_fn).__name__}")
    token = _MAP_FN.set(map_fn)
    try:
        yield
    finally:
        _MAP_FN.reset(token)


def active_map() -> Callable:
    """The map :func:`tune` uses without ``map_fn``: the innermost :func:`parallel`'s, else :func:`map`."""
    m = _MAP_FN.get()
    return map if m is None else m


def current_tune() -> tuple[Callable, dict[str, Any]] | None:
    """``(evaluate, call)`` of the :func:`tune` searching in this context, else ``None``.

    ``call`` holds the other arguments of that call (as :attr:`EvaluateCaptured.call`).
    A map given to :func:`parallel` uses it to tell the jobs of the search (whose
    ``evaluate`` is this one) from other jobs mapped in the same block.
    """
    return _CURRENT.get()


class EvaluateCaptured(Exception):
    """Raised by :func:`tune` under :func:`capture_evaluate` instead of searching.

    Attributes
    ----------
    evaluate : callable
        The ``evaluate`` the caller passed to :func:`tune`.
    call : dict
        The other arguments of that call (``space``, ``initial``, ``uncertainty``,
        ``budget``, ``seed``, ``error_bound``, ``roughness_budget``, ``method``, ...).
    """

    def __init__(self, evaluate: Callable, call: dict[str, Any]) -> None:
        super().__init__("tuning_policy.tune: evaluate captured (tuning_policy.capture_evaluate)")
        self.evaluate = evaluate
        self.call = call


@contextmanager
def capture_evaluate() -> Iterator[None]:
    """Inside the block, :func:`tune` validates its arguments and raises
    :class:`EvaluateCaptured` (with its ``evaluate`` and arguments) instead of searching.

    A worker process rebuilds an experiment's tuning cost this way from plain data
    (experiment name, controller, rig, duration, seed), running the experiment's own
    ``tune`` up to its call of :func:`tune`; the closure with its compiled objects never
    crosses processes.
    """
    token = _CAPTURE.set(True)
    try:
        yield
    finally:
        _CAPTURE.reset(token)


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _variant_ok(r: Mapping[str, Any], error_bound: float) -> tuple[bool, str]:
    if r.get("diverged"):
        return False, f"diverged ({r.get('message', '')})".replace(" ()", "")
    if not _finite(r.get("metric")) or not _finite(r.get("error")):
        return False, "non-finite metric or error"
    if r["error"] > error_bound:
        return False, f"error {r['error']:.4g} > bound {error_bound:.4g}"
    return True, ""


class PolicyObjective:
    """The policy's cost of a candidate, memoised, evaluated in batches of independent jobs.

    Calling it on one gains dict gives the *search value*: the nominal metric for a
    feasible candidate, ``1e12 + violation`` otherwise (every infeasible candidate
    after every feasible one, the less violating first). Candidates whose nominal
    metric does not beat the best robust candidate so far are not run on the
    variants (they cannot be chosen); their search value is their nominal metric.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(gains, variant, seed) -> mapping`` with ``metric``, ``error``,
        ``diverged`` and, on the nominal plant, ``roughness`` (:func:`summarise`).
    uncertainty : UncertaintySet
    seed : int
        The noise seed every tuning run uses (the caller passes ``seed + TUNING_SEED_OFFSET``).
    error_bound : float
        Bounded-error threshold on ``error`` (every plant, nominal included).
    roughness_budget : float
    map_fn : callable
        ``map_fn(run_job, jobs) -> iterable of results``.
    max_evaluations : int, optional
        Budget of distinct candidates; further ones raise :class:`_Budget`.
    """

    def __init__(self, evaluate: Callable, uncertainty: "UncertaintySet", *, seed: int, error_bound: float,
                 roughness_budget: float = ROUGHNESS_BUDGET, map_fn: Callable = map,
                 max_evaluations: int | None = None, names: Sequence[str] | None = None) -> None:
        if not (_finite(error_bound) and error_bound > 0):
            raise ConfigError(f"error_bound must be a finite number > 0, got {error_bound!r}")
        if not (_finite(roughness_budget) and roughness_budget > 0):
            raise ConfigError(f"roughness_budget must be a finite number > 0, got {roughness_budget!r}")
        self.evaluate = evaluate
        self.uncertainty = uncertainty
        self.seed = int(seed)
        self.error_bound = float(error_bound)
        self.roughness_budget = float(roughness_budget)
        self.map_fn = map_fn
        self.max_evaluations = max_evaluations
        self.names = list(names) if names is not None else None
        self.cache: dict[tuple, dict[str, Any]] = {}
        self.log: list[dict[str, Any]] = []
        self.best_robust = math.inf
        self.simulations = 0
        self.round = 0
        self.exhausted = False

    def _key(self, g: Mapping[str, float]) -> tuple:
        if self.names is None:
            self.names = list(g)
        return tuple(round(float(g[k]), 12) for k in self.names)

    def _map(self, jobs: list[tuple]) -> list[dict[str, Any]]:
        self.simulations += len(jobs)
        return list(self.map_fn(run_job, jobs)) if jobs else []

    def batch(self, candidates: Sequence[Mapping[str, float]]) -> list[float]:
        """Search values of ``candidates`` (nominal runs as one map, then variant runs as one)."""
        keys = [self._key(g) for g in candidates]
        new: dict[tuple, dict[str, float]] = {}
        for k, g in zip(keys, candidates):
            if k not in self.cache and k not in new:
                new[k] = {n: float(g[n]) for n in self.names}
        if self.max_evaluations is not None:
            room = self.max_evaluations - len(self.log)
            if room <= 0 and new:
                self.exhausted = True
                raise _Budget
            if len(new) > room:
                self.exhausted = True
                new = dict(list(new.items())[:room])
        nom = self.uncertainty.nominal
        results = self._map([(self.evaluate, g, nom, self.seed) for g in new.values()])
        entries = {}
        for (k, g), r in zip(new.items(), results):
            e = {"gains": g, "round": self.round, "nominal": r, "variants": None, "robust_ok": None}
            if "roughness" not in r:
                raise ConfigError("evaluate must return 'roughness' on the nominal plant "
                                  "(use tuning_policy.summarise(trace, ...))")
            ok, why = _variant_ok(r, self.error_bound)
            rho = r["roughness"]
            rho = float(rho) if _finite(rho) or rho == math.inf else math.inf
            if not ok:
                e.update(feasible=False, reason=f"nominal: {why}", value=_PENALTY + 3.0)
            elif not rho <= self.roughness_budget:
                e.update(feasible=False, reason=f"roughness {rho:.4g} > budget {self.roughness_budget:.4g}",
                         value=_PENALTY + 1.0 + min(1.0, rho / self.roughness_budget - 1.0))
            else:
                e.update(feasible=None, reason="", value=float(r["metric"]))
            entries[k] = e
        # variants only for candidates that could become the best robust one
        todo = sorted((e["value"], k) for k, e in entries.items() if e["feasible"] is None
                      and e["value"] < self.best_robust)
        others = self.uncertainty.others
        jobs = [(self.evaluate, entries[k]["gains"], v, self.seed) for _, k in todo for v in others]
        vres = self._map(jobs)
        for i, (_, k) in enumerate(todo):
            e = entries[k]
            rs = vres[i * len(others):(i + 1) * len(others)]
            e["variants"] = {v.name: r for v, r in zip(others, rs)}
            bad = [(v.name, why) for v, r in zip(others, rs) for ok, why in [_variant_ok(r, self.error_bound)]
                   if not ok]
            e["robust_ok"] = not bad
            if bad:
                e.update(feasible=False, value=_PENALTY + len(bad) / max(1, len(others)),
                         reason="; ".join(f"{n}: {w}" for n, w in bad))
            else:
                e["feasible"] = True
                self.best_robust = min(self.best_robust, e["value"])
        for k, e in entries.items():
            if e["feasible"] is None:
                e["reason"] = "variants not run: nominal metric not below the best robust candidate"
            e["cost"] = e["value"] if e["feasible"] is not False else math.inf
            self.cache[k] = e
            self.log.append(e)
        out = []
        for k in keys:
            if k not in self.cache:  # cut by the budget
                self.exhausted = True
                raise _Budget
            out.append(self.cache[k]["value"])
        return out

    def __call__(self, gains: Mapping[str, float]) -> float:
        return self.batch([gains])[0]

    def best(self) -> dict[str, Any] | None:
        """The best robust (checked) log entry, else the least violating one."""
        ok = [e for e in self.log if e["feasible"] is True]
        if ok:
            return min(ok, key=lambda e: e["value"])
        bad = [e for e in self.log if e["feasible"] is False]
        return min(bad, key=lambda e: e["value"]) if bad else None


class _Budget(Exception):
    """The objective's evaluation budget is spent."""


# -- results --------------------------------------------------------------------------------


def _json(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json(x) for x in v]
    if isinstance(v, (bool, str)) or v is None:
        return v
    if isinstance(v, (int, float, np.floating, np.integer)):
        f = float(v)
        return f if math.isfinite(f) else None
    return str(v)


@dataclass
class TuningResult(_BaseTuningResult):
    """Outcome of :func:`tune` (an :class:`optctl.tuning.TuningResult`: it caches with
    :func:`optctl.tuning.tuned_gains`).

    Attributes
    ----------
    gains, cost, log, procedure, seconds
        As the base class; ``cost`` is the nominal metric of the chosen gains (``inf``
        if no candidate met the policy), ``log`` every distinct candidate with its
        nominal and variant runs, feasibility and reason.
    robust_ok : bool
        Every plant of the uncertainty set stayed stable and bounded with the chosen gains.
    variants : dict
        ``{variant name: run summary}`` of the chosen gains (nominal included).
    roughness : float
        :func:`roughness` of the chosen gains' nominal command.
    policy : dict
        The policy (uncertainty set with reasons, bounds, budget, seeds, method,
        ranges, extensions) for ``settings.json``.
    extensions : list of dict
        Range extensions made (gain, side, old and new range, round).
    simulations : int
        Simulations run (nominal and variant jobs).
    """

    robust_ok: bool = False
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    roughness: float = math.nan
    policy: dict[str, Any] = field(default_factory=dict)
    extensions: list[dict[str, Any]] = field(default_factory=list)
    simulations: int = 0

    def metrics(self) -> dict[str, Any]:
        """What goes beside the controller's metrics: ``robust_ok``, ``roughness``, the
        roughness budget and each variant's metric and error."""
        out: dict[str, Any] = {"robust_ok": bool(self.robust_ok), "roughness": _json(self.roughness),
                               "roughness_budget": self.policy.get("roughness_budget")}
        for n, r in self.variants.items():
            out[f"tune_{n}_metric"] = _json(r.get("metric"))
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "gains": dict(self.gains), "cost": _json(self.cost), "robust_ok": bool(self.robust_ok),
            "roughness": _json(self.roughness), "variants": _json(self.variants),
            "evaluations": self.evaluations, "simulations": self.simulations,
            "procedure": self.procedure, "seconds": round(self.seconds, 3), "policy": _json(self.policy),
            "extensions": _json(self.extensions),
            "log": [_json({k: e[k] for k in ("gains", "round", "cost", "feasible", "robust_ok", "reason")}
                          | {"metric": e["nominal"].get("metric"), "roughness": e["nominal"].get("roughness")})
                    for e in self.log],
        }


@dataclass
class Assessment:
    """:func:`assess` of given gains: ``robust_ok``, each variant's run, the roughness."""

    gains: dict[str, float]
    robust_ok: bool
    roughness_ok: bool
    roughness: float
    variants: dict[str, dict[str, Any]]
    failures: dict[str, str]
    seed: int = 0
    error_bound: float = math.nan
    roughness_budget: float = ROUGHNESS_BUDGET
    uncertainty_set: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return _json({"gains": self.gains, "robust_ok": self.robust_ok, "roughness_ok": self.roughness_ok,
                      "roughness": self.roughness, "variants": self.variants, "failures": self.failures,
                      "seed": self.seed, "error_bound": self.error_bound, "roughness_budget": self.roughness_budget,
                      "uncertainty_set": self.uncertainty_set})


def assess(evaluate: Callable, gains: Mapping[str, float], uncertainty: UncertaintySet, *, seed: int,
           error_bound: float, roughness_budget: float = ROUGHNESS_BUDGET,
           map_fn: Callable | None = None) -> Assessment:
    """Run ``gains`` on every plant of ``uncertainty`` (one map of independent jobs).

    For the paper's gains beside the tuned ones, and to re-check tuned gains on the
    reported seed. ``robust_ok`` is true when every plant stayed stable with error
    within ``error_bound``; ``roughness_ok`` judges the nominal run. ``map_fn``:
    as in :func:`tune` (default :func:`active_map`).
    """
    if map_fn is None:
        map_fn = active_map()
    g = {k: float(v) for k, v in gains.items()}
    res = list(map_fn(run_job, [(evaluate, g, v, int(seed)) for v in uncertainty.variants]))
    variants = {v.name: r for v, r in zip(uncertainty.variants, res)}
    failures = {}
    for v, r in zip(uncertainty.variants, res):
        ok, why = _variant_ok(r, float(error_bound))
        if not ok:
            failures[v.name] = why
    rho = float(res[0].get("roughness", math.inf))
    return Assessment(g, not failures, rho <= roughness_budget, rho, variants, failures, int(seed),
                      float(error_bound), float(roughness_budget), uncertainty.to_dict())


# -- the search -----------------------------------------------------------------------------

METHODS = ("qmc-nm", "nelder-mead", "de", "coordinate")
#: ``method="auto"`` means this one (chosen by the measurement in ``docs/tuning.md``).
DEFAULT_METHOD = "qmc-nm"


def _search_round(method: str, obj: PolicyObjective, names: list[str], space: dict[str, GainRange],
                  start: dict[str, float], budget: int, rng_seed: int, popsize: int) -> None:
    """One search over the current ranges from ``start``; results land in ``obj.log``."""
    from scipy import optimize

    d = len(names)
    z0 = np.array([min(1.0, max(0.0, space[n].to_unit(start[n]))) for n in names])

    def gains_of(z) -> dict[str, float]:
        return {n: space[n].from_unit(zi) for n, zi in zip(names, z)}

    limit = len(obj.log) + budget
    try:
        if method in ("nelder-mead", "qmc-nm"):
            step = 0.25
            if method == "qmc-nm":
                # scrambled Sobol design (scipy.stats.qmc) as one batch, the start included
                from scipy.stats import qmc

                n0 = 2 ** max(2, math.ceil(math.log2(4 * d)))
                n0 = min(n0, 2 ** int(math.log2(max(2, budget // 3))))  # a power of 2 (Sobol balance)
                pts = qmc.Sobol(d, scramble=True, seed=rng_seed).random(n0)
                design = [gains_of(z0)] + [gains_of(z) for z in pts[: n0 - 1]]
                vals = obj.batch(design)
                z0 = np.array([space[n].to_unit(design[int(np.argmin(vals))][n]) for n in names])
                step = 0.15
            # simplex of ``step`` normalised widths around the start, kept inside the box
            simplex = [z0]
            for i in range(d):
                z = z0.copy()
                z[i] = z[i] + step if z[i] <= 1 - step else z[i] - step
                simplex.append(z)

            def f(z):
                if len(obj.log) >= limit and obj._key(gains_of(z)) not in obj.cache:
                    raise _Budget
                return obj(gains_of(z))

            optimize.minimize(f, z0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
                              options={"initial_simplex": np.array(simplex), "maxfev": max(1, limit - len(obj.log)),
                                       "xatol": 1e-3, "fatol": 0.0, "adaptive": d > 2})
        elif method == "de":
            pop = max(5, popsize * d)

            def workers(_f, xs):
                xs = list(xs)
                gs = [gains_of(z) for z in xs]
                room = limit - len(obj.log)
                fresh = len({obj._key(g) for g in gs} - set(obj.cache))
                if fresh > room:
                    raise _Budget
                return obj.batch(gs)

            maxiter = max(1, budget // pop - 1)
            optimize.differential_evolution(lambda z: obj(gains_of(z)), [(0.0, 1.0)] * d, x0=z0,
                                            popsize=max(1, pop // d), maxiter=maxiter, workers=workers,
                                            updating="deferred", polish=False, seed=rng_seed, tol=1e-3,
                                            init="latinhypercube")
        else:  # coordinate: the hand-written search of optctl.tuning on the same policy cost
            from optctl.tuning import coordinate_search

            stages = (((1 / 16, 1 / 4, 4.0, 16.0), 2), ((0.5, 2.0), 2), ((0.7, 1.4), 1))
            bounds = {n: (space[n].lo, space[n].hi) for n in names}

            def f(g):
                if len(obj.log) >= limit and obj._key(g) not in obj.cache:
                    raise _Budget
                return obj(g)

            coordinate_search(f, dict(start), stages=stages, bounds=bounds)
    except _Budget:
        pass


def tune(
    evaluate: Callable,
    space: Mapping[str, Any],
    *,
    initial: Mapping[str, float] | None = None,
    uncertainty: UncertaintySet = HYDRAULIC_SET,
    budget: int = 60,
    seed: int = 0,
    error_bound: float,
    roughness_budget: float = ROUGHNESS_BUDGET,
    method: str = "auto",
    map_fn: Callable | None = None,
    extend_edges: bool = True,
    edge_tol: float = 0.02,
    extend_factor: float = 4.0,
    max_extensions: int = 3,
    popsize: int = 5,
    description: str = "",
) -> TuningResult:
    """Tune gains by the policy (module docstring).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(gains: dict, variant: PlantVariant, seed: int) -> mapping`` with
        ``metric`` (the experiment's tracking metric), ``error`` (peak error, unit of
        ``error_bound``), ``diverged`` and ``roughness`` (:func:`summarise`). It builds
        the plant of ``variant`` (:meth:`PlantVariant.hydraulic_plant` /
        :meth:`~PlantVariant.planar_plant`) and the controller with ``gains``.
        Picklable when ``map_fn`` sends jobs to other processes.
    space : mapping
        ``{gain: (lo, hi) or GainRange}``: the search ranges (log scale by default).
    initial : mapping, optional
        Start (default: the geometric centre of each range); clipped into the range.
    uncertainty : UncertaintySet
        Plants every candidate must survive (first: nominal).
    budget : int
        Distinct candidates per search round (a range extension starts a new round).
    seed : int
        The experiment's reported noise seed; tuning runs use ``seed + TUNING_SEED_OFFSET``.
    error_bound : float
        Peak-error bound of "bounded" (every plant).
    roughness_budget : float
        :func:`roughness` budget (default :data:`ROUGHNESS_BUDGET`; change it only for a
        whole study, never per controller).
    method : {"auto", "qmc-nm", "nelder-mead", "de", "coordinate"}
        ``qmc-nm``: a scrambled Sobol design (``scipy.stats.qmc``; 4 d points rounded
        up to a power of 2, capped at the power of 2 below a third of the budget; its
        last point left out for the start) as one
        batch, then bounded Nelder–Mead (``scipy.optimize.minimize``) from its best
        point; ``nelder-mead``: the same from the start; ``de``:
        ``scipy.optimize.differential_evolution`` (deferred updating: a generation is
        one batch); ``coordinate``: the hand-written
        :func:`optctl.tuning.coordinate_search` on the same cost (for comparison).
        ``auto``: :data:`DEFAULT_METHOD` (chosen by the measurement in ``docs/tuning.md``).
    map_fn : callable, optional
        ``map_fn(run_job, jobs)``; jobs are ``(evaluate, gains, variant, seed)``.
        Default: :func:`active_map` (the innermost :func:`parallel` block's map, else
        the builtin :func:`map`), looked up once per call.
    extend_edges, edge_tol, extend_factor, max_extensions
        Range extension: an optimum within ``edge_tol`` (normalised) of an edge that is
        not a hard limit moves that edge by ``extend_factor`` and searches again.
    popsize : int
        Differential evolution: population per gain.
    description : str
        What the metric is (kept in the policy record).

    Returns
    -------
    TuningResult
        Never raises for a bad candidate: if none meets the policy, ``robust_ok`` is
        False, ``cost`` is ``inf`` and the least violating gains are returned with
        the reason in the procedure text.

    Raises
    ------
    ConfigError
        Invalid arguments.
    EvaluateCaptured
        Under :func:`capture_evaluate`, after validation, instead of searching.
    """
    t0 = time.perf_counter()
    method = DEFAULT_METHOD if method == "auto" else method
    if method not in METHODS:
        raise ConfigError(f"tune: method must be 'auto' or one of {list(METHODS)}, got {method!r}")
    if not space:
        raise ConfigError("tune: the search space must name at least one gain")
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 2:
        raise ConfigError(f"tune: budget must be an integer >= 2, got {budget!r}")
    if not isinstance(uncertainty, UncertaintySet):
        raise ConfigError(f"tune: uncertainty must be an UncertaintySet, got {type(uncertainty).__name__}")
    if not (extend_factor > 1 and 0 <= edge_tol < 0.5 and max_extensions >= 0):
        raise ConfigError("tune: need extend_factor > 1, 0 <= edge_tol < 0.5, max_extensions >= 0")
    names = list(space)
    ranges = {n: GainRange.coerce(n, space[n]) for n in names}
    first_ranges = {n: r.to_dict() for n, r in ranges.items()}
    if initial is None:
        start = {n: ranges[n].from_unit(0.5) for n in names}
    else:
        unknown = sorted(set(initial) - set(names))
        missing = [n for n in names if n not in initial]
        if unknown or missing:
            raise ConfigError(f"tune: initial gains must name exactly the gains of the space {names} "
                              f"(unknown: {unknown}, missing: {missing})")
        start = {n: ranges[n].from_unit(ranges[n].to_unit(float(initial[n]))) for n in names}
    call = {"space": dict(space), "initial": None if initial is None else dict(initial),
            "uncertainty": uncertainty, "budget": budget, "seed": int(seed), "error_bound": error_bound,
            "roughness_budget": roughness_budget, "method": method, "extend_edges": extend_edges,
            "edge_tol": edge_tol, "extend_factor": extend_factor, "max_extensions": max_extensions,
            "popsize": popsize, "description": description}
    if _CAPTURE.get():
        raise EvaluateCaptured(evaluate, call)
    if map_fn is None:
        map_fn = active_map()
    token = _CURRENT.set((evaluate, call))
    try:
        return _tune_search(evaluate, uncertainty, seed, error_bound, roughness_budget, map_fn, names, ranges,
                            first_ranges, start, initial, method, budget, popsize, extend_edges, edge_tol,
                            extend_factor, max_extensions, description, t0)
    finally:
        _CURRENT.reset(token)


def _tune_search(evaluate, uncertainty, seed, error_bound, roughness_budget, map_fn, names, ranges, first_ranges,
                 start, initial, method, budget, popsize, extend_edges, edge_tol, extend_factor, max_extensions,
                 description, t0) -> TuningResult:
    """The search of :func:`tune` (arguments validated there)."""
    tseed = int(seed) + TUNING_SEED_OFFSET
    obj = PolicyObjective(evaluate, uncertainty, seed=tseed, error_bound=error_bound,
                          roughness_budget=roughness_budget, map_fn=map_fn, names=names)
    extensions: list[dict[str, Any]] = []
    rnd = 0
    while True:
        obj.round = rnd
        _search_round(method, obj, names, ranges, start, budget, tseed + rnd, popsize)
        best = obj.best()
        if best is None or not extend_edges or rnd >= max_extensions:
            break
        moved = False
        for n in names:
            z = ranges[n].to_unit(best["gains"][n])
            side = "lo" if z <= edge_tol else "hi" if z >= 1 - edge_tol else None
            if side is None:
                continue
            new = ranges[n].extended(side, extend_factor)
            if new is None:
                continue
            extensions.append({"gain": n, "side": side, "old": [ranges[n].lo, ranges[n].hi],
                               "new": [new.lo, new.hi], "round": rnd + 1})
            ranges[n] = new
            moved = True
        if not moved:
            break
        start = dict(best["gains"])
        rnd += 1
    best = obj.best()
    policy = {
        "cost": "the experiment's tracking metric on the nominal plant" + (f" ({description})" if description else ""),
        "uncertainty_set": uncertainty.to_dict(),
        "bounded_error": {"error_bound": float(error_bound),
                          "rule": "every plant: not diverged, finite, peak error <= error_bound"},
        "roughness": {"definition": f"RMS of the command above {ROUGHNESS_FC_HZ:g} Hz / full scale "
                                    "(optctl.tuning_policy.roughness), nominal run"},
        "roughness_budget": float(roughness_budget),
        "reported_seed": int(seed), "tuning_seed": tseed,
        "method": method, "library": {"qmc-nm": "scipy.stats.qmc + scipy.optimize.minimize",
                                       "nelder-mead": "scipy.optimize.minimize",
                                       "de": "scipy.optimize.differential_evolution",
                                       "coordinate": "optctl.tuning.coordinate_search"}[method],
        "budget_per_round": budget, "initial": start if initial is None else {k: float(v) for k, v in initial.items()},
        "ranges": first_ranges, "final_ranges": {n: r.to_dict() for n, r in ranges.items()},
        "edge_rule": {"edge_tol": edge_tol, "extend_factor": extend_factor, "max_extensions": max_extensions,
                      "enabled": bool(extend_edges)},
    }
    if best is None:
        raise ConfigError("tune: the budget left no evaluation")
    ok = best["feasible"] is True
    variants = {uncertainty.nominal.name: best["nominal"], **(best["variants"] or {})}
    proc = (f"{method} ({policy['library']}) in normalised {'log-' if all(r.log for r in ranges.values()) else ''}"
            f"gain coordinates over {names}, <= {budget} candidates per round, {len(extensions)} range "
            f"extension(s); cost = nominal metric on noise seed {tseed}, subject to stable and bounded "
            f"(error <= {error_bound:g}) on {[v.name for v in uncertainty.variants]} and roughness <= "
            f"{roughness_budget:g}")
    if not ok:
        proc += f"; NO candidate met the policy: returned the least violating one ({best['reason']})"
    if obj.exhausted:
        proc += "; a round stopped at its evaluation budget"
    return TuningResult(
        gains=dict(best["gains"]), cost=best["value"] if ok else math.inf, log=obj.log, procedure=proc,
        seconds=time.perf_counter() - t0, robust_ok=bool(ok), variants=variants,
        roughness=float(best["nominal"].get("roughness", math.nan)), policy=policy, extensions=extensions,
        simulations=obj.simulations,
    )
