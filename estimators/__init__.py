"""State and disturbance estimators (installed as :mod:`optctl.estimators`).

Every estimator follows the step protocol of :mod:`optctl.protocol`:
``step(state, measurement, reference, params) -> (estimate, new_state, info)``.
"""

from __future__ import annotations

__all__: list[str] = []
