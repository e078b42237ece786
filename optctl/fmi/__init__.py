"""FMI export: generated controllers and the simulated rig as co-simulation FMUs.

* :func:`build_controller_fmu` -- any codegen target, wrapped around its generated C
  package (:mod:`optctl.fmi.controller`);
* :func:`build_plant_fmu` -- the simulated hydraulic platform with its sensors
  (:mod:`optctl.fmi.plant`).

FMI 2.0 and 3.0 co-simulation, linux64 binary and sources inside; the FMI headers are
the ones shipped with FMPy (``pip install 'optctl[fmi]'``). See ``docs/fmu.md``.
"""

from optctl.fmi.controller import build_controller_fmu, package_replay, replay_data

__all__ = ["build_controller_fmu", "build_plant_fmu", "package_replay", "replay_data"]


def build_plant_fmu(*args, **kwargs):
    """See :func:`optctl.fmi.plant.build_plant_fmu` (imported lazily: it builds CasADi models)."""
    from optctl.fmi.plant import build_plant_fmu as _b

    return _b(*args, **kwargs)
