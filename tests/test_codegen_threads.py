"""Generated C packages are re-entrant: no writable static data in any package object,
and the threaded replay of ``make test`` (threads with their own workspaces replaying
the recorded trajectory concurrently, offset in time) matches the recording on every
step -- for an embedded-OSQP law (whose OSQP workspace used to be file-scope statics:
wrong commands on 16-99 % of the steps with two threads) and a CasADi-core law.
Headers name parameters after the law's own names (``CASCADE6_P_KI_PER_S``), and
the vendored OSQP builds under the package's strict warnings, not ``-w``."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

pytest.importorskip("osqp")

from optctl.codegen import mpc_osqp  # noqa: E402
from optctl.codegen import package as pkg  # noqa: E402
from optctl.exceptions import CodegenError  # noqa: E402
from optctl.protocol import CasadiLaw  # noqa: E402

needs_tools = pytest.mark.skipif(
    any(shutil.which(t) is None for t in ("gcc", "make", "nm")), reason="needs gcc, make and nm")
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def _make(d: Path, *goals: str) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-s", "-C", str(d), *goals], capture_output=True, text=True, timeout=600)


def writable_statics(lib: Path) -> list[str]:
    """Symbols of ``lib`` in writable data (``nm`` types b/B/d/D, g/G/s/S small data):
    static or global mutable state, shared by every workspace."""
    out = subprocess.run(["nm", "-P", "-A", str(lib)], capture_output=True, text=True, check=True).stdout
    return [ln for ln in out.splitlines() if len(ln.split()) >= 3 and ln.split()[2] in "bBdDgGsS"]


def _tsan_available() -> bool:
    """gcc can build and run a ThreadSanitizer program here."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "t.c"
        src.write_text("int main(void) { return 0; }\n")
        r = subprocess.run(["gcc", "-fsanitize=thread", str(src), "-o", str(Path(tmp) / "t")], capture_output=True)
        return r.returncode == 0 and subprocess.run([str(Path(tmp) / "t")], capture_output=True).returncode == 0


def threaded_replay(d: Path, P: str, threads: int = 2, passes: int = 3) -> tuple[int, list[tuple[int, int]]]:
    """Build and run ``test_threads_<P>``: ``(returncode, [(wrong, steps) per thread])``."""
    r = _make(d, f"test_threads_{P}")
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([f"./test_threads_{P}", str(threads), str(passes)], cwd=d, capture_output=True, text=True,
                       timeout=600)
    counts = [(int(a), int(b)) for a, b in re.findall(r" t\d+ (\d+)/(\d+) ", r.stdout)]
    return r.returncode, counts


@pytest.fixture(scope="module")
def osqp_law(tmp_path_factory) -> Path:
    return pkg.generate("mpc20_leg_osqp", tmp_path_factory.mktemp("osqp") / "mpc20_leg_osqp")


@needs_tools
def test_osqp_law_threaded_replay_and_no_writable_static(osqp_law):
    d, P = osqp_law, "mpc20_leg_osqp"
    rc, counts = threaded_replay(d, P, threads=2, passes=3)
    assert rc == 0 and counts == [(0, 450), (0, 450)], counts
    lib = d / f"lib{P}.a"
    assert lib.exists()
    assert writable_statics(lib) == []  # was 83 symbols (OSQP's workspace, the wrapper's bounds)
    # the OSQP memory is in the caller's workspace: w holds pre/post I/O, OSQP's memory, work
    h, qh = (d / f"{P}.h").read_text(), (d / f"{P}_qp.h").read_text()
    sz_qp = int(re.search(r"#define MPC20_LEG_OSQP_QP_SZ_W (\d+)", qh).group(1))
    sz_w = int(re.search(r"#define MPC20_LEG_OSQP_SZ_W (\d+)", h).group(1))
    assert sz_qp > 10 * 83 and sz_w > sz_qp
    assert "reentrant" in h and "no writable static data" in h and "not re-entrant" not in qh
    # the threaded replay belongs to `make test` and to CTest
    assert re.search(r"^test: test_\w+ test_threads_\w+\n\t\./test_\w+\n\t\./test_threads_\w+$",
                     (d / "Makefile").read_text(), flags=re.M)
    assert f"add_test(NAME test_threads_{P}" in (d / "CMakeLists.txt").read_text()


