"""The build cache cannot be poisoned, and package output is complete or absent.

Issue #14, defect 1: a cached ``.so`` truncated, overwritten or compiled from a
half-written shared source used to crash every later run (``OSError``, SIGBUS,
"undefined symbol"); an unusable ``$OPTCTL_CACHE_DIR`` gave a traceback; the key held
the compiler's name, not its identity; an edited cached package was copied silently;
an interrupted ``generate_package`` left a partial folder. Each test here fails on
the code before the fix (see the commit message of this file for the check).

Loads of possibly corrupt libraries run in a child process: the old code crashed
there with a signal, which must not take the test runner down.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from optctl.codegen import build, cache
from optctl.codegen import package as pkg
from optctl.fsutil import TMP_MARK
from optctl.protocol import CasadiLaw

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

X = np.array([1.0, 2.0, 3.0])

# A child process: compile the small function ARGV[1] twice and report the result,
# whether each call came from the cache, and the warnings it emitted.
CHILD = textwrap.dedent(
    """
    import json, sys, warnings
    import casadi as ca, numpy as np
    from optctl.codegen.build import compile_function
    x = ca.SX.sym("x", 3)
    f = ca.Function(sys.argv[1], [x], [ca.sin(x) * 2 + x[0]])
    out = {}
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        cf = compile_function(f)
        y = cf(np.array([1.0, 2.0, 3.0])).ravel().tolist()
        cf2 = compile_function(f)
    out = {"y": y, "cached": [cf.info.cached, cf2.info.cached], "path": str(cf.info.path),
           "warnings": [str(m.message) for m in w]}
    print(json.dumps(out))
    """
)


def _expected(x=X):
    return np.sin(x) * 2 + x[0]


def _fn(name: str) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [ca.sin(x) * 2 + x[0]])


def _child(name: str, cache_dir: Path | str, *, prefix: list[str] | None = None, env: dict | None = None,
           wait: bool = True):
    e = dict(os.environ, OPTCTL_CACHE_DIR=str(cache_dir), **(env or {}))
    cmd = [*(prefix or []), sys.executable, "-c", CHILD, name]
    if not wait:
        return subprocess.Popen(cmd, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(cmd, env=e, capture_output=True, text=True, timeout=120)


def _report(r) -> dict:
    assert r.returncode == 0, f"child died (rc {r.returncode}):\n{r.stderr[-2000:]}"
    return json.loads(r.stdout.strip().splitlines()[-1])


def _tmp_names(root: Path) -> list[str]:
    return [str(p) for p in root.rglob("*") if TMP_MARK in p.name]


@pytest.fixture
def cache_env(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(d))
    return d


@pytest.fixture(scope="module")
def seeded_cache(tmp_path_factory) -> tuple[Path, str]:
    """A cache holding one compiled function, built by a child process."""
    d = tmp_path_factory.mktemp("seed_cache")
    rep = _report(_child("relcache_f", d))
    assert rep["cached"] == [False, True] and not rep["warnings"]
    return d, Path(rep["path"]).name


# -- corrupt cached objects ---------------------------------------------------------


def _truncate_10k(p: Path) -> None:
    with open(p, "r+b") as fh:  # in place, as a full disk or a killed copy leaves it
        fh.truncate(min(10_000, p.stat().st_size // 2))


def _overwrite(p: Path) -> None:
    n = p.stat().st_size
    data = bytearray(p.read_bytes())
    data[n // 3:] = np.random.default_rng(0).integers(0, 256, n - n // 3, dtype=np.uint8).tobytes()
    with open(p, "r+b") as fh:
        fh.write(bytes(data))


@pytest.mark.parametrize("damage", ["empty", "truncated", "overwritten"])
def test_corrupt_cached_object_is_rebuilt_with_one_warning(seeded_cache, tmp_path, damage):
    src, so_name = seeded_cache
    d = tmp_path / "cache"
    shutil.copytree(src, d)
    so = d / so_name
    {"empty": lambda p: open(p, "wb").close(), "truncated": _truncate_10k, "overwritten": _overwrite}[damage](so)
    rep = _report(_child("relcache_f", d))
    assert np.allclose(rep["y"], _expected())
    assert rep["cached"] == [False, True]  # rebuilt, and the rebuilt object is trusted again
    assert len(rep["warnings"]) == 1
    msg = rep["warnings"][0]
    assert "\n" not in msg and so_name in msg and "checksum" in msg
    assert not _tmp_names(d)


def test_shared_source_is_never_rewritten_in_place(cache_env, monkeypatch):
    """The ~1/570 race, made deterministic: whatever another process does to a shared
    ``<name>_<key>.c`` in the cache while we compile (here: truncates it, as an
    in-place rewrite does) cannot reach our build."""
    real_run = subprocess.run

    def run(cmd, *a, **k):
        for c in cache_env.glob("*.c"):
            c.write_text("")
        return real_run(cmd, *a, **k)

    monkeypatch.setattr(build.subprocess, "run", run)
    cf = build.compile_function(_fn("relcache_race"))
    assert np.allclose(cf(X).ravel(), _expected())


def test_library_without_its_symbol_is_never_published(cache_env, monkeypatch):
    """A compile that yields a symbol-less object (empty source) is an error, and
    nothing is cached that would break every later run."""
    real_run = subprocess.run

    def run(cmd, *a, **k):
        srcs = [Path(k.get("cwd") or ".") / c for c in cmd if str(c).endswith(".c")]
        for s in srcs:
            s.write_text("/* emptied */\n")
        return real_run(cmd, *a, **k)

    monkeypatch.setattr(build.subprocess, "run", run)
    with pytest.raises(build.CodegenError, match="does not export relcache_empty"):
        build.compile_function(_fn("relcache_empty"))
    assert not list(cache_env.rglob("*.so")) and not _tmp_names(cache_env)


def test_concurrent_compiles_all_load_a_working_object(tmp_path):
    d = tmp_path / "cache"
    procs = [_child("relcache_conc", d, wait=False) for _ in range(4)]
    reps = []
    for p in procs:
        out, err = p.communicate(timeout=180)
        reps.append(_report(subprocess.CompletedProcess(p.args, p.returncode, out, err)))
    for rep in reps:
        assert np.allclose(rep["y"], _expected()) and not rep["warnings"]
    assert not _tmp_names(d)
    assert not list(d.rglob("*.c"))  # no shared source in the cache at all
    assert len(list(d.glob("relcache_conc_*.so"))) == 1
    assert len(list(d.glob("relcache_conc_*.so.sha256"))) == 1


SIL_CHILD = textwrap.dedent(
    """
    import json, sys, tempfile, warnings
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    from test_cache_reliability import _tiny_law, _tiny_traj
    from optctl.codegen import package as pkg
    from optctl.codegen.sil import CController
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        with tempfile.TemporaryDirectory() as t:
            d = pkg.generate_package(_tiny_law(), t + "/p", trajectory=_tiny_traj())
            c = CController(d, _tiny_law())
            u, s, info = c.step(c.initial_state(), np.array([1.0, 2.0]), np.array([0.25]))
    print(json.dumps({"u": u.tolist(), "so": str(c.so_path), "warnings": [str(m.message) for m in w]}))
    """
)


def test_corrupt_sil_library_is_rebuilt(tmp_path):
    """The same for the SIL library of a generated package (CController)."""
    d = tmp_path / "cache"
    env = dict(os.environ, OPTCTL_CACHE_DIR=str(d))
    run = [sys.executable, "-c", SIL_CHILD, str(Path(__file__).parent)]
    first = _report(subprocess.run(run, env=env, capture_output=True, text=True, timeout=120))
    assert not first["warnings"]
    _truncate_10k(Path(first["so"]))
    rep = _report(subprocess.run(run, env=env, capture_output=True, text=True, timeout=120))
    u, _, _ = _tiny_law().step(np.zeros(2), np.array([1.0, 2.0]), np.array([0.25]))
    assert np.allclose(rep["u"], u) and np.allclose(first["u"], u)
    assert len(rep["warnings"]) == 1 and "SIL library" in rep["warnings"][0]


# -- unusable cache folder ----------------------------------------------------------


def test_cache_dir_that_is_a_file_falls_back_to_a_private_cache(tmp_path, monkeypatch):
    f = tmp_path / "not_a_dir"
    f.write_text("user data\n")
    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(f))
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        cf = build.compile_function(_fn("relcache_file"))
        build.compile_function(_fn("relcache_file"))
    assert np.allclose(cf(X).ravel(), _expected())
    msgs = [str(m.message) for m in w if "unusable" in str(m.message)]
    assert len(msgs) == 1 and "\n" not in msgs[0] and str(f) in msgs[0]
    assert f.read_text() == "user data\n"
    assert not _inside(cf.info.path, f)


def _inside(p: Path, d: Path) -> bool:
    return str(p).startswith(str(d) + os.sep)


def test_read_only_cache_dir_falls_back_to_a_private_cache(tmp_path):
    """An empty cache folder nobody may write into (a real read-only folder: a
    read-only bind mount when running as root, whom permissions do not stop)."""
    d = tmp_path / "ro_cache"
    d.mkdir()
    prefix: list[str] = []
    if os.geteuid() == 0:
        if shutil.which("unshare") is None or subprocess.run(
            ["unshare", "--mount", "true"], capture_output=True
        ).returncode != 0:
            pytest.skip("running as root without mount namespaces: no read-only folder can be made")
        # the bind mount lives only in the child's private mount namespace
        prefix = ["unshare", "--mount", "--propagation", "private", "sh", "-c",
                  f'mount --bind -o ro "{d}" "{d}" && exec "$@"', "sh"]
    else:
        d.chmod(0o555)
    try:
        rep = _report(_child("relcache_ro", d, prefix=prefix))
    finally:
        d.chmod(0o755)
    assert np.allclose(rep["y"], _expected())
    msgs = [m for m in rep["warnings"] if "unusable" in m]
    assert len(msgs) == 1 and "not writable" in msgs[0] and "\n" not in msgs[0]
    assert not _inside(Path(rep["path"]), d) and not list(d.iterdir())


# -- compiler identity ----------------------------------------------------------------


def _fake_cc(folder: Path, banner: str) -> None:
    folder.mkdir()
    cc = folder / "optcc"
    gcc = shutil.which("gcc")
    cc.write_text(f'#!/bin/sh\nif [ "$1" = "--version" ]; then echo "{banner}"; exit 0; fi\nexec {gcc} "$@"\n')
    cc.chmod(0o755)


def test_compiler_identity_is_in_the_key(cache_env, tmp_path, monkeypatch):
    """Another compiler behind the same name ($CC=optcc) does not reuse the objects
    of the first."""
    _fake_cc(tmp_path / "v1", "optcc 1.0")
    _fake_cc(tmp_path / "v2", "optcc 2.0")
    path = os.environ.get("PATH", "")
    monkeypatch.setenv("CC", "optcc")
    monkeypatch.setenv("PATH", f"{tmp_path / 'v1'}{os.pathsep}{path}")
    a = build.compile_function(_fn("relcache_id"))
    monkeypatch.setenv("PATH", f"{tmp_path / 'v2'}{os.pathsep}{path}")
    b = build.compile_function(_fn("relcache_id"))
    assert not b.info.cached and a.info.path != b.info.path
    assert np.allclose(b(X).ravel(), _expected())
    assert "optcc 2.0" in cache.compiler_identity("optcc")
    assert str(tmp_path / "v2" / "optcc") in cache.compiler_identity("optcc")
    # the identity function is what decides, not the name
    src, flags = "int f;", ("-O2",)
    k1 = build._build_key(src, "gcc", flags)
    monkeypatch.setattr(build, "compiler_identity", lambda cc: "gcc from elsewhere :: gcc 99")
    assert build._build_key(src, "gcc", flags) != k1


# -- stale temporaries ----------------------------------------------------------------


def test_stale_temporaries_are_cleaned_when_the_cache_is_opened(cache_env):
    old = time.time() - 2 * cache.STALE_TMP_S
    (cache_env / "sil").mkdir(parents=True)
    stale = [cache_env / f"x_abc.so{TMP_MARK}123.ab12", cache_env / "sil" / f"liby.so{TMP_MARK}9.zz"]
    stale_dir = cache_env / f"x_abc{TMP_MARK}123.q1"
    young = cache_env / f"z.so{TMP_MARK}5.cd"
    for p in stale + [young]:
        p.write_bytes(b"partial")
    stale_dir.mkdir()
    (stale_dir / "x_abc.c").write_text("int half")
    for p in stale + [stale_dir]:
        os.utime(p, (old, old))
    build.compile_function(_fn("relcache_stale"))
    cache.cache_subdir("sil")
    assert not any(p.exists() for p in stale + [stale_dir])
    assert young.exists()  # may belong to a live writer


# -- OSQP symbol list (a cached text artefact) -----------------------------------------


def test_edited_symbol_list_is_rebuilt(cache_env, tmp_path):
    from optctl.codegen.mpc_osqp import osqp_global_symbols

    d = tmp_path / "osqp"
    (d / "src").mkdir(parents=True)
    (d / "src" / "a.c").write_text("int solve_it(void) { return 1; }\ndouble shared_gain = 2.0;\n")
    assert osqp_global_symbols(d, "px") == ["shared_gain", "solve_it"]
    (txt,) = (cache_env / "osqp_names").glob("*.txt")
    txt.write_text("evil_name\n")
    with pytest.warns(RuntimeWarning, match="checksum"):
        assert osqp_global_symbols(d, "px") == ["shared_gain", "solve_it"]


# -- packages --------------------------------------------------------------------------


def _tiny_law(gain: float = 0.5) -> CasadiLaw:
    x = ca.SX.sym("x", 2)
    y = ca.SX.sym("y", 2)
    r = ca.SX.sym("r", 1)
    p = ca.SX.sym("p", 1)
    xn = p[0] * x + (1 - p[0]) * y + r[0]
    f = ca.Function("tiny", [x, y, r, p], [xn, xn, ca.SX(0), ca.SX(0, 1)],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    return CasadiLaw("relcache tiny", f, 1e-3, np.zeros(2), np.array([gain]))


def _tiny_traj(law=None):
    return np.linspace(0.0, 1.0, 40).reshape(20, 2), np.zeros((20, 1))


def _files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("route", ["content-hash", "quick-index"])
@pytest.mark.parametrize("damage", ["edited", "truncated"])
def test_damaged_cached_package_is_regenerated_not_copied(cache_env, tmp_path, route, damage):
    kw = ({"trajectory": _tiny_traj()} if route == "content-hash"
          else {"trajectory": _tiny_traj, "trajectory_id": "test:relcache-tiny"})
    ref = _files(pkg.generate_package(_tiny_law(), tmp_path / "first", **kw))
    (entry,) = [p for p in (cache_env / "packages").iterdir() if p.name != "index"]
    victim = entry / "relcache_tiny_core.c"
    if damage == "edited":
        victim.write_text(victim.read_text().replace("casadi", "kasadi", 1))
    else:
        victim.write_bytes(b"")
    with pytest.warns(RuntimeWarning, match="checksums") as rec:
        out = pkg.generate_package(_tiny_law(), tmp_path / "second", **kw)
    assert len([m for m in rec if "checksums" in str(m.message)]) == 1
    assert "\n" not in str(rec[0].message)
    assert _files(out) == ref
    # the damaged entry was replaced by an intact one: the next copy is silent and exact
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _files(pkg.generate_package(_tiny_law(), tmp_path / "third", **kw)) == ref


class _Interrupted(KeyboardInterrupt):
    pass


def _interrupting_files(monkeypatch, after: int) -> None:
    """Make package_files' result raise (Ctrl-C) after ``after`` files were written."""
    real = pkg.package_files

    class Files(dict):
        def items(self):
            for i, kv in enumerate(super().items()):
                if i == after:
                    raise _Interrupted()
                yield kv

    def files(*a, **k):
        return Files(real(*a, **k))

    monkeypatch.setattr(pkg, "package_files", files)


