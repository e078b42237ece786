"""Software in the loop on whole experiments: every CasADi law of an experiment runs
through its generated embedded C package (``backend="c"``, :mod:`optctl.codegen.sil`)
and the experiment's metrics equal the CasADi-backend run.

Shortened runs (``DURATION_S`` of each experiment, seed 0). Tolerance: 1e-6 relative
to each metric's magnitude (absolute 1e-12 for metrics that are zero). The C is the
same arithmetic as the CasADi law up to the order of floating-point operations (the
generated core is a CSE-merged SX expansion of the law), so the closed loops agree to
rounding amplified by the closed-loop dynamics over the run; 1e-6 leaves a wide
margin over what is measured while still catching any wrong sign, gain, index or
status (those change metrics by percent).

Controllers that are not ``CasadiLaw`` (QP allocators, OSQP MPC, composites) run in
Python under both backends, so they agree trivially; the test checks (by spying on
:func:`optctl.codegen.sil.sil_controller`) that controllers of each experiment really
ran as generated C.
"""

from __future__ import annotations

import math
import shutil

import pytest

from optctl.runner import registry, run_experiment

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="SIL needs a C compiler (gcc)")

#: experiment -> shortened duration [s]: past the 1 s reference fade-in (the metrics
#: window starts after it), short enough to keep this file under a minute with the
#: content-hashed build cache warm (the first run generates each law's package).
DURATION_S = {
    "seed001-dob-cascade": 1.2,
    "seed000-sync-cascade": 1.2,
}

RTOL = 1e-6
ATOL = 1e-12


def _names() -> set[str]:
    return set(registry())


def _compare(a: dict, b: dict, where: str) -> list[str]:
    bad = []
    assert set(a) == set(b), f"{where}: metric sets differ {set(a) ^ set(b)}"
    for k in sorted(a):
        va, vb = a[k], b[k]
        if isinstance(va, bool) or isinstance(vb, bool) or va is None or vb is None:
            if va != vb:
                bad.append(f"{where}.{k}: c={va!r} casadi={vb!r}")
            continue
        va, vb = float(va), float(vb)
        if not (math.isfinite(va) and math.isfinite(vb)):
            if not (math.isnan(va) and math.isnan(vb)) and va != vb:
                bad.append(f"{where}.{k}: c={va!r} casadi={vb!r}")
            continue
        if abs(va - vb) > ATOL + RTOL * max(abs(va), abs(vb)):
            bad.append(f"{where}.{k}: c={va!r} casadi={vb!r} rel={abs(va - vb) / max(abs(vb), 1e-300):.3g}")
    return bad


@pytest.mark.parametrize("name", sorted(DURATION_S))
def test_sil_metrics_match_casadi_backend(name, tmp_path, monkeypatch):
    if name not in _names():
        pytest.skip(f"experiment {name!r} is not registered yet (optctl list)")
    dur = DURATION_S[name]
    res_py = run_experiment(name, None, duration_s=dur, seed=0, progress=False, plot=False, backend="casadi")
    used: list[str] = []
    import optctl.codegen.sil as sil

    orig = sil.sil_controller

    def spy(law, *a, **k):
        c = orig(law, *a, **k)
        used.append(c.prefix)
        return c

    monkeypatch.setattr(sil, "sil_controller", spy)
    res_c = run_experiment(name, None, duration_s=dur, seed=0, progress=False, plot=False, backend="c")
    assert used, f"{name}: no CasadiLaw controller ran through the generated C"
    assert res_c.extra.get("backend") == "c" and res_py.extra.get("backend") == "casadi"
    mc, mp = res_c.metrics_dict()["controllers"], res_py.metrics_dict()["controllers"]
    assert set(mc) == set(mp)
    bad: list[str] = []
    for ctrl in sorted(mp):
        bad += _compare(mc[ctrl], mp[ctrl], f"{name}/{ctrl}")
    assert not bad, "\n".join(bad)
    # the runs are not trivial: every controller ran without diverging and has
    # finite metrics past the reference fade-in (NaN == NaN would compare equal)
    for r in res_c.runs:
        assert not r.diverged, f"{name}/{r.name}: {r.message}"
        finite = [v for v in mc[r.name].values() if isinstance(v, float) and math.isfinite(v)]
        assert len(finite) >= 2, f"{name}/{r.name}: no finite metrics {mc[r.name]}"
