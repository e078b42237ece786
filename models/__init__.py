"""Symbolic plant models (installed as :mod:`optctl.models`).

Each model is built once as CasADi ``Function`` objects that the simulator runs,
MPC differentiates and :mod:`optctl.codegen` emits as C. Parameter files live in
``optctl/models/params/*.toml`` and are validated on load by :mod:`optctl.models.config`.
"""

from __future__ import annotations

from optctl._lazy import lazy_exports

_WHERE = {  # public name -> the submodule defining it (imported on first use)
    "shaking_table_geometry": "alloc_geometry", "leg_jacobian": "alloc_geometry",
    "pose_trajectory": "alloc_geometry", "wrench_trajectory": "alloc_geometry", "tight_wrenches": "alloc_geometry",
    "Field": "config", "load_params": "config", "params_path": "config", "read_toml": "config",
    "validate": "config",
    "ENVIRONMENT_SCHEMA": "environment", "load_environment_params": "environment", "Environment": "environment",
    "SpringDamperConstraint": "environment", "ArticulatedLink": "environment", "DockingTarget": "environment",
    "rounded_triangle": "environment", "point_kinematics": "environment",
    "CylinderParams": "hydraulics", "CYLINDER_SCHEMA": "hydraulics", "load_cylinder": "hydraulics",
    "cylinder_from_sections": "hydraulics", "ssqrt": "hydraulics", "chamber_volumes": "hydraulics",
    "orifice_flows": "hydraulics", "valve_drops": "hydraulics", "bulk_modulus": "hydraulics",
    "pressure_rates": "hydraulics", "fluid_force": "hydraulics", "friction_force": "hydraulics",
    "valve_rates": "hydraulics", "inner_loop_fg": "hydraulics", "hydraulic_natural_frequency": "hydraulics",
    "equilibrium_pressures": "hydraulics",
    "IMPERFECTIONS_SCHEMA": "imperfections", "Imperfections": "imperfections", "LegImperfections": "imperfections",
    "imperfections_from_sections": "imperfections", "draw_leg_imperfections": "imperfections",
    "stribeck_friction": "imperfections", "shaped_opening": "imperfections", "play_operator": "imperfections",
    "dac": "imperfections", "pump_flow": "imperfections",
    "SCHEMA": "planar3rrr", "Planar3RRRParams": "planar3rrr", "Planar3RRR": "planar3rrr",
    "load_planar3rrr": "planar3rrr", "S_RING": "planar3rrr",
    "PLATFORM_SCHEMA": "stewart", "PlatformParams": "stewart", "Platform": "stewart", "load_platform": "stewart",
    "rotation_zyx": "stewart", "euler_rate_map": "stewart", "quat_to_rot": "stewart", "rot_to_euler_zyx": "stewart",
    "euler_to_quat": "stewart", "FK_OK": "stewart", "FK_MAX_ITER": "stewart", "FK_SINGULAR": "stewart",
    "FK_OTHER_MODE": "stewart", "FK_OUTSIDE": "stewart",
}

__all__ = list(_WHERE)


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