def test_interrupted_generation_leaves_no_output_folder(cache_env, tmp_path, monkeypatch):
    _interrupting_files(monkeypatch, after=4)
    out = tmp_path / "pkg"
    with pytest.raises(_Interrupted):
        pkg.generate_package(_tiny_law(), out, trajectory=_tiny_traj(), use_cache=False)
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name != "cache"] == []  # no temporary left


def test_interrupted_regeneration_keeps_the_previous_package(cache_env, tmp_path, monkeypatch):
    out = tmp_path / "pkg"
    pkg.generate_package(_tiny_law(), out, trajectory=_tiny_traj())
    (out / "notes.txt").write_text("mine\n")  # not generated: left alone
    before = _files(out)
    _interrupting_files(monkeypatch, after=6)
    with pytest.raises(_Interrupted):
        pkg.generate_package(_tiny_law(0.25), out, trajectory=_tiny_traj())
    assert _files(out) == before
    monkeypatch.undo()
    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(cache_env))
    pkg.generate_package(_tiny_law(0.25), out, trajectory=_tiny_traj())
    after = _files(out)
    assert after["notes.txt"] == b"mine\n" and after["relcache_tiny.h"] != before["relcache_tiny.h"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "pkg"]


KILL_CHILD = textwrap.dedent(
    """
    import os, signal, sys, pathlib
    import numpy as np
    sys.path.insert(0, sys.argv[2])
    from test_cache_reliability import _tiny_law, _tiny_traj
    from optctl.codegen import package as pkg
    real_open, n = pathlib.Path.open, [0]
    def open_(self, mode="r", *a, **k):
        if "w" in mode and self.name.endswith((".c", ".h")):
            n[0] += 1
            if n[0] == 5:
                os.kill(os.getpid(), signal.SIGKILL)
        return real_open(self, mode, *a, **k)
    pathlib.Path.open = open_
    pkg.generate_package(_tiny_law(), sys.argv[1], trajectory=_tiny_traj(), use_cache=False)
    """
)


def test_kill_9_midway_leaves_no_output_folder(tmp_path, monkeypatch):
    out = tmp_path / "pkg"
    r = subprocess.run([sys.executable, "-c", KILL_CHILD, str(out), str(Path(__file__).parent)],
                       env=dict(os.environ, OPTCTL_CACHE_DIR=str(tmp_path / "cache")),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    assert not out.exists()
    # what the killed run left is a hidden temporary sibling, removed once stale
    left = [p for p in tmp_path.iterdir() if p.name not in ("cache",)]
    assert left and all(p.name.startswith(f".pkg{TMP_MARK}") for p in left)
    old = time.time() - 2 * cache.STALE_TMP_S
    for p in left:
        os.utime(p, (old, old))
    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path / "cache"))
    pkg.generate_package(_tiny_law(), out, trajectory=_tiny_traj(), use_cache=False)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["pkg"]
