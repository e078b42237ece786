r"""Fused closed loop: plant, sensors and a CasADi law in one compiled C loop.

When the controller is a :class:`~optctl.protocol.CasadiLaw`, the whole control
period — sensor model, law step, ``n_sub`` RK4 plant substeps — is one CasADi
function, and ``mapaccum`` chains ``chunk`` periods into a single compiled call. The
loop in Python then runs once per chunk instead of once per sample, which is what
makes tuning searches and long runs cheap (see ``optctl bench sim``).

The fused loop computes exactly what :func:`optctl.sim.loop.simulate` computes: the
same sensor noise stream (pre-drawn from the same seeded generator in the same
order), the same law, the same plant map; ``tests/test_fused.py`` checks both paths
agree to 1e-9. Divergence is detected per sample from the logged plant outputs, so a
run stops at the same sample with the same message.

A plant supports fusion by providing ``fused_period(law) -> casadi.Function`` with
inputs ``(xp, s, c, yprev, r, eps, w, p)`` and outputs
``(xp_next, s_next, c_next, y_ctrl, u, status, diag, truth_vec)``, plus
``truth_from_vector``, ``check_vector`` and ``raw_noise_dim``.
"""

from __future__ import annotations

from typing import Callable

import casadi as ca
import numpy as np

from optctl.codegen.build import compile_function
from optctl.protocol import CasadiLaw

__all__ = ["simulate_fused", "supports_fusion"]

_CHUNK_CACHE: dict[tuple, object] = {}


def supports_fusion(plant, controller) -> bool:
    return isinstance(controller, CasadiLaw) and hasattr(plant, "fused_period")


def _chunk_function(plant, law: CasadiLaw, chunk: int, delay: int):
    key = (id(plant), id(law.function), chunk, delay)
    if key not in _CHUNK_CACHE:
        per = plant.fused_period(law, delay)
        acc = per.mapaccum(f"{per.name()}_x{chunk}", chunk, 4)
        _CHUNK_CACHE[key] = compile_function(acc)
    return _CHUNK_CACHE[key]


def simulate_fused(
    plant,
    law: CasadiLaw,
    ref: np.ndarray,
    *,
    w: np.ndarray | None = None,
    seed: int = 0,
    params: np.ndarray | None = None,
    delay_samples: int = 0,
    x0: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
    chunk: int = 250,
):
    """Same contract as :func:`optctl.sim.loop.simulate`, one compiled call per chunk."""
    from optctl.sim.loop import Trace

    rng = np.random.default_rng(seed)
    ref = np.atleast_2d(np.asarray(ref, dtype=float))
    N = ref.shape[0]
    w = np.zeros((N, plant.nw)) if w is None else np.asarray(w, dtype=float)
    x = plant.initial_state(rng) if x0 is None else np.array(x0, dtype=float)
    ny = plant.raw_noise_dim
    eps = rng.standard_normal((N, ny))  # same stream and order as one draw per measure()
    s = plant.initial_sensor_state(x)
    y0 = plant.alpha * s + (1 - plant.alpha) * plant.quantise(plant.raw_measure(x) + plant.noise_sd * eps[0])
    c = law.initial_state(y0)
    p = law.default_params() if params is None else np.asarray(params, dtype=float)
    f = _chunk_function(plant, law, chunk, delay_samples)
    yprev = y0.copy()
    pad = (-N) % chunk
    R = np.vstack([ref, np.repeat(ref[-1:], pad, axis=0)]).T
    E = np.vstack([eps, np.zeros((pad, ny))]).T
    W = np.vstack([w, np.zeros((pad, plant.nw))]).T
    P = np.repeat(p.reshape(-1, 1), chunk, axis=1)
    ys, us, sts, dgs, tv = [], [], [], [], []
    diverged, message, n_done = False, "", 0
    for k0 in range(0, N, chunk):
        sl = slice(k0, k0 + chunk)
        out = f(x, s, c, yprev, R[:, sl], E[:, sl], W[:, sl], P)
        # np.asarray: the CasADi-VM fallback (no C compiler) returns DMs
        xe, se, ce, ype, y_c, u, st, dg, tr = (np.asarray(o, dtype=float) for o in out)
        m = min(chunk, N - k0)
        bad = plant.check_vector(tr[:, :m])
        last = m if bad is None else bad[0]
        ys.append(y_c[:, :last])
        us.append(u[:, :last])
        sts.append(st[:, :last])
        dgs.append(dg[:, :last])
        tv.append(tr[:, :last])
        n_done += last
        if bad is not None:
            diverged = True
            # sample k0+last is the first bad state: like the Python loop, keep the
            # samples before it and report the time it was reached
            message = f"diverged at t = {(k0 + last) * plant.dt_s:.3f} s: {bad[1]}"
            break
        # accumulated outputs hold every step's state: continue from the last one
        x, s, c, yprev = (np.asarray(v)[:, m - 1].copy() for v in (xe, se, ce, ype))
        if progress is not None:
            progress(min(1.0, (k0 + chunk) / N))
    if not diverged:
        why = plant.check(x)
        if why is not None:
            diverged, message = True, f"diverged at t = {N * plant.dt_s:.3f} s: {why}"
    cat = lambda lst: np.hstack(lst).T if lst else np.zeros((0, 0))  # noqa: E731
    TV = cat(tv)
    truth = plant.truth_from_vector(TV)
    n = TV.shape[0]
    return Trace(
        t_s=np.arange(n) * plant.dt_s,
        y=cat(ys),
        u=cat(us),
        ref=ref[:n],
        status=cat(sts).reshape(-1).astype(int),
        diag=cat(dgs),
        truth=truth,
        diverged=diverged,
        message=message,
    )
