r"""A minimal fixed-step co-simulation master for optctl's FMUs (FMPy underneath).

:class:`Slave` opens one FMU (FMI 2.0 or 3.0, co-simulation) with FMPy and gives
name-based ``set/get/step``; :func:`closed_loop` connects a controller FMU to the plant
FMU exactly like :func:`optctl.sim.simulate`: per period ``k`` the plant's sample
``y_k`` goes to the controller, the controller steps (command ``u_k``), the command goes
to the plant, the plant steps (``x_{k+1}``, sample ``y_{k+1}``). A law that initialises
its state from the first measurement (``law.initial_state(y0)``, a Python function) gets
it through the controller FMU's ``x0.*`` parameters: pass ``x0_from_y0``.
"""

from __future__ import annotations

import os
import shutil
from typing import Callable, Sequence

import numpy as np

from optctl.exceptions import ConfigError

__all__ = ["Slave", "closed_loop"]


class Slave:
    """One co-simulation FMU instance, variables by name.

    Parameters
    ----------
    path : path
        The ``.fmu``.
    name : str
        Instance name.
    """

    def __init__(self, path: str | os.PathLike, name: str = "instance") -> None:
        try:
            from fmpy import extract, read_model_description
        except ImportError as e:
            raise ConfigError("the FMU master needs FMPy: pip install 'optctl[fmi]'") from e
        self.md = read_model_description(str(path))
        self.fmi = 3 if self.md.fmiVersion.startswith("3") else 2
        self._dir = extract(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.dt_s = float(self.md.defaultExperiment.stepSize)
        kw = dict(unzipDirectory=self._dir, modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        if self.fmi == 2:
            from fmpy.fmi2 import FMU2Slave

            self.fmu = FMU2Slave(guid=self.md.guid, **kw)
            self.fmu.instantiate()
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(guid=self.md.guid, **kw)  # FMPy keeps the FMI 3 token in .guid
            self.fmu.instantiate()
            self.fmu.enterInitializationMode(startTime=0.0)
        self.t = 0.0
        self._k = 0

    def vrs(self, names: Sequence[str]) -> list[int]:
        """Value references of ``names``."""
        try:
            return [self.vars[n].valueReference for n in names]
        except KeyError as e:
            raise ConfigError(f"FMU {self.md.modelName}: no variable {e.args[0]!r}") from None

    def names(self, prefix: str) -> list[str]:
        """Variable names starting with ``prefix``, in value-reference order."""
        return [v.name for v in self.md.modelVariables if v.name.startswith(prefix)]

    def set(self, names: Sequence[str], values) -> None:
        """Set Real/Float64 variables."""
        vals = [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]
        (self.fmu.setReal if self.fmi == 2 else self.fmu.setFloat64)(self.vrs(names), vals)

    def get(self, names: Sequence[str]) -> np.ndarray:
        """Get Real/Float64 variables."""
        return np.array((self.fmu.getReal if self.fmi == 2 else self.fmu.getFloat64)(self.vrs(names)), dtype=float)

    def set_int(self, names: Sequence[str], values) -> None:
        """Set Integer/Int32 variables."""
        (self.fmu.setInteger if self.fmi == 2 else self.fmu.setInt32)(self.vrs(names), [int(v) for v in values])

    def get_int(self, names: Sequence[str]) -> list[int]:
        """Get Integer/Int32 variables."""
        return list((self.fmu.getInteger if self.fmi == 2 else self.fmu.getInt32)(self.vrs(names)))

    def start(self) -> None:
        """Leave initialisation mode (parameters and ``x0`` are applied)."""
        self.fmu.exitInitializationMode()

    def step(self, periods: int = 1) -> None:
        """One ``doStep`` of ``periods`` communication steps (the time is ``k dt``, no drift)."""
        h = periods * self.dt_s
        self.fmu.doStep(currentCommunicationPoint=self._k * self.dt_s, communicationStepSize=h)
        self._k += periods
        self.t = self._k * self.dt_s

    def close(self) -> None:
        """Terminate and free the instance, remove the extracted folder."""
        try:
            self.fmu.terminate()
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self._dir, ignore_errors=True)


def closed_loop(controller_fmu, plant_fmu, ref: np.ndarray, *, noise_mode: int = 0, seed: int = 0,
                eps: np.ndarray | None = None, params: dict[str, float] | None = None,
                x0_from_y0: Callable[[np.ndarray], np.ndarray] | None = None,
                w: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Run controller FMU + plant FMU in a loop over the reference rows ``ref`` (N, nr).

    Parameters
    ----------
    noise_mode : {0, 1, 2}
        The plant FMU's ``noise_mode`` (0 off, 1 its seeded generator with
        ``noise_seed = seed``, 2 the samples ``eps`` (N, ny): row k is the noise of the
        sample at ``t_k``, as :func:`optctl.sim.simulate` draws it).
    params : dict, optional
        Controller parameters by name, set before initialisation.
    x0_from_y0 : callable, optional
        ``y0 -> x0`` for the controller's ``x0.*`` (e.g. ``law.initial_state``).
    w : (N, 6) optional
        External wrench on the platform.

    Returns
    -------
    dict
        ``y, u, diag (N, .), status (N,), truth (N, .)``: the sample, command, diagnostics
        and status of each period, the plant's true signals at ``t_k``.
    """
    ref = np.atleast_2d(np.asarray(ref, dtype=float))
    N = ref.shape[0]
    c = Slave(controller_fmu, "controller")
    p = Slave(plant_fmu, "plant")
    try:
        yn_c, rn, un, dn = c.names("y."), c.names("r."), c.names("u."), c.names("diag.")
        yn_p, tn = p.names("y."), p.names("truth.")
        if len(yn_c) != len(yn_p) or len(un) != len(p.names("u.")):
            raise ConfigError(f"controller ({len(yn_c)} measurements, {len(un)} commands) does not fit the "
                              f"plant ({len(yn_p)} sensors, {len(p.names('u.'))} valves)")
        if abs(c.dt_s - p.dt_s) > 1e-12:
            raise ConfigError(f"controller step {c.dt_s} s differs from the plant's {p.dt_s} s")
        epsn = p.names("eps.")
        p.set_int(["noise_mode", "noise_seed"], [noise_mode, seed])
        if noise_mode == 2:
            if eps is None or eps.shape != (N, len(epsn)):
                raise ConfigError(f"noise_mode 2 needs eps of shape ({N}, {len(epsn)})")
            p.set(epsn, eps[0])
        p.start()
        y0 = p.get(yn_p)
        if params:
            c.set(list(params), list(params.values()))
        if x0_from_y0 is not None:
            c.set(c.names("x0."), x0_from_y0(y0))
        c.start()
        Y, U, D, S, T = [], [], [], [], []
        for k in range(N):
            y = p.get(yn_p)
            T.append(p.get(tn))
            c.set(yn_c, y)
            c.set(rn, ref[k])
            c.step()
            u = c.get(un)
            Y.append(y)
            U.append(u)
            D.append(c.get(dn))
            S.append(c.get_int(["status"])[0])
            p.set(p.names("u."), u)
            if w is not None:
                p.set(p.names("w."), w[k])
            if noise_mode == 2 and k + 1 < N:
                p.set(epsn, eps[k + 1])
            p.step()
        return {"y": np.array(Y), "u": np.array(U), "diag": np.array(D), "status": np.array(S, dtype=int),
                "truth": np.array(T)}
    finally:
        c.close()
        p.close()
