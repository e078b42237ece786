"""MPC variants built on the same CasADi models; each a step-protocol law.

- :class:`LinearMPC` — masked outer-loop model (force inner loop closed), sparse QP.
- :class:`CrossCoupledMPC` — seed-000 synchronisation error in the stage cost.
- :class:`OffsetFreeMPC` — a disturbance estimate in the prediction model.
- :class:`HydraulicNMPC` — valve-commanded cylinder, real-time iteration.
- :class:`AllocationAwareMPC` — redundant actuator forces as decision variables.

Imports are lazy so ``import optctl.mpc`` stays cheap.
"""

from __future__ import annotations

__all__ = ["LinearMPC", "CrossCoupledMPC", "OffsetFreeMPC", "HydraulicNMPC", "AllocationAwareMPC"]

_WHERE = {
    "LinearMPC": "optctl.mpc.linear",
    "AllocationAwareMPC": "optctl.mpc.linear",
    "CrossCoupledMPC": "optctl.mpc.crosscoupled",
    "OffsetFreeMPC": "optctl.mpc.offset_free",
    "HydraulicNMPC": "optctl.mpc.nonlinear",
}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(name)
