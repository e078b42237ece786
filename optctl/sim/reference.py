r"""References: task-space trajectories mapped to joint-space samples.

A pose trajectory :math:`X(t)` with its analytic rates maps to leg references by

.. math::

    q_d = \mathrm{IK}(X), \qquad \dot q_d = J(X)\dot X, \qquad
    \ddot q_d = J(X)\ddot X + \dot J(X, \dot X)\dot X,

evaluated by one CasADi function per platform (``jtimes`` gives :math:`\dot J \dot X`
exactly), mapped over all samples at once.
"""

from __future__ import annotations

import hashlib
from typing import Sequence

import casadi as ca
import numpy as np

from optctl.models.stewart import Platform

__all__ = ["SineAxis", "sine_pose_trajectory", "joint_reference", "joint_reference_function"]

_CACHE: dict[str, ca.Function] = {}
_CACHE_SIZE = 16


def joint_reference_function(platform: Platform) -> ca.Function:
    """``(X, Xd, Xdd) -> (q, qd, qdd)`` for ``platform``.

    Built once per platform *geometry*: the cache key is the SHA-256 of the serialized
    inverse kinematics ``platform.ik`` (the only thing the map depends on), never the
    object's identity, so a platform built later at a freed address gets its own map.
    """
    key = hashlib.sha256(platform.ik.serialize().encode()).hexdigest()
    f = _CACHE.get(key)
    if f is None:
        X, Xd, Xdd = ca.SX.sym("X", 6), ca.SX.sym("Xd", 6), ca.SX.sym("Xdd", 6)
        q = platform.ik(X)
        qd = ca.jtimes(q, X, Xd)
        qdd = ca.jtimes(q, X, Xdd) + ca.jtimes(qd, X, Xd)
        f = _CACHE[key] = ca.Function("joint_ref", [X, Xd, Xdd], [q, qd, qdd])
        while len(_CACHE) > _CACHE_SIZE:
            del _CACHE[next(iter(_CACHE))]
    return f


def joint_reference(platform: Platform, X: np.ndarray, Xd: np.ndarray, Xdd: np.ndarray) -> np.ndarray:
    """Leg references ``[q_d, qd_d, qdd_d]`` (N, 3n) of a pose trajectory (N, 6) each."""
    f = joint_reference_function(platform).map(len(X))
    q, qd, qdd = f(X.T, Xd.T, Xdd.T)
    return np.hstack([np.asarray(q).T, np.asarray(qd).T, np.asarray(qdd).T])


class SineAxis:
    """One pose coordinate ``X[axis] += A sin(2 pi f t + phase)`` [m or rad]."""

    def __init__(self, axis: int, amplitude: float, freq_hz: float, phase_rad: float = 0.0) -> None:
        self.axis, self.A, self.f, self.phase = int(axis), float(amplitude), float(freq_hz), float(phase_rad)


def sine_pose_trajectory(
    X0: np.ndarray, axes: Sequence[SineAxis], t_s: np.ndarray, ramp_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose, rate and acceleration (N, 6) of sinusoids about ``X0``.

    ``ramp_s > 0`` multiplies each sinusoid by a smooth :math:`\\sin^2` fade-in over
    that time (with its exact derivatives), so a run starts at rest.
    """
    N = len(t_s)
    X = np.tile(np.asarray(X0, dtype=float), (N, 1))
    Xd = np.zeros((N, 6))
    Xdd = np.zeros((N, 6))
    if ramp_s > 0:
        s = np.clip(t_s / ramp_s, 0.0, 1.0)
        inside = (t_s < ramp_s).astype(float)
        g = np.sin(0.5 * np.pi * s) ** 2
        gd = inside * (np.pi / (2 * ramp_s)) * np.sin(np.pi * s)
        gdd = inside * (np.pi**2 / (2 * ramp_s**2)) * np.cos(np.pi * s)
    else:
        g, gd, gdd = np.ones(N), np.zeros(N), np.zeros(N)
    for a in axes:
        w = 2 * np.pi * a.f
        ph = w * t_s + a.phase
        y, yd, ydd = a.A * np.sin(ph), a.A * w * np.cos(ph), -a.A * w * w * np.sin(ph)
        X[:, a.axis] += g * y
        Xd[:, a.axis] += gd * y + g * yd
        Xdd[:, a.axis] += gdd * y + 2 * gd * yd + g * ydd
    return X, Xd, Xdd
