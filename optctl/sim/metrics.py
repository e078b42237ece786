"""Metrics shared by the experiments (names carry units; inputs in SI)."""

from __future__ import annotations

import numpy as np

from optctl.models.stewart import Platform

__all__ = ["rms", "peak", "task_errors", "settle_mask"]


def rms(x: np.ndarray) -> float:
    """Root mean square over every element."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def peak(x: np.ndarray) -> float:
    """Largest absolute value."""
    x = np.asarray(x, dtype=float)
    return float(np.max(np.abs(x))) if x.size else float("nan")


def settle_mask(t_s: np.ndarray, skip_s: float) -> np.ndarray:
    """Samples after an initial transient of ``skip_s`` seconds."""
    return np.asarray(t_s) >= skip_s


def task_errors(platform: Platform, Q_meas: np.ndarray, X_ref: np.ndarray, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Task-space errors from forward kinematics of the *measured* lengths.

    Returns ``(pos_err_m (N', 3), rot_err_rad (N', 3))``, every ``stride``-th sample;
    FK warm-starts from the reference pose of the same sample.
    """
    idx = np.arange(0, len(Q_meas), stride)
    pos, rot = [], []
    for k in idx:
        X, status, _ = platform.fk(Q_meas[k], X_ref[k], tol_m=1e-10, max_iter=20)
        if status < 0:
            X = np.full(6, np.nan)
        pos.append(X[:3] - X_ref[k, :3])
        rot.append(X[3:] - X_ref[k, 3:])
    return np.array(pos), np.array(rot)
