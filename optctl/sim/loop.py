r"""Closed-loop simulation: a plant, a controller, a reference, the divergence guard.

The loop is the same for every platform:

.. code-block:: text

    for k in 0..N-1:
        y_k, s_{k+1}  = plant.measure(x_k, s_k, rng)      # sensors: noise, quantisation, LPF
        u_k, c_{k+1}, info = controller.step(c_k, y_{k-d}, r_k, p)   # d = 0 or 1 sample delay
        x_{k+1}       = plant.advance(x_k, u_k, w_k)      # zero-order hold over one period

The controller only ever sees ``y`` (what a real controller measures); the true state
is logged through ``plant.truth`` for metrics. A non-finite state or a limit reported
by ``plant.check`` stops that run, marks it diverged and says when and what.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Callable

import numpy as np

from optctl.protocol import Controller
from optctl.runtime import BACKENDS, CONTROLLER_BACKEND, controller_for_run
from optctl.sim.fused import simulate_fused, supports_fusion
from optctl.sim.trace import Trace

# CONTROLLER_BACKEND and BACKENDS live in optctl.runtime (the switch every layer may
# read); they stay importable from here for existing callers.
__all__ = ["Plant", "Trace", "simulate", "CONTROLLER_BACKEND", "BACKENDS"]


class Plant(ABC):
    """A simulated plant advanced one control period at a time.

    Attributes
    ----------
    dt_s : float
        Control period [s]; :meth:`advance` integrates over exactly this span.
    nu, nw : int
        Command and disturbance dimensions.
    """

    dt_s: float
    nu: int
    nw: int

    @abstractmethod
    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """True initial plant state."""

    @abstractmethod
    def initial_sensor_state(self, x0: np.ndarray) -> np.ndarray:
        """Initial state of the sensor model (filters, delay lines)."""

    @abstractmethod
    def advance(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """True state after one control period with ``u`` held (ZOH) and disturbance ``w``."""

    @abstractmethod
    def measure(
        self, x: np.ndarray, s: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """What the controller's sensors read at state ``x``: ``(y, s_next)``."""

    @abstractmethod
    def truth(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """True signals to log (never given to the controller)."""

    def check(self, x: np.ndarray) -> str | None:
        """``None`` if ``x`` is physical, else what left the envelope."""
        if not np.all(np.isfinite(x)):
            return "non-finite plant state"
        return None


def simulate(
    plant: Plant,
    controller: Controller,
    ref: np.ndarray,
    *,
    w: np.ndarray | None = None,
    seed: int = 0,
    params: np.ndarray | None = None,
    delay_samples: int = 0,
    x0: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
    time_controller: bool = False,
    fused: bool | None = None,
) -> Trace:
    """Run ``controller`` on ``plant`` along the reference samples ``ref``.

    Parameters
    ----------
    plant : Plant
    controller : Controller
        Its ``dt_s`` must equal the plant's control period.
    ref : ndarray, shape (N, nr)
        Reference sample for each control period.
    w : ndarray, shape (N, nw), optional
        Disturbance per period (zeros by default).
    seed : int
        Seeds the sensor-noise generator (and the plant's initial state draw).
    delay_samples : {0, 1}
        Measurement delay in control samples.
    time_controller : bool
        Record the wall time of every controller step (``Trace.step_s``).
    fused : bool, optional
        Run plant, sensors and law as one compiled loop (:mod:`optctl.sim.fused`);
        default: whenever the law declares its step to be its CasADi function
        (:attr:`~optctl.protocol.Controller.fusable`), the plant supports it and
        controller timing is off. Results are the same either way. A law that is not
        fusable (e.g. an embedded-OSQP MPC law) always runs its own ``step``.

    Notes
    -----
    The controller backend in force (:mod:`optctl.runtime`, ``optctl run --backend``)
    may replace a CasADi law by its generated C package; nothing else ever replaces a
    law's step.

    Returns
    -------
    Trace
        Signals up to the end, or up to the divergence point.
    """
    import time

    if abs(controller.dt_s - plant.dt_s) > 1e-12:
        raise ValueError(
            f"controller {controller.name} runs at {controller.dt_s} s but the plant at {plant.dt_s} s"
        )
    run = controller_for_run(controller)
    if run is not controller:
        controller, fused = run, False  # the backend's form runs its own step
    can_fuse = supports_fusion(plant, controller) and not time_controller
    if fused is None:
        fused = can_fuse
    if fused:
        if not can_fuse:
            why = ("its step is not its CasADi function (fusable = False)"
                   if not getattr(controller, "fusable", False) else "the plant has no fused period map"
                   if not hasattr(plant, "fused_period") else "controller timing is on")
            raise ValueError(f"plant {type(plant).__name__} cannot fuse controller {controller.name}: {why}")
        return simulate_fused(
            plant, controller, ref, w=w, seed=seed, params=params, delay_samples=delay_samples,
            x0=x0, progress=progress,
        )
    rng = np.random.default_rng(seed)
    ref = np.atleast_2d(np.asarray(ref, dtype=float))
    N = ref.shape[0]
    if w is None:
        w = np.zeros((N, plant.nw))
    x = plant.initial_state(rng) if x0 is None else np.array(x0, dtype=float)
    s = plant.initial_sensor_state(x)
    y, s = plant.measure(x, s, rng)
    y_prev = y
    c = controller.initial_state(y)
    p = controller.default_params() if params is None else params
    ys, us, sts, dgs, tr, times = [], [], [], [], [], []
    diverged, message = False, ""
    k = 0
    for k in range(N):
        if k > 0:
            y_prev = y
            y, s = plant.measure(x, s, rng)
        y_ctrl = y_prev if delay_samples else y
        if time_controller:
            t0 = time.perf_counter()
            u, c, info = controller.step(c, y_ctrl, ref[k], p)
            times.append(time.perf_counter() - t0)
        else:
            u, c, info = controller.step(c, y_ctrl, ref[k], p)
        ys.append(y)
        us.append(u)
        sts.append(info.status)
        dgs.append(info.diag)
        tr.append(plant.truth(x))
        x = plant.advance(x, u, w[k])
        why = plant.check(x)
        if why is not None:
            diverged = True
            message = f"diverged at t = {(k + 1) * plant.dt_s:.3f} s: {why}"
            break
        if progress is not None and k % 100 == 0:
            progress(k / N)
    n = len(ys)
    truth = {key: np.array([d[key] for d in tr]) for key in (tr[0] if tr else {})}
    return Trace(
        t_s=np.arange(n) * plant.dt_s,
        y=np.array(ys),
        u=np.array(us),
        ref=ref[:n],
        status=np.array(sts, dtype=int),
        diag=np.array(dgs),
        truth=truth,
        diverged=diverged,
        message=message,
        step_s=np.array(times),
    )
