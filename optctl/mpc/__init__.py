"""MPC variants built on the same CasADi models; each a step-protocol law.

- :class:`LinearMPC` — masked outer-loop model (force inner loop closed), sparse QP.
- :class:`CrossCoupledMPC` — seed-000 synchronisation error in the stage cost.
- :class:`OffsetFreeMPC` — a disturbance estimate in the prediction model.
- :class:`HydraulicNMPC` — valve-commanded cylinder, real-time iteration.
- :class:`AllocationAwareMPC` — redundant actuator forces as decision variables.
- :func:`linear_mpc_for_rig`, :func:`leg_mpc_kwargs` — the one public recipe of the
  force-commanding linear MPCs (experiments and codegen), :mod:`optctl.mpc.builders`.

Imports are lazy so ``import optctl.mpc`` stays cheap.
"""

from __future__ import annotations

__all__ = ["LinearMPC", "CrossCoupledMPC", "OffsetFreeMPC", "HydraulicNMPC", "AllocationAwareMPC",
           "linear_mpc_for_rig", "leg_mpc_kwargs", "LinearMPCDesign"]

_WHERE = {
    "LinearMPC": "optctl.mpc.linear",
    "AllocationAwareMPC": "optctl.mpc.linear",
    "CrossCoupledMPC": "optctl.mpc.crosscoupled",
    "OffsetFreeMPC": "optctl.mpc.offset_free",
    "HydraulicNMPC": "optctl.mpc.nonlinear",
    "linear_mpc_for_rig": "optctl.mpc.builders",
    "leg_mpc_kwargs": "optctl.mpc.builders",
    "LinearMPCDesign": "optctl.mpc.builders",
}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(name)
