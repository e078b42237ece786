"""Generated embedded C packages: build, replay, rules (no heap/stdio/recursion,
prefixed symbols), reproducibility, bad-input policy, fuzzing under sanitizers, SIL
equivalence with the Python law."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from optctl.codegen import _demo_laws as demo
from optctl.codegen import package as pkg
from optctl.codegen.sil import CController, controller_for_backend
from optctl.codegen.targets import targets, trajectory_for
from optctl.exceptions import CodegenError
from optctl.protocol import CasadiLaw, Status

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make"
)

_ORIG_CACHE = os.environ.get("OPTCTL_CACHE_DIR")
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
HEAP = {"malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign"}
STDIO = {"printf", "fprintf", "sprintf", "snprintf", "puts", "putchar", "fputs", "fwrite",
         "fopen", "fclose", "perror", "stdout", "stderr", "scanf", "fflush"}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    old = os.environ.get("OPTCTL_CACHE_DIR")
    d = tmp_path_factory.mktemp("cache")
    os.environ["OPTCTL_CACHE_DIR"] = str(d)
    yield d
    if old is None:
        os.environ.pop("OPTCTL_CACHE_DIR", None)
    else:
        os.environ["OPTCTL_CACHE_DIR"] = old


@pytest.fixture(scope="module")
def pid_pkg(cache, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pid_axes")
    return pkg.generate("pid_axes", out)


def _make(d: Path, *targets_: str, **var: str) -> subprocess.CompletedProcess:
    cmd = ["make", "-s", "-C", str(d), *targets_, *[f"{k}={v}" for k, v in var.items()]]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_make_and_make_test_pass(pid_pkg):
    files = set(os.listdir(pid_pkg))
    for f in ("pid_axes.h", "pid_axes.c", "pid_axes_core.c", "pid_axes_core.h", "main.c",
              "test_pid_axes.c", "pid_axes_testdata.c", "Makefile", "CMakeLists.txt"):
        assert f in files
    r = _make(pid_pkg)
    assert r.returncode == 0, r.stderr
    assert (pid_pkg / "libpid_axes.a").exists() and (pid_pkg / "example").exists()
    ex = subprocess.run([str(pid_pkg / "example")], capture_output=True, text=True)
    assert ex.returncode == 0 and "status=" in ex.stdout
    r = _make(pid_pkg, "test")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASS" in r.stdout
    # the replay exercised saturation and anti-windup, not only the linear regime
    td = (pid_pkg / "pid_axes_testdata.c").read_text()
    status = re.search(r"td_status\[[^\]]*\] = \{([^}]*)\}", td).group(1)
    vals = [int(v) for v in status.replace("\n", " ").split(",")]
    assert 0 in vals and int(Status.SATURATED) in vals


def test_c_test_fails_on_mismatch(pid_pkg, tmp_path):
    """The generated C test is real: a 1e-7 relative change of one expected command fails it."""
    d = tmp_path / "broken"
    shutil.copytree(pid_pkg, d)
    td = (d / "pid_axes_testdata.c").read_text()
    m = re.search(r"(pid_axes_td_u\[[^\]]*\] = \{\s*)([-0-9.e+]+)", td)
    v = float(m.group(2))
    td = td[: m.start(2)] + repr(v * (1 + 1e-7) + 1e-7) + td[m.end(2):]
    (d / "pid_axes_testdata.c").write_text(td)
    r = _make(d, "test")
    assert r.returncode != 0
    assert "MISMATCH u step 0 [0]" in r.stdout


def test_strict_warnings_as_errors(pid_pkg, tmp_path):
    for src, extra in (("pid_axes.c", []), ("pid_axes_core.c", ["-Wno-unused-parameter"]),
                       ("test_pid_axes.c", []), ("fuzz_pid_axes.c", []), ("main.c", []),
                       ("pid_axes_testdata.c", [])):
        r = subprocess.run(["gcc", *STRICT, *extra, "-c", str(pid_pkg / src), "-o",
                            str(tmp_path / (src + ".o"))], capture_output=True, text=True)
        assert r.returncode == 0, f"{src}: {r.stderr}"


def test_no_heap_no_stdio_prefixed_symbols(pid_pkg):
    assert _make(pid_pkg).returncode == 0
    lib = str(pid_pkg / "libpid_axes.a")
    undef = set(subprocess.run(["nm", "-u", lib], capture_output=True, text=True).stdout.split())
    undef = {s for s in undef if not s.endswith(":") and s != "U"}
    assert not (undef & HEAP), undef & HEAP
    assert not (undef & STDIO), undef & STDIO
    assert undef - {"pid_axes_core"} <= {"fmax", "fmin", "fabs", "sqrt", "sin", "cos", "tan",
                                         "exp", "log", "pow", "atan2", "tanh", "floor", "ceil",
                                         "asin", "acos", "atan", "sinh", "cosh", "erf", "fmod"}
    defined = subprocess.run(["nm", "-g", "--defined-only", lib], capture_output=True,
                             text=True).stdout.split("\n")
    syms = [ln.split()[-1] for ln in defined if len(ln.split()) == 3]
    assert syms and all(s.startswith("pid_axes_") for s in syms), syms
    for src in ("pid_axes.c", "pid_axes_core.c", "pid_axes.h", "pid_axes_core.h"):
        text = (pid_pkg / src).read_text()
        assert "<stdio.h>" not in text and not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text)


def test_no_recursion_in_library(pid_pkg, tmp_path):
    edges: dict[str, set[str]] = {}
    for src, extra in (("pid_axes.c", []), ("pid_axes_core.c", ["-Wno-unused-parameter"])):
        r = subprocess.run(["gcc", *STRICT, *extra, "-fcallgraph-info", "-c", str(pid_pkg / src),
                            "-o", str(tmp_path / (src + ".o")), "-dumpdir", str(tmp_path) + "/"],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    cis = list(tmp_path.glob("*.ci"))
    assert len(cis) == 2
    strip = lambda s: s.split(":")[-1]  # noqa: E731 - static names are "file.c:name"
    for ci in cis:
        for a, b in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci.read_text()):
            edges.setdefault(strip(a), set()).add(strip(b))
    assert "pid_axes_core" in edges.get("pid_axes_step", set())
    # cycle detection (iterative DFS with colours)
    colour: dict[str, int] = {}
    for root in list(edges):
        stack = [(root, iter(edges.get(root, ())))]
        colour[root] = colour.get(root, 0) or 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                colour[node] = 2
                stack.pop()
                continue
            c = colour.get(nxt, 0)
            assert c != 1, f"recursion through {nxt}"
            if c == 0:
                colour[nxt] = 1
                stack.append((nxt, iter(edges.get(nxt, ()))))


def test_regeneration_byte_identical_and_cached(cache, pid_pkg, tmp_path, monkeypatch):
    fresh = pkg.generate_package(demo.pid_axes_law(3), tmp_path / "fresh", prefix="pid_axes",
                                 trajectory=trajectory_for("pid_axes")(demo.pid_axes_law(3)),
                                 use_cache=False)
    names = sorted(p.name for p in fresh.iterdir())
    assert names == sorted(json.loads((pid_pkg / "pid_axes.json").read_text())["files"])
    for n in names:
        assert (fresh / n).read_bytes() == (pid_pkg / n).read_bytes(), n
    text = (pid_pkg / "pid_axes.h").read_text()
    src_hash = json.loads((pid_pkg / "pid_axes.json").read_text())["source_hash"]
    assert src_hash in text and not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", text)
    # a second generation comes from the content-hash cache: the renderer is not called

    def boom(*a, **k):
        raise AssertionError("package regenerated instead of taken from the cache")

    monkeypatch.setattr(pkg, "package_files", boom)
    again = pkg.generate("pid_axes", tmp_path / "again")
    for n in names:
        assert (again / n).read_bytes() == (pid_pkg / n).read_bytes(), n
    # a changed default parameter changes the hash (and so the package)
    law = demo.pid_axes_law(3, kp=201.0)
    with pytest.raises(AssertionError, match="regenerated"):
        pkg.generate_package(law, tmp_path / "other", prefix="pid_axes")


def test_status_enum_matches_protocol(pid_pkg):
    h = (pid_pkg / "pid_axes.h").read_text()
    for s in Status:
        assert re.search(rf"PID_AXES_{s.name} = {int(s)}\b", h), s
    assert re.search(rf"PID_AXES_E_ARG = {pkg.E_ARG}\b", h)
    assert "PID_AXES_P_KP_0 = 0" in h and "PID_AXES_P_UMAX_2 = 17" in h


def test_fuzz_under_sanitizers(pid_pkg):
    r = _make(pid_pkg, "sanitize", FUZZ_N="100000")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "PASS" in r.stdout
    stats = json.loads(r.stdout.strip().splitlines()[-1])
    assert stats["steps"] == 100000
    assert stats["nonfinite_inputs"] > 1000 and stats["param_changes"] > 10
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr


def test_nonfinite_inputs_hold_finite_command(pid_pkg):
    law = demo.pid_axes_law(3)
    c = CController(pid_pkg, law)
    Y, R = trajectory_for("pid_axes")(law)
    s = c.initial_state(Y[0])
    u, s1, info = c.step(s, np.array([np.nan, 0.0, 0.0]), R[0])
    assert np.all(u == 0.0) and info.status == Status.E_NONFINITE  # nothing valid yet
    assert np.array_equal(s1, s)  # state untouched
    for k in range(60):
        u, s, info = c.step(s, Y[k], R[k])
    u_last = u.copy()
    for bad in (np.nan, np.inf, -np.inf):
        for where in ("y", "r"):
            y, r = Y[60].copy(), R[60].copy()
            (y if where == "y" else r)[1] = bad
            u, s2, info = c.step(s, y, r)
            assert np.all(np.isfinite(u)) and np.array_equal(u, u_last)
            assert info.status == Status.E_NONFINITE and np.all(info.diag == 0)
            assert np.array_equal(s2, s)
    # huge finite input: the law saturates (positive status), command bounded
    u, _, info = c.step(s, np.array([1e300, -1e300, 0.0]), R[60])
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 10.0) and info.status != 0


def _rel_err(a: np.ndarray, b: np.ndarray) -> float:
    scale = np.maximum(np.max(np.abs(b), axis=0), 1e-300)
    return float(np.max(np.abs(a - b) / scale))


def test_sil_equivalence_recorded_closed_loop(pid_pkg):
    """C vs Python on a recorded closed-loop trajectory (seed 7): <= 1e-9 relative."""
    law = demo.pid_axes_law(3)
    c = CController(pid_pkg, law)
    Y, R = demo.demo_pid_trajectory(law, 500, seed=7)
    x, s = law.initial_state(Y[0]), c.initial_state(Y[0])
    Up, Uc, Xp, Xc, Dp, Dc = [], [], [], [], [], []
    for k in range(len(Y)):
        u, x, ip = law.step(x, Y[k], R[k])
        uc, s, ic = c.step(s, Y[k], R[k])
        assert ip.status == ic.status
        Up.append(u), Uc.append(uc), Xp.append(x), Xc.append(c.law_state(s))
        Dp.append(ip.diag), Dc.append(ic.diag)
    assert _rel_err(np.array(Uc), np.array(Up)) <= 1e-9
    assert _rel_err(np.array(Xc), np.array(Xp)) <= 1e-9
    assert _rel_err(np.array(Dc), np.array(Dp)) <= 1e-9
    # retuned parameters reach the C through the params argument
    p = law.default_params()
    p[:3] *= 0.5
    u_py, _, _ = law.step(x, Y[0], R[0], p)
    u_c, _, _ = c.step(s, Y[0], R[0], p)
    assert np.allclose(u_c, u_py, rtol=1e-12, atol=1e-12)


def test_sil_closes_the_loop(cache):
    """The generated C closes the loop on the plant: same trajectory as the Python law."""
    law = demo.pid_axes_law(3)
    c = controller_for_backend(law, "c")
    assert isinstance(c, CController)
    Yp, _ = demo.demo_pid_trajectory(law, 300, seed=5)
    Yc, _ = demo.demo_pid_trajectory(c, 300, seed=5)
    assert _rel_err(Yc, Yp) <= 1e-9


def _lowpass_law() -> CasadiLaw:
    """A law with no reference and no diagnostics (zero-size edges of the API)."""
    x = ca.SX.sym("x", 2)
    y = ca.SX.sym("y", 2)
    r = ca.SX.sym("r", 0)
    p = ca.SX.sym("p", 1)
    a = ca.exp(-1e-3 / ca.fmax(p[0], 1e-6))
    xn = a * x + (1 - a) * ca.sqrt(ca.fabs(y))
    f = ca.Function("lp", [x, y, r, p], [xn, xn, ca.SX(0), ca.SX(0, 1)],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    return CasadiLaw("Low-pass 2", f, 1e-3, np.zeros(2), np.array([0.01]))


def test_generic_law_with_empty_reference_and_diag(cache, tmp_path):
    law = _lowpass_law()
    d = pkg.generate_package(law, tmp_path / "lp")
    assert (d / "low_pass_2.h").exists()
    h = (d / "low_pass_2.h").read_text()
    assert "#define LOW_PASS_2_NR 0" in h and "LOW_PASS_2_P_P0 = 0" in h
    r = _make(d, "test")
    assert r.returncode == 0, r.stdout + r.stderr
    c = CController(d, law)
    Y, _ = pkg.synthetic_trajectory(law, 100, seed=2)
    x, s = law.initial_state(), c.initial_state()
    for k in range(100):
        u, x, _ = law.step(x, Y[k], np.zeros(0))
        uc, s, _ = c.step(s, Y[k], np.zeros(0))
        assert np.allclose(uc, u, rtol=1e-9, atol=0)


def test_registry_and_cli_entry_points(cache, tmp_path):
    names = [n for n, _ in pkg.list_targets()]
    assert "pid_axes" in names and names == sorted(names)
    assert all(desc for _, desc in pkg.list_targets())
    desc, factory = targets()["pid_axes"]
    assert isinstance(factory(), CasadiLaw)
    with pytest.raises(CodegenError, match="unknown codegen target"):
        pkg.generate("no_such_law", tmp_path)


def test_nonfinite_reference_trajectory_rejected(cache, tmp_path):
    law = _lowpass_law()
    Y = np.full((10, 2), 1.0)
    Y[3, 0] = np.nan
    with pytest.raises(CodegenError, match="non-finite"):
        pkg.generate_package(law, tmp_path, trajectory=(Y, np.zeros((10, 0))))


# A representative subset (one per law family) keeps this file under a minute; every
# registered target is replayed and fuzzed by `optctl bench codegen --fuzz`.
TEAM = [n for n in ("cascade6", "cascade_ik6", "sync_cascade6", "dob6", "kalman6", "ajs3", "cc_se2") if n in targets()]


@pytest.mark.parametrize("name", TEAM)
def test_team_target_package(tmp_path, monkeypatch, name):
    """Team laws: strict build, C replay of the law's own closed-loop trajectory,
    no heap/stdio, prefixed symbols, and the SIL controller matches the Python law."""
    # the shared build cache (content-hashed) keeps the plants' compiled steps
    if _ORIG_CACHE is None:
        monkeypatch.delenv("OPTCTL_CACHE_DIR", raising=False)
    else:
        monkeypatch.setenv("OPTCTL_CACHE_DIR", _ORIG_CACHE)
    d = pkg.generate(name, tmp_path / name)
    r = _make(d, "test")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "PASS" in r.stdout
    lib = str(d / f"lib{name}.a")
    undef = set(subprocess.run(["nm", "-u", lib], capture_output=True, text=True).stdout.split())
    assert not (undef & (HEAP | STDIO))
    defined = subprocess.run(["nm", "-g", "--defined-only", lib], capture_output=True, text=True).stdout
    syms = [ln.split()[-1] for ln in defined.splitlines() if len(ln.split()) == 3]
    assert syms and all(s.startswith(f"{name}_") for s in syms)
    law = targets()[name][1]()
    c = CController(d, law)
    Y, R = trajectory_for(name)(law)
    x, s = law.initial_state(Y[0]), c.initial_state(Y[0])
    U, Uc = [], []
    for k in range(len(Y)):
        u, x, ip = law.step(x, Y[k], R[k])
        uc, s, ic = c.step(s, Y[k], R[k])
        assert ip.status == ic.status
        U.append(u), Uc.append(uc)
    assert _rel_err(np.array(Uc), np.array(U)) <= 1e-9
    # SIL: the generated C closes the loop on the simulated plant (platform or planar)
    # and the measured trajectory equals the Python-backend run
    Yc, Rc = trajectory_for(name)(c)
    assert Yc.shape == Y.shape and _rel_err(Yc, Y) <= 1e-9 and np.array_equal(Rc, R)
