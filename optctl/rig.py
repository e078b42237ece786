r"""Your own rig: one object from which the model, plant, laws, references and C are built.

A :class:`Rig` is a validated description of an n-leg hydraulic parallel platform
(6-UPU Stewart platforms, 8-leg redundant tables): the sections of a parameter file
(``[geometry] [body] [cylinder] [valve] [fluid] [sensors]``, the schema of
``models/params/zju6dof.toml``, see :data:`optctl.models.stewart.PLATFORM_SCHEMA`)
plus the optional sections below. Every section and key is checked on construction;
a bad file raises :class:`~optctl.exceptions.ConfigError` with one line naming the
file, the section and the key.

Optional sections (absent = documented default):

``[control]``
    ``dt_s`` — control period [s], default :data:`DEFAULT_DT_S` = 0.002 (500 Hz, the
    seeds' rate). Every law, plant and reference built from the rig uses it.

Typical use (python-control / acados style: builder keywords equal parameter names)::

    import optctl
    rig = optctl.Rig.from_toml("my_rig.toml")      # or Rig.builtin("zju6dof"), Rig(sections)
    print(rig.check())                             # the report before anything runs
    plant = rig.plant(mismatch=True)               # the simulated rig
    law = rig.cascade_law(m_kg=80.0, lam_per_s=10.0)   # gains by parameter name
    ref = rig.heave(duration_s=4.0)                # relative to neutral pose and stroke
    tr = optctl.sim.simulate(plant, law, ref.joint)

Identity: :attr:`Rig.content_hash` is the SHA-256 of the canonical JSON of the
validated sections (independent of comments, key order, number spelling and path);
caches of anything built from a rig are keyed by it. A rig whose content equals a
file shipped in the package is :attr:`~Rig.is_builtin` (:attr:`~Rig.builtin_name`).
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from optctl.exceptions import ConfigError
from optctl.models.config import Field, read_toml, validate
from optctl.models.hydraulics import cylinder_from_sections
from optctl.models.stewart import PLATFORM_SCHEMA, platform_params_from_sections

__all__ = [
    "Rig",
    "RigCheck",
    "PoseReference",
    "RIG_SCHEMA",
    "BUILTIN_RIGS",
    "DEFAULT_DT_S",
    "DEFAULT_CHECK_SPEED_M_S",
    "apply_gains",
]

DEFAULT_DT_S = 0.002  # [s] 500 Hz control, the seeds' rate
# [m/s] platform speed of the default flow check: the peak velocity of a 50 mm heave
# at 0.64 Hz, a typical motion-platform acceptance test (and of the seed-001 references)
DEFAULT_CHECK_SPEED_M_S = 0.2
BUILTIN_RIGS = ("zju6dof", "shaking_table", "testrig6dof")

_CONTROL = {"dt_s": Field(positive=True, optional=True, default=DEFAULT_DT_S)}


def _rig_schema() -> dict[str, dict[str, Field]]:
    return {**PLATFORM_SCHEMA, "control": _CONTROL}


RIG_SCHEMA: dict[str, dict[str, Field]] = _rig_schema()


def _canonical(sections: Mapping[str, Mapping[str, Any]]) -> str:
    def norm(v: Any) -> Any:
        if isinstance(v, bool) or v is None or isinstance(v, str):
            return v
        if isinstance(v, (int, float)):
            return float(v)
        if isinstance(v, (list, tuple)):
            return [norm(x) for x in v]
        raise TypeError(type(v))  # pragma: no cover - validated sections hold nothing else

    return json.dumps({s: {k: norm(v) for k, v in sec.items()} for s, sec in sections.items()},
                      sort_keys=True, separators=(",", ":"))


_BUILTIN_HASHES: dict[str, str] | None = None


def _builtin_hashes() -> dict[str, str]:
    global _BUILTIN_HASHES
    if _BUILTIN_HASHES is None:
        out = {}
        for name in BUILTIN_RIGS:
            path, data = read_toml(name)
            out[_hash(validate(data, RIG_SCHEMA, str(path)))] = name
        _BUILTIN_HASHES = out
    return _BUILTIN_HASHES


def _hash(sections: Mapping[str, Mapping[str, Any]]) -> str:
    return hashlib.sha256(_canonical(sections).encode()).hexdigest()


def apply_gains(law, gains: Mapping[str, float] | None, *, what: str = "law"):
    """``law`` with its default parameters changed by name (``law.param_names``).

    Uses ``law.with_params(**gains)`` when the law has it; otherwise returns a copy
    whose default parameter vector is changed. Unknown names raise
    :class:`ConfigError` listing the law's parameter names.
    """
    if not gains:
        return law
    names = tuple(getattr(law, "param_names", ()) or getattr(law, "p_names", ()))
    every_leg = tuple(getattr(law, "leg_gains", ()) or ())  # JointGainLaw: ``Kp`` = every leg's Kp
    unknown = sorted(set(gains) - set(names) - set(every_leg))
    if unknown:
        raise ConfigError(f"{what}: unknown gain {unknown[0]!r}; parameter names: {list(names)}")
    with_params = getattr(law, "with_params", None)
    if callable(with_params) and set(gains) <= set(getattr(law, "p_names", ())) | set(every_leg):
        return with_params(**{k: float(v) for k, v in gains.items()})
    new = copy.copy(law)
    p = np.array(law.default_params(), dtype=float)
    for k, v in gains.items():
        p[names.index(k)] = float(v)
    new._p0 = p
    return new


@dataclass
class PoseReference:
    """A pose trajectory on a rig: samples ``t_s`` (N,), pose ``X`` (N, 6) and its
    analytic rates ``Xd``, ``Xdd``; :attr:`joint` maps it to the leg reference."""

    t_s: np.ndarray
    X: np.ndarray
    Xd: np.ndarray
    Xdd: np.ndarray
    platform: Any = field(repr=False)

    @property
    def joint(self) -> np.ndarray:
        """Leg reference ``[q_d, qd_d, qdd_d]`` (N, 3n) by inverse kinematics."""
        from optctl.sim.reference import joint_reference

        return joint_reference(self.platform, self.X, self.Xd, self.Xdd)

    @property
    def pose(self) -> np.ndarray:
        """Pose reference ``[X_d, Xd_d, Xdd_d]`` (N, 18) for pose-reference laws."""
        return np.hstack([self.X, self.Xd, self.Xdd])


@dataclass
class RigCheck:
    """Result of :meth:`Rig.check`: ``ok``, the problems that make it not ok, warnings,
    the numbers (:attr:`data`, JSON-able) and the printable report (``str(check)``)."""

    ok: bool
    problems: list[str]
    warnings: list[str]
    data: dict[str, Any]
    text: str

    def __str__(self) -> str:
        return self.text

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "problems": list(self.problems), "warnings": list(self.warnings), **self.data}


# -- numeric kinematics (numpy: works for any geometry, also a broken one) ----------------
def _rot(phi: float, theta: float, psi: float) -> np.ndarray:
    cf, sf, ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                              math.cos(psi), math.sin(psi))
    return np.array([[cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
                     [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
                     [-st, ct * sf, ct * cf]])


def _legs(a: np.ndarray, b: np.ndarray, X: np.ndarray):
    R = _rot(*X[3:])
    Rb = b @ R.T
    lv = X[:3] + Rb - a
    q = np.linalg.norm(lv, axis=1)
    nh = lv / q[:, None]
    Jt = np.hstack([nh, np.cross(Rb, nh)])  # dq/dt = Jt [v_o; omega]
    return q, nh, Jt, Rb


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


class Rig:
    """A validated n-leg hydraulic platform description (see the module docstring).

    Parameters
    ----------
    sections : mapping
        ``{section: {key: value}}`` as in a parameter file; optional keys and
        sections get their defaults. Validated here.
    name : str
        Label (reports, file names); default ``"rig"``.
    source : path, optional
        File the sections came from (error messages name it).

    Attributes
    ----------
    name : str
    source : Path or None
    sections : dict
        Validated sections, defaults filled (a copy: mutate it and nothing changes).
    n_legs : int
    dt_s : float
        Control period [s] (``[control] dt_s``).
    content_hash : str
    is_builtin : bool
    builtin_name : str or None
    """

    def __init__(self, sections: Mapping[str, Any], name: str = "rig", *, source: str | Path | None = None) -> None:
        self.name = str(name)
        self.source = None if source is None else Path(source)
        self._label = str(self.source) if self.source is not None else f"<rig {self.name}>"
        if not isinstance(sections, Mapping):
            raise ConfigError(f"{self._label}: a rig needs a mapping {{section: {{key: value}}}}, "
                              f"got {type(sections).__name__}")
        # ``None`` marks an absent optional key (what validation fills in), so a rig's own
        # ``sections`` validate again unchanged
        given = {s: ({k: v for k, v in sec.items() if v is not None} if isinstance(sec, Mapping) else sec)
                 for s, sec in copy.deepcopy(dict(sections)).items()}
        self._sections = validate(given, RIG_SCHEMA, self._label)
        plat = {k: v for k, v in self._sections.items() if k in PLATFORM_SCHEMA}
        self._params = platform_params_from_sections(plat, self._label)  # geometry errors: ConfigError
        self._cylinder = cylinder_from_sections(plat, self._label)
        self._plat_sections = plat
        self.content_hash = _hash(self._sections)
        self.builtin_name = _builtin_hashes().get(self.content_hash)
        self.is_builtin = self.builtin_name is not None
        self._platform = None

    # -- constructors ----------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path, name: str | None = None) -> "Rig":
        """Load a rig file (``.toml``); ``name`` defaults to the file's stem."""
        p = Path(path)
        if p.suffix != ".toml" or not p.is_file():
            raise ConfigError(f"{p}: rig file not found (give the path of a .toml file, "
                              f"or a built-in rig's name (Rig.builtin): {list(BUILTIN_RIGS)})")
        src, data = read_toml(p)
        return cls(data, name or p.stem, source=src)

    @classmethod
    def builtin(cls, name: str) -> "Rig":
        """A rig shipped in the package: ``"zju6dof"``, ``"shaking_table"`` or ``"testrig6dof"``
        (the seed-002a test rig sized for the paper's ±0.51 m workspace)."""
        if name not in BUILTIN_RIGS:
            raise ConfigError(f"unknown built-in rig {name!r}; built-in rigs: {list(BUILTIN_RIGS)}")
        src, data = read_toml(name)
        return cls(data, name, source=src)

    @classmethod
    def from_dict(cls, sections: Mapping[str, Any], name: str = "rig") -> "Rig":
        """A rig built in memory (same as ``Rig(sections, name)``)."""
        return cls(sections, name)

    @classmethod
    def coerce(cls, rig: "Rig | str | Path") -> "Rig":
        """A :class:`Rig` from a rig, a built-in name or a ``.toml`` path (CLI helper)."""
        if isinstance(rig, Rig):
            return rig
        if isinstance(rig, str) and rig in BUILTIN_RIGS:
            return cls.builtin(rig)
        return cls.from_toml(rig)

    def with_(self, **overrides: Any) -> "Rig":
        """A new rig with ``section__key=value`` replaced (validated like a file), e.g.
        ``rig.with_(body__m_payload_kg=300.0)``."""
        sec = copy.deepcopy(self._sections)
        for k, v in overrides.items():
            s, _, key = k.partition("__")
            if not key:
                raise ConfigError(f"{self._label}: override {k!r}: use section__key=value")
            sec.setdefault(s, {})[key] = v
        return Rig(sec, self.name)

    # -- attributes ------------------------------------------------------------------
    @property
    def sections(self) -> dict[str, dict[str, Any]]:
        return copy.deepcopy(self._sections)

    @property
    def n_legs(self) -> int:
        return int(self._params.n)

    @property
    def dt_s(self) -> float:
        return float(self._sections["control"]["dt_s"])

    @property
    def cylinder(self):
        """The legs' :class:`~optctl.models.hydraulics.CylinderParams`."""
        return self._cylinder

    @property
    def X0(self) -> np.ndarray:
        """Neutral pose ``[0, 0, h0, 0, 0, 0]``."""
        return np.array([0.0, 0.0, self._params.h0_m, 0.0, 0.0, 0.0])

    @property
    def stroke_m(self) -> float:
        return float(self._params.stroke_m)

    def __repr__(self) -> str:
        where = self.builtin_name if self.is_builtin else (self.source or "in memory")
        return f"Rig({self.name!r}, {self.n_legs} legs, {where}, {self.content_hash[:12]})"

    # -- model and plant -------------------------------------------------------------
    def platform(self):
        """The design :class:`optctl.models.stewart.Platform`, built from the sections
        in memory (built once per rig). Raises :class:`ConfigError` for a geometry
        the model rejects (neutral pose outside the stroke, singular at neutral)."""
        if self._platform is None:
            from optctl.models.stewart import Platform

            self._platform = Platform(self._params, self._cylinder)
        return self._platform

    def plant(self, **kw):
        """``HydraulicPlatformPlant(rig.platform(), dt_s=rig.dt_s, **kw)``: the simulated
        rig (mismatch, sensors, ... as keywords of
        :class:`optctl.sim.hydraulic_platform.HydraulicPlatformPlant`)."""
        from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

        kw.setdefault("dt_s", self.dt_s)
        return HydraulicPlatformPlant(self.platform(), **kw)

    # -- references ------------------------------------------------------------------
    def heave_range_m(self) -> float:
        """Largest heave from neutral, up and down alike, that keeps every leg in its
        stroke [m] (bisection on the inverse kinematics)."""
        a, b, X0 = self._params.a, self._params.b, self.X0
        lo_q, hi_q = self._params.q_min_m, self._params.q_min_m + self._params.stroke_m

        def inside(dz: float) -> bool:
            for s in (1.0, -1.0):
                q = _legs(a, b, X0 + np.array([0, 0, s * dz, 0, 0, 0]))[0]
                if np.any(q <= lo_q) or np.any(q >= hi_q):
                    return False
            return True

        if not inside(0.0):
            return 0.0
        lo, hi = 0.0, self._params.stroke_m
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if inside(mid) else (lo, mid)
        return lo

    def reference(self, axes: Sequence[Any], duration_s: float, *, ramp_s: float = 1.0) -> PoseReference:
        """Sum of sinusoids about the neutral pose, sampled at ``dt_s``, with a ``ramp_s``
        sin² fade-in. ``axes``: :class:`optctl.sim.reference.SineAxis` objects or
        ``(axis, amplitude, freq_hz)`` tuples (axis 0..5 of ``[x y z phi theta psi]``,
        amplitude in m or rad). Raises :class:`~optctl.exceptions.ModelError` if a
        sample needs a leg outside its stroke."""
        from optctl.sim.reference import SineAxis, sine_pose_trajectory

        ax = [a if isinstance(a, SineAxis) else SineAxis(*a) for a in axes]
        t = np.arange(int(round(duration_s / self.dt_s))) * self.dt_s
        X, Xd, Xdd = sine_pose_trajectory(self.X0, ax, t, ramp_s=ramp_s)
        pf = self.platform()
        q = np.asarray(pf.ik.map(len(X))(X.T)).T
        lo, hi = self._params.q_min_m, self._params.q_min_m + self._params.stroke_m
        bad = np.where(np.any((q <= lo) | (q >= hi), axis=1))[0]
        if bad.size:
            pf.check_reachable(X[bad[0]])
        return PoseReference(t, X, Xd, Xdd, pf)

    def heave(self, duration_s: float, *, amplitude_m: float | None = None, fraction: float = 0.2,
              freq_hz: float = 0.5, ramp_s: float = 1.0) -> PoseReference:
        """Heave ``z = h0 + A sin(2 pi f t)`` about the neutral pose (other coordinates
        held). ``A`` defaults to ``fraction`` (0.2) of :meth:`heave_range_m`, so every
        rig gets a feasible reference of the same relative size."""
        A = fraction * self.heave_range_m() if amplitude_m is None else float(amplitude_m)
        return self.reference([(2, A, freq_hz)], duration_s, ramp_s=ramp_s)

    # -- laws ------------------------------------------------------------------------
    def _build(self, builder: Callable, kw: dict[str, Any], what: str, **fixed):
        build_kw = set(inspect.signature(builder).parameters)
        b = {k: v for k, v in kw.items() if k in build_kw}
        gains = {k: v for k, v in kw.items() if k not in build_kw}
        return apply_gains(builder(**fixed, **b), gains, what=f"{self.name}: {what}")

    def cascade_law(self, **kw):
        """The seed-001 cascade on every leg (:func:`optctl.laws.cascade.build_cascade_law`)
        at the rig's ``dt_s``. Keywords are build options of
        :func:`~optctl.laws.cascade.build_cascade_law_n` (``outer``, ``dob``,
        ``velocity``, ``Fd_prior_N``, ``name``, ...) or run-time gains by parameter
        name (``law.param_names``: ``ki_per_s, ko_per_s, m_kg, ..., lam_per_s,
        phi_m_s, k_m_s2``). Default design mass: the leg's share of the moving mass."""
        from optctl.laws.cascade import build_cascade_law, build_cascade_law_n

        b = {**dict.fromkeys(inspect.signature(build_cascade_law_n).parameters), "cylinder": None}
        build = {k: v for k, v in kw.items() if k in b}
        gains = {k: v for k, v in kw.items() if k not in b}
        build.setdefault("dt_s", self.dt_s)
        return apply_gains(build_cascade_law(self.platform(), **build), gains, what=f"{self.name}: cascade_law")

    def pose_cascade_law(self, **kw):
        """The complete controller (pose reference -> IK -> cascade,
        :func:`optctl.laws.cascade.build_pose_cascade_law`); keywords as :meth:`cascade_law`."""
        from optctl.laws.cascade import build_cascade_law_n, build_pose_cascade_law

        b = {**dict.fromkeys(inspect.signature(build_cascade_law_n).parameters), "cylinder": None}
        build = {k: v for k, v in kw.items() if k in b}
        gains = {k: v for k, v in kw.items() if k not in b}
        build.setdefault("dt_s", self.dt_s)
        build.setdefault("name", "cascade_ik")
        return apply_gains(build_pose_cascade_law(self.platform(), **build), gains,
                           what=f"{self.name}: pose_cascade_law")

    def sync_cascade_law(self, **kw):
        """Seed-000 synchronous cascade (:func:`optctl.laws.synchronous.build_sync_cascade_law`)
        at the rig's ``dt_s``; build options or gains by parameter name."""
        from optctl.laws.synchronous import build_sync_cascade_law

        kw.setdefault("dt_s", self.dt_s)
        return self._build(build_sync_cascade_law, kw, "sync_cascade_law", platform=self.platform())

    def pid_law(self, **kw):
        """Joint PID with anti-windup on every leg (:func:`optctl.laws.pid.joint_pid_law`)
        at the rig's ``dt_s``; keywords ``Kp, Ki, Kd, Kv, ...``."""
        from optctl.laws.baselines import JointGainLaw
        from optctl.laws.pid import joint_pid_law

        kw.setdefault("dt_s", self.dt_s)
        build_kw = set(inspect.signature(joint_pid_law).parameters)
        b = {k: v for k, v in kw.items() if k in build_kw}
        gains = {k: v for k, v in kw.items() if k not in build_kw}
        # named per-leg gains (Kp0 .. Kv{n-1}), as pid_law/p_ff_law and the saved gains files
        law = JointGainLaw.of(joint_pid_law(n=self.n_legs, **b), self.n_legs)
        return apply_gains(law, gains, what=f"{self.name}: pid_law")

    # -- check -----------------------------------------------------------------------
    def check(self, speed_m_s: float | None = None, *, n_samples: int = 400, seed: int = 0) -> RigCheck:
        r"""What an engineer wants to see before anything runs (``optctl rig check``).

        - **Neutral leg lengths and stroke margins**: :math:`q_i(X_0)` and the distance
          to the retracted (:math:`q_{min}`) and extended (:math:`q_{min} + L`) ends.
        - **Static leg loads at neutral**: :math:`J_t^T F = [0, 0, m g, (R c) \times
          (0, 0, m g)]` (least squares for n > 6), the cap/rod pressures holding them
          (:func:`optctl.models.hydraulics.equilibrium_pressures`) and the load
          pressure :math:`F/A_1` vs the supply (not ok beyond the force the supply can
          give, :math:`A_1 P_s - A_2 P_r`; a warning above :math:`2/3\,P_s`, the
          classic maximum-power-transfer limit).
        - **Hydraulic natural frequency** per leg at neutral and at both stroke ends,
          :math:`\omega_h = \sqrt{\beta_e (A_1^2/V_1(x) + A_2^2/V_2(x)) / m_i}` with
          :math:`V_1 = V_{10} + A_1 x`, :math:`V_2 = V_{20} + A_2 (L - x)`, and the
          moving mass reflected to leg :math:`i`,
          :math:`m_i = 1 / (J_t M_t^{-1} J_t^T)_{ii}` at neutral (:math:`M_t` the 6×6
          inertia of the whole moving body — platform + payload + lumped rods — in
          twist coordinates about the platform origin, :math:`J_t` the twist
          Jacobian): the inertia leg :math:`i` feels pushing alone. Also the platform's
          hydraulic modes at neutral, :math:`\omega^2 = \operatorname{eig}(M_t^{-1}
          J_t^T K_h J_t)`, :math:`K_h = \operatorname{diag}(\beta_e (A_1^2/V_1 +
          A_2^2/V_2))`.
        - **Workspace conditioning**: condition number of the scaled Jacobian
          :math:`[J_{lin},\ J_{ang}/r_b]` (:math:`r_b` the mean platform joint radius,
          so translations and rotations move the joints alike) at neutral and over
          ``n_samples`` poses drawn uniformly (``numpy.random.default_rng(seed)``) in the
          box :math:`X_0 \pm [L/4, L/4, L/4, L/(4 r_b) \times 3]`; samples needing a leg
          outside its stroke are dropped (their count is reported).
        - **Valve flow**: the flow :math:`A_1 |\dot q_i|` the worst leg needs for a
          platform translation at ``speed_m_s`` (default
          :data:`DEFAULT_CHECK_SPEED_M_S` = 0.2 m/s) along x, y or z, vs the rated
          flow and vs the flow the valve passes fully open across the supply,
          :math:`Q_N \sqrt{(P_s - P_r)/\Delta p_N}` (a warning when it is short).

        ``ok`` is false when the neutral pose lies outside the stroke, the geometry is
        singular at neutral (condition number > 1000), or a static load exceeds what
        the supply can hold.
        """
        v = DEFAULT_CHECK_SPEED_M_S if speed_m_s is None else float(speed_m_s)
        if not v > 0:
            raise ConfigError(f"{self._label}: check speed_m_s must be > 0, got {speed_m_s!r}")
        P, cyl = self._params, self._cylinder
        n, X0 = P.n, self.X0
        lo, hi = P.q_min_m, P.q_min_m + P.stroke_m
        problems: list[str] = []
        warns: list[str] = []
        lines = [f"rig {self.name}: {n} legs, "
                 f"{'built-in ' + self.builtin_name if self.is_builtin else (self.source or 'in memory')}, "
                 f"content {self.content_hash[:16]}, control period {self.dt_s * 1e3:g} ms",
                 f"moving mass {P.m_kg:.1f} kg (COM {np.round(P.c_m, 3).tolist()} m in the platform frame), "
                 f"cylinders A1 {cyl.A1_m2 * 1e4:.2f} cm^2 / A2 {cyl.A2_m2 * 1e4:.2f} cm^2, stroke {P.stroke_m * 1e3:.0f} mm, "
                 f"supply {cyl.p_supply_Pa / 1e6:g} MPa"]
        q0, nh, Jt, Rb = _legs(P.a, P.b, X0)
        m_lo, m_hi = q0 - lo, hi - q0
        data: dict[str, Any] = {"name": self.name, "n_legs": n, "content_hash": self.content_hash,
                                "neutral_q_m": q0.tolist(), "margin_retracted_m": m_lo.tolist(),
                                "margin_extended_m": m_hi.tolist()}
        lines.append("")
        lines.append("leg  q0 [m]   to retracted [mm]  to extended [mm]  F static [N]  P1/P2 [MPa]   "
                     "m_i [kg]  f_h neutral/ret/ext [Hz]")
        bad_stroke = np.where((m_lo <= 0) | (m_hi <= 0))[0]
        if bad_stroke.size:
            i = int(bad_stroke[0])
            problems.append(f"[geometry] q_min_m: neutral length of leg {i + 1} ({q0[i]:.4f} m) lies outside "
                            f"the stroke [{lo:.4f}, {hi:.4f}] m")
        # static loads
        mg = P.m_kg * P.g_m_s2
        w = np.r_[0.0, 0.0, mg, np.cross(_rot(*X0[3:]) @ P.c_m, [0.0, 0.0, mg])]
        F = np.linalg.lstsq(Jt.T, w, rcond=None)[0]
        from optctl.models.hydraulics import chamber_volumes, equilibrium_pressures, hydraulic_natural_frequency

        Fmax = cyl.A1_m2 * cyl.p_supply_Pa - cyl.A2_m2 * cyl.p_return_Pa
        Fmin = cyl.A1_m2 * cyl.p_return_Pa - cyl.A2_m2 * cyl.p_supply_Pa
        PP = np.array([equilibrium_pressures(Fi, cyl) for Fi in F])
        pL = F / cyl.A1_m2
        for i in np.where((F > Fmax) | (F < Fmin))[0]:
            problems.append(f"[body]/[fluid]: static load of leg {i + 1} ({F[i]:.0f} N) exceeds what the "
                            f"{cyl.p_supply_Pa / 1e6:g} MPa supply can hold ({Fmin:.0f} .. {Fmax:.0f} N): raise "
                            "p_supply_Pa, enlarge the cylinder or lighten the payload")
        if not problems and np.any(np.abs(pL) > 2.0 / 3.0 * cyl.p_supply_Pa):
            i = int(np.argmax(np.abs(pL)))
            warns.append(f"leg {i + 1}: static load pressure {pL[i] / 1e6:.1f} MPa is above 2/3 of the supply: "
                         "little force is left for acceleration")
        # reflected mass and natural frequencies
        c = _rot(*X0[3:]) @ P.c_m
        Sc = _skew(c)
        I_o = P.I_c_kgm2 - P.m_kg * Sc @ Sc
        Mt = np.block([[P.m_kg * np.eye(3), -P.m_kg * Sc], [P.m_kg * Sc, I_o]])
        m_i = 1.0 / np.diag(Jt @ np.linalg.solve(Mt, Jt.T))
        fh = np.zeros((n, 3))
        for i in range(n):
            for j, x in enumerate((min(max(q0[i] - lo, 0.0), P.stroke_m), 0.0, P.stroke_m)):
                fh[i, j] = hydraulic_natural_frequency(x, max(m_i[i], 1e-9), cyl) / (2 * math.pi)
        k_h = np.array([cyl.beta_e_Pa * (cyl.A1_m2 ** 2 / V1 + cyl.A2_m2 ** 2 / V2) for V1, V2 in
                        (chamber_volumes(min(max(q0[i] - lo, 0.0), P.stroke_m), cyl) for i in range(n))])
        lam = np.linalg.eigvals(np.linalg.solve(Mt, Jt.T @ np.diag(k_h) @ Jt)).real
        f_modes = np.sqrt(np.clip(np.sort(lam), 0.0, None)) / (2 * math.pi)
        for i in range(n):
            lines.append(f"{i + 1:>3}  {q0[i]:.4f}   {m_lo[i] * 1e3:>10.1f}         {m_hi[i] * 1e3:>10.1f}      "
                         f"{F[i]:>10.0f}   {PP[i, 0] / 1e6:5.2f}/{PP[i, 1] / 1e6:5.2f}   {m_i[i]:>8.1f}  "
                         f"{fh[i, 0]:6.1f} / {fh[i, 1]:6.1f} / {fh[i, 2]:6.1f}")
        data.update(static_force_N=F.tolist(), static_P1_Pa=PP[:, 0].tolist(), static_P2_Pa=PP[:, 1].tolist(),
                    force_range_N=[Fmin, Fmax], reflected_mass_kg=m_i.tolist(),
                    f_hydraulic_neutral_Hz=fh[:, 0].tolist(), f_hydraulic_retracted_Hz=fh[:, 1].tolist(),
                    f_hydraulic_extended_Hz=fh[:, 2].tolist())
        lines.append("platform hydraulic modes at neutral (eigenvalues of M_t^-1 J_t^T K_h J_t): "
                     + ", ".join(f"{f:.1f}" for f in f_modes) + " Hz")
        data["f_modes_neutral_Hz"] = f_modes.tolist()
        lines.append(f"static load pressure F/A1: max {np.max(np.abs(pL)) / 1e6:.2f} MPa of "
                     f"{cyl.p_supply_Pa / 1e6:g} MPa supply; force range per leg {Fmin:.0f} .. {Fmax:.0f} N")
        # conditioning
        r_b = float(np.mean(np.linalg.norm(P.b[:, :2], axis=1))) or 1.0
        scale = np.r_[np.ones(3), np.full(3, 1.0 / r_b)]

        def cond(Jx: np.ndarray) -> float:
            sv = np.linalg.svd(Jx * scale, compute_uv=False)
            return float(sv[0] / max(sv[-1], 1e-300))

        T0 = np.eye(3)
        c0 = cond(np.hstack([Jt[:, :3], Jt[:, 3:] @ T0]))
        rng = np.random.default_rng(seed)
        half = np.r_[np.full(3, P.stroke_m / 4), np.full(3, P.stroke_m / (4 * r_b))]
        conds = []
        for _ in range(int(n_samples)):
            X = X0 + half * rng.uniform(-1.0, 1.0, 6)
            q, _, Jx, _ = _legs(P.a, P.b, X)
            if np.any(q <= lo) or np.any(q >= hi):
                continue
            th, ps = X[4], X[5]
            T = np.array([[math.cos(ps) * math.cos(th), -math.sin(ps), 0],
                          [math.sin(ps) * math.cos(th), math.cos(ps), 0], [-math.sin(th), 0, 1]])
            conds.append(cond(np.hstack([Jx[:, :3], Jx[:, 3:] @ T])))
        conds_a = np.array(conds) if conds else np.array([math.nan])
        lines.append(f"workspace conditioning cond([J_lin, J_ang / {r_b:.3f} m]): neutral {c0:.2f}; over "
                     f"{len(conds)} of {n_samples} poses in X0 +- [{half[0] * 1e3:.0f} mm x3, {math.degrees(half[3]):.1f} deg x3] "
                     f"(seed {seed}): min {np.nanmin(conds_a):.2f}, median {np.nanmedian(conds_a):.2f}, "
                     f"max {np.nanmax(conds_a):.2f}")
        data.update(cond_neutral=c0, cond_samples=len(conds), cond_min=float(np.nanmin(conds_a)),
                    cond_median=float(np.nanmedian(conds_a)), cond_max=float(np.nanmax(conds_a)))
        if not c0 < 1e3:
            problems.append(f"[geometry]: the geometry is (near) singular at the neutral pose (condition number {c0:.3g})")
        elif conds and np.nanmax(conds_a) > 100.0:
            warns.append(f"workspace conditioning reaches {np.nanmax(conds_a):.0f} inside the sampled workspace")
        # valve flow
        qd_axes = np.abs(Jt[:, :3]) * v  # leg speeds for a unit translation along x, y, z
        Q_need = cyl.A1_m2 * qd_axes.max(axis=0)
        Q_rated = self._sections["valve"]["Q_rated_m3_s"]
        dpN = self._sections["valve"]["dp_rated_Pa"]
        Q_full = Q_rated * math.sqrt(max(cyl.p_supply_Pa - cyl.p_return_Pa, 0.0) / dpN)
        lpm = 60e3
        lines.append(f"valve flow for {v:g} m/s platform speed (worst leg): x {Q_need[0] * lpm:.1f}, "
                     f"y {Q_need[1] * lpm:.1f}, z {Q_need[2] * lpm:.1f} L/min; rated {Q_rated * lpm:.1f} L/min at "
                     f"{dpN / 1e6:g} MPa, fully open across the supply {Q_full * lpm:.1f} L/min")
        data.update(check_speed_m_s=v, flow_needed_m3_s=Q_need.tolist(), flow_rated_m3_s=Q_rated,
                    flow_full_open_m3_s=Q_full)
        if Q_need.max() > Q_full:
            warns.append(f"the valves cannot move the platform at {v:g} m/s: it needs "
                         f"{Q_need.max() * lpm:.1f} L/min per leg, the valve passes {Q_full * lpm:.1f} L/min fully open")
        ok = not problems
        lines.append("")
        for p_ in problems:
            lines.append(f"PROBLEM: {p_}")
        for w_ in warns:
            lines.append(f"warning: {w_}")
        lines.append("ok" if ok else "NOT OK")
        return RigCheck(ok, problems, warns, data, "\n".join(lines))
