"""State and disturbance estimators (installed as :mod:`optctl.estimators`).

Every estimator follows the step protocol of :mod:`optctl.protocol`:
``step(state, measurement, reference, params) -> (estimate, new_state, info)``.
"""

from __future__ import annotations

from optctl._lazy import lazy_exports

_WHERE = {  # public name -> the submodule defining it (imported on first use)
    "lowpass_alpha": "differentiator", "lowpass_expr": "differentiator", "diff_lpf_expr": "differentiator",
    "build_differentiator_law": "differentiator",
    "dob_gains": "dob", "dob_expr": "dob", "build_dob_law": "dob",
    "const_accel_model": "kalman", "measurement_variance": "kalman", "steady_state_gain": "kalman",
    "kalman_expr": "kalman", "build_kalman_law": "kalman", "KalmanVelocityEstimator": "kalman",
}

__all__ = list(_WHERE)


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
