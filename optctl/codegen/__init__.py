"""C code generation, cached compilation and loading of CasADi functions."""

from __future__ import annotations

from optctl._lazy import lazy_exports

from optctl.codegen.build import CompiledFunction, compile_function, find_compiler

_WHERE = {  # public name -> the submodule defining it (imported on first use)
    "CompiledFunction": "build", "compile_function": "build", "build_cached_library": "build", "find_compiler": "build", "cache_dir": "build",
    "BuildInfo": "build",
    "GENERATOR_VERSION": "package", "E_ARG": "package", "CHECKSUMS": "package", "generate_package": "package",
    "package_files": "package", "package_hash": "package", "record_trajectory": "package",
    "synthetic_trajectory": "package", "list_targets": "package",
    "generate": "package",
    "allocation_law": "alloc_law", "alloc_trajectory": "alloc_law", "home_jacobian": "alloc_law",
    "ALLOC_DT_S": "alloc_law",
    "STALE_TMP_S": "cache", "cache_subdir": "cache", "compiler_identity": "cache", "sidecar_path": "cache",
    "verified": "cache", "publish_file": "cache", "publish_text": "cache", "read_verified_text": "cache",
    "private_build_dir": "cache", "check_library": "cache", "warn_cache": "cache",
    "sanitize_prefix": "csource", "strip_unused_stdio": "csource",
    "OSQPMPCLaw": "mpc_law", "osqp_mpc_law": "mpc_law", "cascade_mpc_law": "mpc_law", "mpc_targets": "mpc_law",
    "DEFAULT_RHO": "mpc_law", "pre_post_core_c": "csource",
    "EMBEDDED_SETTINGS": "mpc_osqp", "record_qp_sequence": "mpc_osqp", "embedded_rho": "mpc_osqp",
    "generate_mpc_qp": "mpc_osqp", "EmbeddedQP": "mpc_osqp", "platform_mpc": "mpc_osqp",
    "platform_mpc_kwargs": "mpc_osqp", "use_embedded": "mpc_osqp", "generate_qp_matrices": "mpc_osqp",
    "alloc_qp_sequence": "mpc_osqp", "STATUS": "mpc_osqp", "status_code": "mpc_osqp", "write_sequence": "mpc_osqp",
    "fuzz_mpc_qp": "mpc_osqp", "fuzz_mpc_target": "mpc_osqp", "osqp_global_symbols": "mpc_osqp",
    "CController": "sil", "build_shared": "sil", "sil_controller": "sil", "controller_for_backend": "sil",
    "Target": "targets", "register": "targets", "trajectory_for": "targets", "rig_legs": "targets",
    "TIED_TO": "targets", "DISCOVERY_PACKAGES": "targets", "DISCOVERY_MODULES": "targets",
    "platform_closed_loop": "trajectories", "platform_estimator_inputs": "trajectories",
    "platform_compliant_inputs": "trajectories", "planar_circle": "trajectories",
    "planar_closed_loop": "trajectories", "masked_mpc_closed_loop": "trajectories",
    "basic_partition": "alloc_fast",
    "fast_qp_graph": "alloc_fast",
    "fast_qp_mx": "alloc_fast",
    "fast_qp_function": "alloc_fast",
    "FAST_N_ITER": "alloc_fast",
    "RIG_AWARE": "mpc_law",
    "CondensedQP": "mpc_dense", "condense_qp": "mpc_dense", "dense_qp_c_source": "mpc_dense",
    "DenseMPCLaw": "mpc_dense", "dense_mpc_law": "mpc_dense", "DEFAULT_CAP": "mpc_dense", "DQP_STATUS": "mpc_dense",
    "DEFAULT_BUDGET": "mpc_dense",
    "stress_closed_loop": "mpc_dense",
    "DenseRTILaw": "nmpc_dense", "dense_rti_law": "nmpc_dense", "nmpc_rti_target": "nmpc_dense",
    "DEFAULT_RTI_CAP": "nmpc_dense",
    "AllocationLaw": "alloc_law", "fast_core_c": "alloc_fast",
}

#: The C template text modules (``optctl.codegen.templates``, ``.mpc_osqp_templates``)
#: are read by the generators, not by users; their names (``MAKEFILE`` in both) stay there.
__all__ = list(_WHERE)


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
