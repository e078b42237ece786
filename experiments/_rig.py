r"""Running an experiment on a user's rig (issue 13): kind check, rig-relative references, gains.

Every experiment that accepts ``rig=`` (``optctl run NAME --rig FILE``) uses these
helpers, so the rules are the same everywhere:

- **Kind**: an experiment declares ``rig_legs`` (6 or 8); a rig with another number
  of legs is refused with an :class:`~optctl.exceptions.ExperimentError` naming both.
- **References relative to the rig** (:func:`reference_scale`): each experiment's
  reference is the one designed on its built-in rig (``zju6dof`` or
  ``shaking_table``), about the rig's own neutral pose, with every amplitude scaled by

  .. math::

      s = \min\Big(\frac{m}{m_b},\ \frac{v}{v_b}\Big),

  where :math:`m` is the smallest stroke margin of any leg at the neutral pose
  (distance of the neutral leg length to the nearer end of the stroke) and :math:`v`
  the smaller of the extending / retracting steady leg speeds at full valve opening
  against the mean static leg load (orifice law at the rig's rated valve flow and
  supply pressure, :func:`optctl.laws.mpc_cascade.valve_velocity_limits`); the
  subscript :math:`b` marks the same quantity on the built-in rig. Rotation
  amplitudes are further multiplied by :math:`r_b / r` (mean platform-joint radius),
  so a rotation moves the legs as far, relative to their margin, as on the built-in
  rig. Frequencies, phases and fade-ins are kept. Thus the reference uses the same
  fraction of the stroke margin and at most the same fraction of the valve's speed
  as on the built-in rig (a feasible reference stays feasible; the deliberately
  saturating one of ``compare-analytic-mpc`` keeps at most its overspeed ratio). On
  the built-in rig :math:`s = 1` exactly and the reference is today's, bit for bit
  (``tests/test_experiments_on_rig.py``).
- **Gains**: gains saved in the package, or the experiment's per-run tuning on the
  built-in rig, stay as they are there; on any other rig (or with ``retune``) the
  experiment tunes by its recorded procedure and caches the result by the rig's
  content hash (:func:`optctl.tuning.tuned_gains`); ``settings.json`` records the
  gains, where they came from (package / cache / tuned) and the rig's name and hash.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from optctl.exceptions import ExperimentError
from optctl.sim.reference import SineAxis

__all__ = [
    "check_rig",
    "is_package_rig",
    "RigScale",
    "reference_scale",
    "scale_axes",
    "rig_record",
    "builtin_platform",
    "rig_measures",
    "gains_for",
]


@functools.lru_cache(maxsize=4)
def builtin_platform(name: str):
    """The design :class:`~optctl.models.stewart.Platform` of a built-in parameter file."""
    from optctl.models.stewart import load_platform

    return load_platform(name)


def check_rig(experiment: str, rig_legs: int, rig: Any) -> None:
    """Refuse a rig whose number of legs does not fit the experiment (``None`` = built-in)."""
    if rig is None:
        return
    n = int(rig.n_legs)
    if n != int(rig_legs):
        raise ExperimentError(
            f"{experiment} runs on {rig_legs}-leg rigs, but rig {rig.name!r} ({rig.source}) has {n} legs: "
            f"use a {rig_legs}-leg rig file, or an experiment for {n}-leg rigs (`optctl list`)"
        )


def is_package_rig(rig: Any, builtin: str) -> bool:
    """True for ``None`` and for the unmodified built-in rig ``builtin``."""
    return rig is None or (bool(rig.is_builtin) and rig.builtin_name == builtin)


def rig_record(rig: Any, builtin: str) -> dict[str, Any]:
    """``{"name", "source", "content_hash", "is_builtin"}`` of the rig an experiment ran on."""
    if rig is None:
        return {"name": builtin, "source": f"built-in {builtin}", "content_hash": None, "is_builtin": True}
    return {"name": str(rig.name), "source": str(rig.source), "content_hash": str(rig.content_hash),
            "is_builtin": bool(rig.is_builtin)}


def rig_measures(platform) -> tuple[float, float, float]:
    """``(margin_m, v_full_m_s, radius_m)`` of a design platform (see the module docstring)."""
    from optctl.laws.mpc_cascade import valve_velocity_limits

    p = platform.params
    q_n = np.asarray(platform.lengths(platform.X0), float).ravel()
    margin = float(np.min(np.minimum(q_n - p.q_min_m, p.q_min_m + p.stroke_m - q_n)))
    F = np.asarray(platform.static_leg_forces(platform.X0), float)
    v_ext, v_ret = valve_velocity_limits(platform.cylinder, float(np.mean(F)))
    radius = float(np.mean(np.linalg.norm(np.asarray(p.b, float)[:, :2], axis=1)))
    return margin, float(min(v_ext, v_ret)), radius


@dataclass(frozen=True)
class RigScale:
    """Amplitude scale of a rig-relative reference (module docstring)."""

    translation: float
    rotation: float
    builtin: str
    margin_m: float
    margin_builtin_m: float
    v_full_m_s: float
    v_full_builtin_m_s: float
    radius_m: float
    radius_builtin_m: float

    @property
    def identity(self) -> bool:
        return self.translation == 1.0 and self.rotation == 1.0

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "rule": "s = min(margin / margin_builtin, v_full / v_full_builtin); rotations x "
                                         "s * radius_builtin / radius"}


def reference_scale(rig: Any, builtin: str, design=None) -> RigScale:
    """:class:`RigScale` of ``rig`` (its design platform ``design``) against ``builtin``."""
    mb, vb, rb = rig_measures(builtin_platform(builtin))
    if is_package_rig(rig, builtin):
        return RigScale(1.0, 1.0, builtin, mb, mb, vb, vb, rb, rb)
    d = rig.platform() if design is None else design
    m, v, r = rig_measures(d)
    if not (m > 0 and v > 0 and r > 0):
        raise ExperimentError(
            f"rig {rig.name!r} ({rig.source}): no room for a reference (stroke margin at neutral {m:.4f} m, "
            f"full-opening leg speed {v:.4f} m/s, platform joint radius {r:.4f} m; all must be > 0): "
            "put the neutral pose inside the stroke ([geometry] h0_m, q_min_m, [cylinder] stroke_m)"
        )
    s = min(m / mb, v / vb)
    return RigScale(s, s * rb / r, builtin, m, mb, v, vb, r, rb)


def scale_axes(axes: Sequence[SineAxis], scale: RigScale) -> tuple[SineAxis, ...]:
    """``axes`` with translations x ``scale.translation`` and rotations x ``scale.rotation``
    (the very objects when the scale is the identity)."""
    if scale.identity:
        return tuple(axes)
    return tuple(SineAxis(a.axis, a.A * (scale.translation if a.axis < 3 else scale.rotation), a.f, a.phase)
                 for a in axes)


def gains_for(
    experiment: str,
    controller: str,
    rig: Any,
    builtin: str,
    *,
    retune: bool,
    package: Callable[[], Mapping[str, float]] | None,
    procedure: Mapping[str, Any],
    tune: Callable[[Callable[[int, int], None]], Any],
    expected: Sequence[str],
    progress=None,
):
    """Gains of ``controller``: the package's on the built-in rig, else tuned and cached.

    Parameters
    ----------
    package : callable or None
        Returns the package gains (built-in rig, no ``retune``); ``None``: there are
        none, so the procedure runs (and is cached) on every rig.
    procedure : mapping
        What defines the search (hashed into the cache file name).
    tune : callable
        ``tune(on_evaluation) -> TuningResult`` running the recorded procedure.
    progress : optctl.runner.Progress, optional
        Shows the tuning's evaluations (fraction of the procedure's upper bound).

    Returns
    -------
    optctl.tuning.CachedGains
    """
    from optctl.tuning import CachedGains, tuned_gains

    if package is not None and is_package_rig(rig, builtin) and not retune:
        return CachedGains({k: float(v) for k, v in package().items()}, "package")
    if rig is None:
        from optctl.rig import Rig

        rig = Rig.builtin(builtin)
    label = f"{controller} (tuning)"

    def run_tuning():
        if progress is not None:
            progress.start(label)
        res = tune(None if progress is None else lambda k, bound: progress.update(min(k / max(bound, 1), 0.999)))
        if progress is not None:
            progress.done()
        return res

    return tuned_gains(experiment, controller, rig, {"experiment": experiment, "controller": controller, **procedure},
                       run_tuning, expected=expected, retune=retune)
