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

from optctl._lazy import lazy_exports

_WHERE = {  # public name -> the submodule defining it (imported on first use)
    "discretise": "linear", "masked_actuator_model": "linear", "force_limits": "linear", "LinearMPC": "linear",
    "QP_STATUS_CODE": "linear", "allocation_aware_model": "linear", "AllocationAwareMPC": "linear",
    "QPCasadiLaw": "linear", "joint_space_masked_model": "linear",
    "leg_mpc_kwargs": "builders", "linear_mpc_for_rig": "builders", "LinearMPCDesign": "builders",
    "VARIANTS": "builders",
    "CrossCoupledMPC": "crosscoupled",
    "NMPCWeights": "nonlinear", "cylinder_ode": "nonlinear", "rk4_map": "nonlinear", "HydraulicNMPC": "nonlinear",
    "CODEGEN_TARGETS": "nonlinear", "nmpc_rti_target": "nonlinear", "nmpc_cylinder_trajectory": "nonlinear",
    "nmpc_rti_design": "nonlinear", "nmpc_stress_trajectory": "nonlinear",
    "OffsetFreeMPC": "offset_free",
    "QPResult": "qp", "MPCQP": "qp", "DEFAULT_OSQP_SETTINGS": "qp",
}

__all__ = list(_WHERE)


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
