"""Closed-loop simulation: plants, sensors, the loop and metrics."""

from __future__ import annotations

from optctl._lazy import lazy_exports

from optctl.sim.faults import Fault, FaultyPlant
from optctl.sim.loop import Plant, Trace, simulate

_WHERE = {  # public name -> the submodule defining it (imported on first use)
    "Plant": "loop", "Trace": "loop", "simulate": "loop", "CONTROLLER_BACKEND": "loop", "BACKENDS": "loop",
    "ContactPlant": "contact_plant", "TestRigPlant": "contact_plant", "DockingPlant": "contact_plant",
    "build_contact_functions": "contact_plant",
    "FAULT_KINDS": "faults", "SENSOR_FAULTS": "faults", "PLANT_FAULTS": "faults", "Fault": "faults",
    "FaultyPlant": "faults",
    "simulate_fused": "fused", "supports_fusion": "fused", "period_digest": "fused",
    "MismatchSpec": "hydraulic_platform", "HydraulicPlatformPlant": "hydraulic_platform",
    "PlantImperfections": "hydraulic_platform", "build_plant_functions": "hydraulic_platform",
    "platform_rates": "hydraulic_platform", "rk4_period_function": "hydraulic_platform",
    "true_platform": "hydraulic_platform", "THETA_CYLINDER_FIELDS": "hydraulic_platform",
    "plant_theta": "hydraulic_platform", "theta_size": "hydraulic_platform",
    "imperfect_command_path": "hydraulic_platform",
    "rms": "metrics", "peak": "metrics", "task_errors": "metrics", "settle_mask": "metrics",
    "PlanarPlant": "planar_plant", "plant_step_function": "planar_plant",
    "SineAxis": "reference", "sine_pose_trajectory": "reference", "joint_reference": "reference",
    "joint_reference_function": "reference",
    "realistic_step_function": "planar_plant",
    "IMPERFECTIONS": "planar_plant",
    "stribeck_friction": "planar_plant",
}

__all__ = list(_WHERE)


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