@needs_tools
def test_vendored_osqp_builds_warning_free_under_strict_flags(osqp_law):
    """Every vendored OSQP source (and the re-entrant workspace) compiles with the
    package's strict flags and -Werror; the package builds them so, not with -w."""
    d, P = osqp_law, "mpc20_leg_osqp"
    o = d / "osqp"
    inc = [f"-I{o}", f"-I{o / 'inc' / 'public'}", f"-I{o / 'inc' / 'private'}", "-include", str(o / f"{P}_osqp_names.h")]
    for src in [*sorted((o / "src").glob("*.c")), o / f"{P}_workspace.c"]:
        r = subprocess.run(["gcc", *STRICT, "-fPIC", *inc, "-c", str(src), "-o", "/dev/null"], capture_output=True,
                           text=True)
        assert r.returncode == 0 and "warning" not in r.stderr, (src.name, r.stderr[-1500:])
    mk = (d / "Makefile").read_text()
    vendor = re.search(r"^VENDOR_FLAGS = (.*)$", mk, flags=re.M).group(1)
    assert "-w " not in vendor + " " and "$(WARN)" in vendor
    assert "-w " not in (d / "CMakeLists.txt").read_text()
    # each edit of the vendored sources carries its reason
    for rel, _, new in mpc_osqp._VENDOR_EDITS:
        assert "optctl" in new and "optctl" in (o / rel).read_text(), rel


@needs_tools
def test_casadi_law_threaded_replay_names_and_no_writable_static(tmp_path):
    """cascade6 (analytic CasADi core): threaded replay, no writable static, and the
    parameter ids carry the law's names (it attaches ``param_names`` after construction)."""
    from optctl.codegen.targets import targets

    P = "cascade6"
    law = targets()[P][1]()
    assert law.p_names == tuple(law.param_names) and law.p_names[0] == "ki_per_s"
    d = pkg.generate(P, tmp_path / P)
    h = (d / f"{P}.h").read_text()
    assert "CASCADE6_P_KI_PER_S = 0," in h and "CASCADE6_P_P0" not in h
    assert '"ki_per_s"' in (d / f"{P}.c").read_text()
    rc, counts = threaded_replay(d, P, threads=2, passes=2)
    n = int(re.search(r"#define CASCADE6_TD_N (\d+)", (d / f"{P}_testdata.h").read_text()).group(1))
    assert rc == 0 and counts == [(0, 2 * n), (0, 2 * n)], counts
    assert writable_statics(d / f"lib{P}.a") == []  # the parameter-name table is a char table
    if _tsan_available():  # a race between the threads' workspaces aborts it, whatever the timing
        r = _make(d, "tsan")
        assert r.returncode == 0 and "PASS" in r.stdout and "ThreadSanitizer" not in r.stderr, r.stderr[-2000:]


def test_casadi_law_parameter_names_fallback():
    x, y, r, p = (ca.SX.sym(s, k) for s, k in (("x", 1), ("y", 1), ("r", 0), ("p", 2)))
    f = ca.Function("f", [x, y, r, p], [p[0] * y, x, ca.SX(0), ca.SX(0, 1)], ["x", "y", "r", "p"],
                    ["u", "x_next", "status", "diag"])
    law = CasadiLaw("f", f, 0.01, np.zeros(1), np.ones(2))
    assert law.p_names == ("p0", "p1")  # no names anywhere: generic
    law.param_names = ("kp", "kd")  # a builder attaching its names after construction
    assert law.p_names == ("kp", "kd") and pkg._names(law)["p"] == ["kp", "kd"]
    law.param_names = ("kp",)  # wrong length: ignored
    assert law.p_names == ("p0", "p1")
    named = CasadiLaw("f", f, 0.01, np.zeros(1), np.ones(2), p_names=("a_m", "b_s"))
    named.param_names = ("kp", "kd")  # explicit names win
    assert named.p_names == ("a_m", "b_s")
    named.p_names = ("c", "d")
    assert named.p_names == ("c", "d")


def test_reentrant_workspace_rewrite_and_refusals():
    src = """#include "types.h"
OSQPFloat q_x[2] = {
  (OSQPFloat)1.0,
  (OSQPFloat)2.0,
};
OSQPFloat q_y[3];
OSQPVectorf q_vx = {
  q_x,
  2
};
OSQPVectorf q_vy = {
  q_y+1,
  2
};
OSQPSolver q_solver = {
  &q_vx,
  &q_vy
};
"""
    c, h, n = mpc_osqp._reentrant_workspace(src, "q")
    assert n == 3  # only the uninitialised array is mutable
    assert "static const OSQPFloat q_x[2]" in c and "q_y" not in c.split("q_osqp_bind")[0]
    assert "(OSQPFloat *)q_x" in c and "w + 0+1" in c and "&f->vx" in c
    assert "#define Q_OSQP_SZ_W 3" in h and "OSQPSolver solver;" in h
    with pytest.raises(CodegenError, match="unexpected text"):
        mpc_osqp._reentrant_workspace(src + "int f(void) { return 0; }\n", "q")
    with pytest.raises(CodegenError, match="mutable but not OSQPFloat"):
        mpc_osqp._reentrant_workspace(src.replace("OSQPFloat q_y[3];", "OSQPInt q_y[3];"), "q")
