"""State and disturbance estimators (installed as :mod:`optctl.estimators`).

Every estimator follows the step protocol of :mod:`optctl.protocol`:
``step(state, measurement, reference, params) -> (estimate, new_state, info)``.
"""

from __future__ import annotations

_WHERE = {  # public name -> the submodule defining it (imported on first use)
    "lowpass_alpha": "differentiator", "lowpass_expr": "differentiator", "diff_lpf_expr": "differentiator",
    "build_differentiator_law": "differentiator",
    "dob_gains": "dob", "dob_expr": "dob", "build_dob_law": "dob",
    "const_accel_model": "kalman", "measurement_variance": "kalman", "steady_state_gain": "kalman",
    "kalman_expr": "kalman", "build_kalman_law": "kalman", "KalmanVelocityEstimator": "kalman",
}

__all__ = list(_WHERE)


def __getattr__(name: str):
    # lazy: the submodule is imported on first use of one of its names (module __getattr__)
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
