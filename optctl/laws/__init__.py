"""Analytic control laws, one module per law family; each a step-protocol law.

Every public name of the submodules is importable from here
(``from optctl.laws import build_cascade_law, compose``); the submodule is imported
on first use, so ``import optctl.laws`` stays cheap. :func:`compose` chains
estimator, outer loop and inner loop laws into one law (:mod:`optctl.laws.composition`).
"""

from __future__ import annotations

from optctl._lazy import lazy_exports

_WHERE = {  # public name -> the submodule defining it (imported on first use)
    "TRACKING_PARAM_NAMES": "slotine_li", "build_tracking_law": "slotine_li",
    "force_limits": "cascade", "g_floor": "cascade", "inner_loop_expr": "cascade", "sliding_outer_expr": "cascade",
    "OuterLoop": "cascade", "sliding_outer": "cascade", "CASCADE_PARAMS": "cascade",
    "build_cascade_law_n": "cascade", "build_cascade_law": "cascade", "default_design_mass_kg": "cascade",
    "build_pose_cascade_law": "cascade", "build_outer_force_law": "cascade",
    "AJS_PARAM_NAMES": "ajs", "JOINT_REF_NAMES": "ajs", "build_ajs_law": "ajs", "build_joint_law": "ajs",
    "joint_frontend": "ajs", "velocity_expr": "ajs", "frontend_init": "ajs", "finish_torque": "ajs",
    "p_ff_law": "baselines", "p_ff_params": "baselines", "pid_law": "baselines", "pid_baseline_params": "baselines",
    "JointGainLaw": "baselines", "LEG_GAINS": "baselines", "joint_gain_names": "baselines",
    "build_cascade_qp_law": "cascade_qp_law", "cascade_qp_law_from_controller": "cascade_qp_law",
    "CASCADE_QP_DT_S": "cascade_qp_law",
    "flow_load_gain": "compliant", "flow_load_gain_function": "compliant", "load_pressure": "compliant",
    "ParallelForceGains": "compliant", "HybridImpedanceGains": "compliant", "parallel_force_law": "compliant",
    "hybrid_impedance_law": "compliant",
    "compose": "composition", "cascade_stages": "composition",
    "CC_PARAM_NAMES": "crosscoupled", "APD_PARAM_NAMES": "crosscoupled", "TASK_REF_NAMES": "crosscoupled",
    "build_crosscoupled_law": "crosscoupled", "build_apd_law": "crosscoupled", "contour_projector": "crosscoupled",
    "P_NAMES": "docking_sequencer", "X_NAMES": "docking_sequencer", "Y_NAMES": "docking_sequencer",
    "U_NAMES": "docking_sequencer", "DIAG_NAMES": "docking_sequencer", "sequencer_casadi_law": "docking_sequencer",
    "docking_controller_law": "docking_sequencer", "params_vector": "docking_sequencer",
    "scripted_docking_trajectory": "docking_sequencer", "CODEGEN_TARGETS": "docking_sequencer",
    "MPC_ALLOC_WEIGHTS": "mpc_alloc", "MPCAllocController": "mpc_alloc", "internal_force_weight": "mpc_alloc",
    "estimator_function": "mpc_cascade", "inner_loop_function": "mpc_cascade", "MPCForceCascade": "mpc_cascade",
    "PerLegNMPC": "mpc_cascade", "valve_velocity_limits": "mpc_cascade",
    "joint_pid_law": "pid",
    "HYBRID_PARAMS": "shaking_table", "CASCADE_QP_PARAMS": "shaking_table", "fk_iterations_expr": "shaking_table",
    "nominal_leg_speed": "shaking_table", "home_null_basis": "shaking_table", "reference_layout": "shaking_table",
    "build_hybrid_law": "shaking_table", "hybrid_params": "shaking_table", "CascadeQPController": "shaking_table",
    "cyclic_laplacian": "synchronous", "sync_matrices": "synchronous", "coupled_error": "synchronous",
    "coupled_error_function": "synchronous", "SyncGains": "synchronous", "PAPER_GAINS": "synchronous",
    "joint_reference_function": "synchronous", "outer_force_expr": "synchronous",
    "outer_force_function": "synchronous", "sync_error_length": "synchronous", "SYNC_CASCADE_PARAMS": "synchronous",
    "build_sync_cascade_law": "synchronous",
    "TRACKING_I_PARAM_NAMES": "ajs",
    "JOINT_LAW_PARAMS": "ajs",
    "CC_KINDS": "crosscoupled",
    "build_tracking_i_law": "slotine_li",
    "p_ff_dir_law": "pff_directional", "p_ff_dir_params": "pff_directional", "PFF_DIR_GAINS": "pff_directional",
}

__all__ = list(_WHERE)


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
