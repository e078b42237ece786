"""Complete MPC laws as embedded C packages (optctl.codegen.mpc_law and the qrqp route):
C replay and SIL equal the Python law, every symbol prefixed (OSQP's included), no
heap/stdio, fallback on a failed QP, and the embedded-OSQP law agrees with the Python
LinearMPC (adaptive OSQP) within solver tolerance."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("osqp")

from optctl.codegen import package as pkg  # noqa: E402
from optctl.codegen.mpc_law import OSQPMPCLaw  # noqa: E402
from optctl.codegen.sil import CController  # noqa: E402
from optctl.codegen.targets import targets, trajectory_for  # noqa: E402
from optctl.protocol import Status  # noqa: E402

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None or shutil.which("make") is None or shutil.which("nm") is None,
    reason="needs gcc, make and nm",
)
HEAP_STDIO = {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "snprintf", "puts", "fopen", "stdout",
              "stderr", "vsnprintf", "sprintf"}
F_MAX = 2e4  # [N] force bound of optctl.codegen.mpc_osqp.platform_mpc


def _make(d: Path, *goals: str, **var: str) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-s", "-C", str(d), *goals, *[f"{k}={v}" for k, v in var.items()]],
                          capture_output=True, text=True, timeout=900)


@pytest.mark.parametrize("name", ["mpc20_leg", "mpc20_leg_osqp", "ofmpc20_leg", "ofmpc20_leg_osqp", "ccmpc20",
                                  "mpc_alloc8"])
def test_mpc_law_package_replay_sil_symbols(tmp_path, name):
    d = pkg.generate(name, tmp_path / name)
    # the MB-size cores of the 6/8-leg laws build at -O0 here (the -O2 build took 5-13 min on
    # 2 shared cores); the wrapper templates are the same as the 1-leg packages' -O2 -Werror builds
    r = _make(d, "test", **({"OPT": "-O0"} if name in ("ccmpc20", "mpc_alloc8") else {}))
    assert r.returncode == 0 and "PASS" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]
    lib = str(d / f"lib{name}.a")
    undef = set(subprocess.run(["nm", "-u", lib], capture_output=True, text=True).stdout.split())
    assert not (undef & HEAP_STDIO), undef & HEAP_STDIO
    defined = subprocess.run(["nm", "-g", "--defined-only", lib], capture_output=True, text=True).stdout
    syms = [ln.split()[-1] for ln in defined.splitlines() if len(ln.split()) == 3]
    bad = [s for s in syms if not s.startswith(f"{name}_")]
    assert syms and not bad, bad[:10]
    if name == "mpc_alloc8":  # its SIL loop recompiles a 1.3 MB core: left to `optctl bench codegen`
        return
    # SIL: the C package closes the loop on the model; the inputs it sees equal the Python run's
    law = targets()[name][1]()
    c = CController(d, law, opt="-O0" if name == "ccmpc20" else "-O2")  # -O0: the MB-size core in seconds
    Y, R = trajectory_for(name)(law)
    Yc, Rc = trajectory_for(name)(c)
    scale = np.maximum(np.abs(Y).max(axis=0), 1e-12)
    assert np.max(np.abs(Yc - Y) / scale) <= 1e-9
    np.testing.assert_array_equal(Rc, R)


def test_osqp_law_matches_python_linear_mpc_and_qrqp_law():
    """Same QP, three solvers: the embedded-settings OSQP law (fixed rho), the Python
    LinearMPC (adaptive rho, eps 1e-5) and the qrqp law (exact active set) along the
    same inputs: commands within 1e-4 of the force range (measured: 0.28 N from LinearMPC,
    0.006 N from the qrqp law)."""
    from optctl.codegen.mpc_osqp import platform_mpc

    mpc, mdl = platform_mpc(N=20, n=1)
    osqp_law = targets()["mpc20_leg_osqp"][1]()
    qrqp_law = targets()["mpc20_leg_qrqp"][1]()  # mpc20_leg is the dense law since issue #17
    assert isinstance(osqp_law, OSQPMPCLaw)
    Y, R = trajectory_for("mpc20_leg_osqp")(osqp_law)
    ctrls = [osqp_law, mpc, qrqp_law]
    states = [c.initial_state(Y[0]) for c in ctrls]
    U = [[] for _ in ctrls]
    for y, r in zip(Y, R):
        for i, c in enumerate(ctrls):
            u, states[i], info = c.step(states[i], y, r)
            assert info.status in (Status.OK, Status.MAX_ITER)
            U[i].append(u)
    U = np.array(U)
    assert np.max(np.abs(U[0] - U[1])) <= 1e-4 * F_MAX
    assert np.max(np.abs(U[0] - U[2])) <= 1e-4 * F_MAX


def test_failed_qp_runs_the_fallback_in_c_as_in_python(tmp_path):
    """An infeasible QP (beyond the hard stroke bound at speed): OSQP reports infeasible,
    the post graph gets "no solution" and runs the LQR fallback -- C equal to Python."""
    name = "mpc20_leg_osqp"
    d = pkg.generate(name, tmp_path / name)
    law = targets()[name][1]()
    c = CController(d, law)
    x_bad = np.array([0.25, 2.0, 0.0])  # 3 cm beyond the stroke, 2 m/s outward
    y = np.r_[x_bad, 1000.0]
    u_py, s_py, i_py = law.step(law.initial_state(y), y, np.zeros(1))
    u_c, s_c, i_c = c.step(c.initial_state(y), y, np.zeros(1))
    assert i_py.status == i_c.status == Status.FALLBACK
    assert np.all(np.isfinite(u_c)) and abs(u_c[0]) <= F_MAX
    np.testing.assert_allclose(u_c, u_py, rtol=1e-9, atol=1e-9 * F_MAX)


def test_osqp_law_package_under_sanitizers(tmp_path):
    d = pkg.generate("ofmpc20_leg_osqp", tmp_path / "of")
    r = _make(d, "sanitize", FUZZ_N="3000", SAN_CORE_OPT="-O0")  # -O0 core: the instrumented -O2 build of the MPC core took minutes
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr


def test_mpc_force_cascade_as_one_c_law(tmp_path):
    """compare-analytic-mpc's offset-free MPC cascade (Kalman + DOB estimators, linear
    MPC, seed-001 force loop) as one law around embedded OSQP: on the realistic platform
    (0.3 s, seed 0) it closes the loop like the Python MPCForceCascade (adaptive-rho
    OSQP) within solver tolerance, and its C package replays the Python law exactly."""
    from optctl.codegen.mpc_law import cascade_mpc_law
    from optctl.experiments.compare_analytic_mpc import EXPERIMENT, KI_MPC, SCENARIOS, _preview
    from optctl.sim.loop import simulate

    casc = EXPERIMENT.mpc_controller("mpc-offset-free", KI_MPC, 20.0)
    law = cascade_mpc_law(casc, name="mpc_cascade_of")
    _, _, _, _, jref = EXPERIMENT.reference(SCENARIOS[0], 0.3)
    ref = _preview(jref[:, :casc.n], casc.N)
    plant = EXPERIMENT.plant(SCENARIOS[0])
    tr_py = simulate(plant, casc, ref, seed=0)
    tr = simulate(plant, law, ref, seed=0)
    assert np.max(np.abs(tr.u - tr_py.u)) <= 1e-2  # [valve, normalised] measured 1.6e-3
    assert np.max(np.abs(tr.y[:, : casc.n] - tr_py.y[:, : casc.n])) <= 2e-5  # [m] measured 5e-6
    d = pkg.generate_package(law, tmp_path / "casc", "mpc_cascade_of", trajectory=(tr.y, ref))
    r = _make(d, "test", OPT="-O0")  # a MB-size core: -O0 builds in seconds, the replay is exact either way
    assert r.returncode == 0 and "PASS" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]


def test_osqp_law_package_reproducible_and_cmake(tmp_path):
    """Byte-identical regeneration (no cache) and the CMake build + ctest replay."""
    import filecmp

    name = "ofmpc20_leg_osqp"
    tr = trajectory_for(name)(targets()[name][1]())
    a = pkg.generate_package(targets()[name][1](), tmp_path / "a", name, trajectory=tr, use_cache=False)
    b = pkg.generate_package(targets()[name][1](), tmp_path / "b", name, trajectory=tr, use_cache=False)
    files = [p.relative_to(a) for p in sorted(a.rglob("*")) if p.is_file()]
    assert any(str(f).startswith("osqp/") for f in files)
    assert all(filecmp.cmp(a / f, b / f, shallow=False) for f in files)
    if shutil.which("cmake") is None:
        pytest.skip("no cmake")
    for cmd in (["cmake", "-S", str(a), "-B", str(a / "build"), "-DCMAKE_BUILD_TYPE=Release"],
                ["cmake", "--build", str(a / "build")],
                ["ctest", "--test-dir", str(a / "build"), "-R", f"test_{name}"]):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
