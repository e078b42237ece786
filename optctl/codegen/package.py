r"""Embedded C package generator for any :class:`optctl.protocol.CasadiLaw`.

:func:`generate_package` turns a law's step function

.. math::

    (u_k,\; x_{k+1},\; s_k,\; d_k) = f(x_k,\; y_k,\; r_k,\; p)

into a self-contained C99 package (``prefix`` = the law name, lower-cased and
sanitised, unless given):

==========================  =========================================================
``<prefix>.h``              public API: dimension macros, status enum (values of
                            :class:`optctl.protocol.Status` + ``E_ARG = -4``),
                            parameter-id enum, caller-owned workspace struct,
                            ``init/reset/step/set_param/get_param/set_params/
                            set_state/get_state/status_str/param_name``; documents
                            the bad-input policy.
``<prefix>.c``              the wrapper: workspace, hold-on-bad-input, status.
``<prefix>_core.c/.h``      CasADi-generated core (the step expanded to one SX
                            routine with common-subexpression elimination;
                            ``with_header``, every internal symbol prefixed
                            ``<prefix>_cs_``, ``avoid_stack``, no heap,
                            ``casadi_int = long long``).
``<prefix>_core_fb``        only for a law with a QP in its graph
                            (:class:`optctl.mpc.linear.QPCasadiLaw`): the same step
                            with "no QP solution" (its fallback branch), called by
                            the wrapper when the core returns non-zero (a generated
                            ``qrqp`` that did not converge).
``osqp/``, ``<prefix>_qp.*``  only for a law with a custom core
                            (``law.codegen_core``, :mod:`optctl.codegen.mpc_law`):
                            the vendored embedded OSQP (own flags, every symbol
                            renamed ``<prefix>_*``) and its wrapper; the core is
                            CasADi ``pre`` -> OSQP -> CasADi ``post``.
``<prefix>_testdata.c/.h``  a recorded Python trajectory (inputs, expected outputs,
                            per-channel scales), written with ``repr`` (exact).
``test_<prefix>.c``         replays it through the C; fails on a status difference
                            or a deviation ``> 1e-9`` x channel scale; checks the
                            bad-input policy.
``test_threads_<prefix>.c``  threaded replay (``make test``, CTest; ``make tsan`` under
                            ThreadSanitizer): threads with their own workspaces
                            replay the trajectory concurrently, offset in time;
                            every step must match (the library is re-entrant).
``fuzz_<prefix>.c``         random/adversarial inputs and parameters (``make
                            sanitize`` runs it under ASan/UBSan).
``bench_<prefix>.c``        step timing in C (median, p99, batch mean).
``main.c``                  minimal example.
``Makefile``, ``CMakeLists.txt``
``<prefix>.json``           manifest (dimensions, names, defaults, hashes, the
                            workspace layout) read by :mod:`optctl.codegen.sil`.
==========================  =========================================================

Reproducibility and caching: nothing depends on the clock or the machine; the
*source hash* written into every file is the SHA-256 of the law's serialized
``casadi.Function``, its defaults and names, the prefix, the test trajectory, the
generator and CasADi versions. The package is built once into
``$OPTCTL_CACHE_DIR/packages/<prefix>-<hash>`` (published by one rename, with a
checksum list :data:`CHECKSUMS`) and copied from there on the next request, each
file checked against its checksum; an edited or truncated entry is regenerated
with a one-line warning. The output folder itself is written as a temporary
sibling and renamed into place (complete or absent, never partial). For registry
targets an index keyed by the law alone (serialized function, defaults, names,
prefix, trajectory-maker name, generator) points at that folder, so a repeated
``generate(name)`` neither simulates nor records: it builds the law object and
copies files.

The test trajectory comes, in order of preference, from the ``trajectory``
argument, the target registry (:mod:`optctl.codegen.targets`) or a seeded
synthetic excitation (:func:`synthetic_trajectory`); it must give finite Python
outputs (else :class:`~optctl.exceptions.CodegenError`).

The CLI (``optctl codegen --list`` and ``optctl codegen NAME --out DIR``) calls
:func:`list_targets` and :func:`generate`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from optctl.codegen import templates as T
from optctl.codegen.cache import STALE_TMP_S, cache_subdir, warn_cache
from optctl.codegen.csource import sanitize_prefix, strip_unused_stdio
from optctl.fsutil import TMP_MARK, atomic_replace_dir, atomic_write_text, clean_stale_tmp, sha256_bytes
from optctl.exceptions import CodegenError
from optctl.protocol import CasadiLaw, Status

__all__ = [
    "GENERATOR_VERSION",
    "E_ARG",
    "CHECKSUMS",
    "generate_package",
    "package_files",
    "package_hash",
    "record_trajectory",
    "synthetic_trajectory",
    "sanitize_prefix",
    "list_targets",
    "generate",
]

GENERATOR_VERSION = "0.2.0"
E_ARG = -4  # C-only status: bad argument (NULL pointer, unknown id, non-finite setter value)

_STATUS_TEXT = {
    "OK": "ok",
    "SATURATED": "degraded: command saturated",
    "HELD": "degraded: command held",
    "MAX_ITER": "degraded: maximum iterations reached",
    "FALLBACK": "degraded: fallback law used",
    "E_NONFINITE": "error: non-finite input or result, command held",
    "E_NOT_INIT": "error: workspace not initialised, command zero",
    "E_SOLVER": "error: core/solver failed, command held",
    "E_ARG": "error: bad argument, command held",
}


def _c_ident(name: str, fallback: str) -> str:
    s = re.sub(r"[^0-9a-zA-Z_]+", "_", str(name)).strip("_").upper()
    return s if s else fallback


def _unique_idents(names: Sequence[str], n: int, stem: str) -> list[str]:
    if len(names) != n:
        return [f"{stem}{i}" for i in range(n)]
    out: list[str] = []
    seen: set[str] = set()
    for i, nm in enumerate(names):
        s = _c_ident(nm, f"{stem}{i}")
        if s[0].isdigit():
            s = f"{stem}{s}"
        if s in seen:
            s = f"{s}_{i}"
        seen.add(s)
        out.append(s)
    return out


def _num(v: float) -> str:
    """Exact C literal of a finite double (``repr`` round-trips)."""
    v = float(v)
    if not np.isfinite(v):
        raise CodegenError(f"non-finite value {v} cannot be written as generated data")
    s = repr(v)
    if "e" not in s and "." not in s and "inf" not in s:
        s += ".0"
    return s


def _c_array(vals: np.ndarray, per_line: int = 6) -> str:
    v = np.asarray(vals, dtype=float).reshape(-1)
    if v.size == 0:
        return "0.0"
    items = [_num(a) for a in v]
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return "\n    " + ",\n    ".join(lines) + "\n"


def _c_int_array(vals: Sequence[int], per_line: int = 20) -> str:
    items = [str(int(a)) for a in vals]
    if not items:
        return "0"
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return "\n    " + ",\n    ".join(lines) + "\n"


# ---------------------------------------------------------------------------
# trajectories


def synthetic_trajectory(law: CasadiLaw, n_steps: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    r"""A seeded open-loop excitation for laws without a recorded closed loop.

    Each channel is a sum of three sines of random phase (periods 20–200 samples)
    plus 1 % seeded noise, with unit amplitude; the reference channels likewise.
    Use a law-specific closed-loop trajectory (targets registry or the
    ``trajectory`` argument) wherever one exists: it exercises the law where it
    operates.
    """
    rng = np.random.default_rng(seed)
    k = np.arange(n_steps)[:, None]

    def sig(n: int) -> np.ndarray:
        if n == 0:
            return np.zeros((n_steps, 0))
        out = np.zeros((n_steps, n))
        for _ in range(3):
            per = rng.uniform(20, 200, n)
            ph = rng.uniform(0, 2 * np.pi, n)
            out += np.sin(2 * np.pi * k / per + ph) / 3
        return out + 0.01 * rng.standard_normal((n_steps, n))

    return sig(law.ny), sig(law.nr)


def record_trajectory(
    law: CasadiLaw, Y: np.ndarray, R: np.ndarray, params: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Run the Python law (CasADi VM) along ``(Y, R)`` and record every output.

    Returns
    -------
    dict
        ``x0, p, y, r, u, x (state after each step), status, diag`` arrays.

    Raises
    ------
    CodegenError
        If the shapes do not match the law or an output is non-finite.
    """
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if law.ny == 0:
        Y = Y.reshape(-1, 0) if Y.size == 0 else Y
    if Y.shape[1] != law.ny or R.shape[1] != law.nr or Y.shape[0] != R.shape[0]:
        raise CodegenError(
            f"trajectory shapes Y {Y.shape}, R {R.shape} do not match law {law.name!r} "
            f"(ny={law.ny}, nr={law.nr})"
        )
    N = Y.shape[0]
    p = law.default_params() if params is None else np.asarray(params, dtype=float)
    x = law.initial_state(Y[0] if law.ny else None)
    x0 = x.copy()
    nd = law.function.nnz_out(3)
    U = np.zeros((N, law.nu))
    X = np.zeros((N, law.nx))
    D = np.zeros((N, nd))
    S = np.zeros(N, dtype=int)
    f = law.function
    if getattr(law, "codegen_core", None) is not None:
        # a custom core (e.g. embedded OSQP) reproduces law.step, not law.function
        def f(x_, y_, r_, p_):
            u_, xn_, info_ = law.step(x_, y_, r_, p_)
            return u_, xn_, float(info_.status), info_.diag

    for k in range(N):
        u, xn, st, dg = f(x, Y[k], R[k], p)
        U[k] = np.asarray(ca.densify(u)).reshape(-1)
        X[k] = np.asarray(ca.densify(xn)).reshape(-1)
        D[k] = np.asarray(ca.densify(dg)).reshape(-1, order="F")[:nd] if nd else D[k]
        s = float(np.asarray(ca.densify(st)).reshape(-1)[0])
        if not np.isfinite(s):
            raise CodegenError(f"law {law.name!r}: non-finite status at step {k}")
        S[k] = int(s)
        x = X[k]
    for nm, arr in (("u", U), ("x_next", X), ("diag", D)):
        if not np.all(np.isfinite(arr)):
            k = int(np.argmax(~np.all(np.isfinite(arr.reshape(N, -1)), axis=1)))
            raise CodegenError(
                f"law {law.name!r}: non-finite {nm} at step {k} of the test trajectory; "
                "pass a trajectory inside the law's domain (trajectory=(Y, R))"
            )
    return {"x0": x0, "p": p, "y": Y, "r": R, "u": U, "x": X, "status": S, "diag": D}


# ---------------------------------------------------------------------------
# hashing and generation


def _core_function(law: CasadiLaw, prefix: str, f: ca.Function | None = None,
                   suffix: str = "core") -> ca.Function:
    f = law.function if f is None else f
    if f.size2_out(2) * f.size1_out(2) != 1:
        raise CodegenError(f"law {law.name!r}: status output must be a scalar")
    for i in range(4):
        if f.size2_in(i) != 1:
            raise CodegenError(f"law {law.name!r}: input {i} must be a column vector")
    names = (["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    if not getattr(law, "codegen_expand", True):
        # the law keeps its MX graph (e.g. a short-circuit branch that must not run
        # every step); its SX sub-functions become static C functions of the core
        xs = [ca.MX.sym(f.name_in(i), f.size1_in(i), 1) for i in range(4)]
        ys = [ca.densify(ca.reshape(y, y.numel(), 1)) for y in f.call(xs)]
        return ca.Function(f"{prefix}_{suffix}", xs, ys, *names)
    try:
        # SX: one flat routine, no nested call; common subexpressions merged (the
        # same operations on the same operands, so results are bit-identical)
        xs = [ca.SX.sym(f.name_in(i), f.size1_in(i), 1) for i in range(4)]
        ys = [ca.densify(ca.reshape(y, y.numel(), 1)) for y in f.call(xs)]
        return ca.Function(f"{prefix}_{suffix}", xs, ys, *names, {"cse": True})
    except Exception:  # noqa: BLE001 - MX-only nodes (solvers, callbacks) stay MX
        xs = [ca.MX.sym(f.name_in(i), f.size1_in(i), 1) for i in range(4)]
        ys = [ca.densify(ca.reshape(y, y.numel(), 1)) for y in f.call(xs)]
        return ca.Function(f"{prefix}_{suffix}", xs, ys, *names)


def _fallback_of(law: CasadiLaw) -> ca.Function | None:
    """The law's fallback step (``QPCasadiLaw.fallback_function``), if it has one."""
    fb = getattr(law, "fallback_function", None)
    return fb if isinstance(fb, ca.Function) else None


_strip_unused_stdio = strip_unused_stdio  # the old private name


def _casadi_core(law: CasadiLaw, P: str, note: str):
    """CasADi-generated core (and fallback core) of ``law``: ``(core_c, core_h, sizes, fb)``."""
    core = _core_function(law, P)
    fb = _fallback_of(law)
    cores = [core] if fb is None else [core, _core_function(law, P, fb, "core_fb")]
    sz_arg, sz_res, sz_iw, sz_w = (max(int(getattr(c, m)()) for c in cores)
                                   for m in ("sz_arg", "sz_res", "sz_iw", "sz_w"))
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(
            f"{P}_core",
            {"with_header": True, "prefix": f"{P}_cs_", "casadi_int": "long long", "avoid_stack": True},
        )
        for c in cores:
            cg.add(c)
        cg.generate(tmp + os.sep)
        core_c = _strip_unused_stdio((Path(tmp) / f"{P}_core.c").read_text())
        core_h = (Path(tmp) / f"{P}_core.h").read_text()
    if "malloc" in core_c or "stdio" in core_c or re.search(r"\bprintf\s*\(", core_c):
        raise CodegenError(f"CasADi core of {law.name!r} uses the heap or stdio; not embeddable")
    core_c = note + core_c
    core_h = note + core_h
    return core_c, core_h, (sz_arg, sz_res, sz_iw, sz_w), fb


def _vendor_blocks(P: str, cc: dict | None) -> dict[str, str]:
    """Makefile/CMake fragments for vendored solver sources (empty without, or when the
    custom core carries its solver inline: ``vendor_wrapper`` None, e.g. mpc_dense)."""
    # a custom core may add Makefile rules / CMake lines of its own extra files
    # (``make_extra`` / ``cmake_extra``, e.g. the split-RTI replay and phase bench of
    # optctl.codegen.nmpc_dense)
    mk_x, cm_x = ((cc or {}).get("make_extra", ""), (cc or {}).get("cmake_extra", ""))
    if cc is None or not cc.get("vendor_wrapper"):
        return {"VENDOR_MK": "VENDOR_OBJS =\nVENDOR_SAN_OBJS =\nVENDOR_TSAN_OBJS =\n" + mk_x, "VENDOR_CMAKE": cm_x,
                "VENDOR_CMAKE_OBJS": "", "VENDOR_FILES": ""}
    srcs = list(cc["vendor_srcs"])
    wrap = cc["vendor_wrapper"]
    mk = (
        "# vendored solver (OSQP embedded, every symbol renamed by osqp/" + P + "_osqp_names.h):\n"
        "# strict warnings like the rest (optctl edits OSQP's sources where they warned:\n"
        "# optctl.codegen.mpc_osqp._VENDOR_EDITS), -fPIC for the shared library\n"
        "VENDOR_INC = -Iosqp -Iosqp/inc/public -Iosqp/inc/private\n"
        "VENDOR_FLAGS = -std=c99 $(OPT) $(WARN) -fPIC $(VENDOR_INC) -include osqp/" + P + "_osqp_names.h\n"
        "VENDOR_SRCS = " + " \\\n\t".join(srcs) + "\n"
        "VENDOR_OBJS = $(VENDOR_SRCS:.c=.o) " + wrap[:-2] + ".o\n"
        "VENDOR_SAN_OBJS = $(VENDOR_SRCS:.c=.san.o) " + wrap[:-2] + ".san.o\n"
        "VENDOR_TSAN_OBJS = $(VENDOR_SRCS:.c=.tsan.o) " + wrap[:-2] + ".tsan.o\n"
        "osqp/%.san.o: osqp/%.c\n\t$(CC) $(VENDOR_FLAGS) $(SAN) -c $< -o $@\n"
        "osqp/%.tsan.o: osqp/%.c\n\t$(CC) $(VENDOR_FLAGS) $(TSAN) -c $< -o $@\n"
        "osqp/%.o: osqp/%.c\n\t$(CC) $(VENDOR_FLAGS) -c $< -o $@\n"
        + wrap[:-2] + ".o: " + wrap + "\n\t$(CC) $(CFLAGS) -fPIC $(VENDOR_INC) -c " + wrap + " -o $@\n"
        + wrap[:-2] + ".san.o: " + wrap + "\n\t$(CC) $(CFLAGS) $(SAN) $(VENDOR_INC) -c " + wrap + " -o $@\n"
        + wrap[:-2] + ".tsan.o: " + wrap + "\n\t$(CC) $(CFLAGS) $(TSAN) $(VENDOR_INC) -c " + wrap + " -o $@\n"
    )
    cm = (
        "# vendored solver (OSQP embedded, strict warnings; symbols renamed by the force-included header)\n"
        "add_library(" + P + "_vendor OBJECT\n" + "".join(f"  {f}\n" for f in srcs) + ")\n"
        "target_include_directories(" + P + "_vendor PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/osqp "
        "${CMAKE_CURRENT_SOURCE_DIR}/osqp/inc/public ${CMAKE_CURRENT_SOURCE_DIR}/osqp/inc/private)\n"
        "set_target_properties(" + P + "_vendor PROPERTIES POSITION_INDEPENDENT_CODE ON)\n"
        "if(CMAKE_C_COMPILER_ID MATCHES \"GNU|Clang\")\n"
        "  target_compile_options(" + P + "_vendor PRIVATE -O2 ${OPTCTL_WARN} -include \"${CMAKE_CURRENT_SOURCE_DIR}/osqp/" + P
        + "_osqp_names.h\")\nendif()\n"
        "add_library(" + P + "_qpw OBJECT " + wrap + ")\n"
        "target_include_directories(" + P + "_qpw PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/osqp "
        "${CMAKE_CURRENT_SOURCE_DIR}/osqp/inc/public ${CMAKE_CURRENT_SOURCE_DIR}/osqp/inc/private)\n"
        "target_compile_options(" + P + "_qpw PRIVATE ${OPTCTL_WARN})\n"
        "set_target_properties(" + P + "_qpw PROPERTIES POSITION_INDEPENDENT_CODE ON)\n"
    )
    man = {"srcs": srcs, "wrapper": wrap, "inc": ["osqp", "osqp/inc/public", "osqp/inc/private"],
           "include": f"osqp/{P}_osqp_names.h"}
    return {"_manifest": man, "VENDOR_MK": mk + mk_x, "VENDOR_CMAKE": cm + cm_x,
            "VENDOR_CMAKE_OBJS": " $<TARGET_OBJECTS:" + P + "_vendor> $<TARGET_OBJECTS:" + P + "_qpw>",
            "VENDOR_FILES": " ".join(srcs + [wrap])}


def _extra_hash(law: CasadiLaw) -> str:
    """Digest of what a custom core depends on beyond ``law.function``."""
    parts = getattr(law, "codegen_hash_parts", None)
    if parts is None:
        return ""
    h = hashlib.sha256()
    for b in parts():
        h.update(b)
        h.update(b"\0")
    return h.hexdigest()


def _expand_tag(law: CasadiLaw) -> str:
    """Part of the hashes: empty for the default SX expansion (keeps existing hashes)."""
    return "" if getattr(law, "codegen_expand", True) else "codegen_expand=False"


def package_hash(law: CasadiLaw, prefix: str, traj: dict[str, np.ndarray]) -> str:
    """SHA-256 identifying everything the generated package depends on."""
    h = hashlib.sha256()
    for part in (
        GENERATOR_VERSION,
        ca.__version__,
        prefix,
        law.name,
        repr(law.dt_s),
        law.function.serialize(),
        _fallback_of(law).serialize() if _fallback_of(law) is not None else "",
        _extra_hash(law),
        json.dumps(_names(law), sort_keys=True) + _expand_tag(law),
        repr([int(s) for s in Status]) + repr([s.name for s in Status]),
        T.HEADER,
        T.WRAPPER,
        T.TEST,
        T.TEST_THREADS,
        T.FUZZ,
        T.BENCH,
        T.MAKEFILE,
        T.CMAKE,
        T.EXAMPLE,
        T.TESTDATA_H,
    ):
        h.update(part.encode())
        h.update(b"\0")
    for k in sorted(traj):
        a = np.ascontiguousarray(traj[k], dtype=float)
        h.update(k.encode())
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    h.update(np.ascontiguousarray(law._x0, dtype=float).tobytes())  # the reset state
    return h.hexdigest()


def _names(law: CasadiLaw) -> dict[str, list[str]]:
    return {
        "x": list(getattr(law, "x_names", ())),
        "y": list(law.y_names),
        "r": list(law.r_names),
        "u": list(law.u_names),
        "p": list(getattr(law, "p_names", None) or getattr(law, "param_names", None) or ()),
        "diag": list(law.diag_names),
    }


def _status_members() -> list[tuple[str, int]]:
    members = [(s.name, int(s)) for s in Status]
    if "E_ARG" not in {n for n, _ in members}:
        if E_ARG in {v for _, v in members}:
            raise CodegenError(f"Status already uses {E_ARG}; the C-only E_ARG needs a new value")
        members.append(("E_ARG", E_ARG))
    return members


def _ws_layout(nx: int, ny: int, nu: int, np_: int, nd: int, sz: tuple[int, int, int, int]) -> list[list]:
    a = lambda n: max(1, int(n))  # noqa: E731
    return [
        ["x", "double", a(nx)],
        ["p", "double", a(np_)],
        ["u_hold", "double", a(nu)],
        ["x_next", "double", a(nx)],
        ["u_core", "double", a(nu)],
        ["diag", "double", a(nd)],
        ["status_core", "double", 0],
        ["arg", "pointer", a(sz[0])],
        ["res", "pointer", a(sz[1])],
        ["iw", "longlong", a(sz[2])],
        ["w", "double", a(sz[3])],
        ["n_steps", "ulong", 0],
        ["n_held", "ulong", 0],
        ["valid", "int", 0],
        ["magic", "int", 0],
    ]


def package_files(
    law: CasadiLaw, prefix: str, traj: dict[str, np.ndarray], src_hash: str
) -> dict[str, str]:
    """Render every file of the package (name -> text). Pure: no file system writes
    except a temporary folder for the CasADi code generator."""
    P, U = prefix, prefix.upper()
    note = f"/* optctl codegen {GENERATOR_VERSION}: core of \"{law.name}\", source hash {src_hash}. */\n"
    custom = getattr(law, "codegen_core", None)
    vendor = _vendor_blocks(P, None)
    extra_files: dict[str, str] = {}
    fb = None
    if custom is not None:  # a core written around a vendored solver (optctl.codegen.mpc_law)
        cc = custom(P, note)
        core_c, core_h = cc["core_c"], cc["core_h"]
        sz_arg, sz_res, sz_iw, sz_w = cc["sizes"]
        extra_files = dict(cc["files"])
        vendor = _vendor_blocks(P, cc)
    else:
        core_c, core_h, (sz_arg, sz_res, sz_iw, sz_w), fb = _casadi_core(law, P, note)
    nx, ny, nr, nu, np_ = law.nx, law.ny, law.nr, law.nu, law.np_
    nd = law.function.nnz_out(3)
    names = _names(law)
    pid = _unique_idents(names["p"], np_, "P")
    members = _status_members()
    status_enum = ",\n".join(f"    {U}_{n} = {v}" for n, v in members)
    status_cases = "\n".join(
        f'    case {U}_{n}:\n        return "{_STATUS_TEXT.get(n, n.lower())}";' for n, v in members
    )
    param_enum = "".join(f"    {U}_P_{s} = {i},\n" for i, s in enumerate(pid)) + f"    {U}_P_COUNT = {np_}"
    index_enums = ""
    for key, n, stem in (("y", ny, "Y"), ("r", nr, "R"), ("u", nu, "U"), ("diag", nd, "DIAG"), ("x", nx, "X")):
        if len(names[key]) == n and n > 0:
            ids = _unique_idents(names[key], n, stem)
            body = ",\n".join(f"    {U}_{stem}_{s} = {i}" for i, s in enumerate(ids))
            index_enums += f"\n/* indices into {key} */\nenum {{\n{body}\n}};\n"
    pname_list = [names["p"][i] if len(names["p"]) == np_ else f"p{i}" for i in range(np_)]
    pnames = ", ".join(f'"{x}"' for x in pname_list) or '"?"'
    vals = {
        "P": P,
        "U": U,
        "LAW": law.name,
        "GENVER": GENERATOR_VERSION,
        "CASADI": ca.__version__,
        "HASH": src_hash,
        "HASHSHORT": src_hash[:16],
        "NX": str(nx),
        "NY": str(ny),
        "NR": str(nr),
        "NU": str(nu),
        "NP": str(np_),
        "ND": str(nd),
        "DT": _num(law.dt_s),
        "SZ_ARG": str(sz_arg),
        "SZ_RES": str(sz_res),
        "SZ_IW": str(sz_iw),
        "SZ_W": str(sz_w),
        "STATUS_ENUM": status_enum,
        "STATUS_CASES": status_cases,
        "PARAM_ENUM": param_enum,
        "INDEX_ENUMS": index_enums,
        "FIRSTP": pid[0] if pid else "COUNT",
        "X0": _c_array(law._x0),
        "P0": _c_array(law._p0),
        "PNAMES": pnames,
        "PNAME_LEN": str(1 + max([len(x.encode()) for x in pname_list] + [1])),
        "TDN": str(len(traj["status"])),
        **{k: v for k, v in vendor.items() if not k.startswith("_")},
        "TD_RTOL": repr(float(getattr(law, "codegen_tolerance", (1e-9, 0.0))[0])),
        "TD_ATOL": repr(float(getattr(law, "codegen_tolerance", (1e-9, 0.0))[1])),
        "FALLBACK_CALL": (
            "" if fb is None else
            "    if (rc != 0) {\n"
            "        /* the QP of the core failed: the same step with \"no QP solution\" */\n"
            f"        rc = {P}_core_fb(ws->arg, ws->res, ws->iw, ws->w, 0);\n"
            "    }\n"
        ),
    }
    files = {
        f"{P}.h": T.render(T.HEADER, vals),
        f"{P}.c": T.render(T.WRAPPER, vals),
        f"{P}_core.c": core_c,
        f"{P}_core.h": core_h,
        f"{P}_testdata.h": T.render(T.TESTDATA_H, vals),
        f"test_{P}.c": T.render(T.TEST, vals),
        f"test_threads_{P}.c": T.render(T.TEST_THREADS, vals),
        f"fuzz_{P}.c": T.render(T.FUZZ, vals),
        f"bench_{P}.c": T.render(T.BENCH, vals),
        "main.c": T.render(T.EXAMPLE, vals),
        "Makefile": T.render(T.MAKEFILE, vals),
        "CMakeLists.txt": T.render(T.CMAKE, vals),
    }

    def scale(a: np.ndarray) -> np.ndarray:
        return np.max(np.abs(a), axis=0) if a.size else np.zeros(a.shape[1] if a.ndim > 1 else 0)

    td = [
        f"/* {P}_testdata.c -- recorded Python trajectory of \"{law.name}\" (optctl codegen "
        f"{GENERATOR_VERSION}).\n * Source hash: {src_hash}. Generated; do not edit. */",
        f'#include "{P}_testdata.h"',
        "",
    ]
    for nm, key in (("x0", "x0"), ("p", "p")):
        td.append(f"const double {P}_td_{nm}[{U}_ALLOC({U}_N{'X' if key == 'x0' else 'P'})] = {{{_c_array(traj[key])}}};")
    dims = {"y": "NY", "r": "NR", "u": "NU", "x": "NX", "diag": "NDIAG"}
    for key, dim in dims.items():
        td.append(
            f"const double {P}_td_{key}[{U}_ALLOC({U}_TD_N * {U}_{dim})] = {{{_c_array(traj[key])}}};"
        )
    td.append(f"const int {P}_td_status[{U}_TD_N] = {{{_c_int_array(traj['status'])}}};")
    for key, dim in (("u", "NU"), ("x", "NX"), ("diag", "NDIAG")):
        td.append(
            f"const double {P}_td_{key}_scale[{U}_ALLOC({U}_{dim})] = {{{_c_array(scale(traj[key]))}}};"
        )
    files[f"{P}_testdata.c"] = "\n".join(td) + "\n"
    files.update(extra_files)
    manifest = {
        "generator": "optctl codegen",
        "generator_version": GENERATOR_VERSION,
        "casadi_version": ca.__version__,
        "law": law.name,
        "prefix": P,
        "source_hash": src_hash,
        "dt_s": law.dt_s,
        "dims": {"nx": nx, "ny": ny, "nr": nr, "nu": nu, "np": np_, "ndiag": nd},
        "casadi_work": {"sz_arg": sz_arg, "sz_res": sz_res, "sz_iw": sz_iw, "sz_w": sz_w},
        "names": names,
        "x0": [float(v) for v in law._x0],
        "p0": [float(v) for v in law._p0],
        "status": {n: v for n, v in members},
        "ws_layout": _ws_layout(nx, ny, nu, np_, nd, (sz_arg, sz_res, sz_iw, sz_w)),
        "files": sorted(list(files) + [f"{P}.json"]),
        "test_steps": int(len(traj["status"])),
        "vendor": vendor.get("_manifest", {}),
    }
    files[f"{P}.json"] = json.dumps(manifest, indent=1, sort_keys=True) + "\n"
    return files


def _quick_key(law: CasadiLaw, prefix: str, trajectory_id: str) -> str:
    """Hash of everything but the recorded data, for a registry trajectory maker.

    The recorded outputs are a pure function of the law and the inputs, and the
    inputs of a registered maker are a deterministic function of the law and the
    maker (named by ``trajectory_id``), so this identifies the package without
    re-running the closed loop.
    """
    h = hashlib.sha256()
    for part in (GENERATOR_VERSION, ca.__version__, prefix, law.name, repr(law.dt_s), trajectory_id,
                 law.function.serialize(),
                 _fallback_of(law).serialize() if _fallback_of(law) is not None else "",
                 _extra_hash(law),
                 json.dumps(_names(law), sort_keys=True) + _expand_tag(law),
                 T.HEADER + T.WRAPPER + T.TEST + T.TEST_THREADS + T.FUZZ + T.BENCH + T.MAKEFILE + T.CMAKE + T.EXAMPLE + T.TESTDATA_H):
        h.update(part.encode() + b"\0")
    for a in (law._x0, law._p0):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


def _source_digest(fn: Callable) -> str:
    """Digest of the source files a trajectory maker lives in (its module and
    :mod:`optctl.codegen.trajectories`), so that editing a maker invalidates the quick
    index instead of reusing a package recorded with the old inputs."""
    import inspect

    from optctl.codegen import trajectories

    h = hashlib.sha256()
    for obj in (fn, trajectories):
        try:
            h.update(Path(inspect.getsourcefile(obj) or "").read_bytes())
        except (TypeError, OSError):
            h.update(repr(obj).encode())
    return h.hexdigest()[:16]


#: Checksum list inside every cached package folder (``sha256sum`` format, one line
#: per file of the manifest); not part of the package, never copied out.
CHECKSUMS = ".optctl-sha256"


def _checksum_text(files: dict[str, bytes]) -> str:
    return "".join(f"{sha256_bytes(files[n])}  {n}\n" for n in sorted(files))


def _safe_relpath(name: str) -> bool:
    parts = Path(name).parts
    return bool(parts) and not Path(name).is_absolute() and ".." not in parts


def _discard_cached(cached: Path) -> None:
    """Remove a cached package folder: renamed aside first (one atomic step, so no
    reader finds it half deleted), then deleted."""
    aside = cached.with_name(f"{cached.name}{TMP_MARK}{os.getpid()}.{os.urandom(4).hex()}.discard")
    try:
        os.rename(cached, aside)
    except OSError:
        return
    shutil.rmtree(aside, ignore_errors=True)


def _copy_cached(cached: Path, P: str, out: Path) -> bool:
    """Copy the cached package ``cached`` into ``out`` if it is intact.

    Every file is read once, checked against the folder's :data:`CHECKSUMS` and only
    then written; the manifest's file list must equal the checksummed one. A missing
    folder gives ``False``; a folder that fails (edited, truncated, files missing, or
    written by an older optctl without checksums) is removed from the cache — with one
    warning line unless it merely predates the checksums — and ``False`` returned, so
    the caller regenerates the package. ``out`` may hold part of the copy then.
    """
    if not cached.is_dir():
        return False
    try:
        sums = (cached / CHECKSUMS).read_text(encoding="utf-8")
    except FileNotFoundError:
        _discard_cached(cached)  # an older optctl's entry: unverifiable, rebuilt silently
        return False
    except (OSError, UnicodeDecodeError):
        sums = ""
    want = {}
    for line in sums.splitlines():
        digest, _, name = line.partition("  ")
        want[name] = digest
    try:
        mf = (cached / f"{P}.json").read_bytes()
        if sha256_bytes(mf) != want.get(f"{P}.json"):
            raise ValueError(f"{P}.json")
        names = json.loads(mf)["files"]
        if sorted(names) != sorted(want) or not all(_safe_relpath(n) for n in names):
            raise ValueError("file list differs from the manifest")
        for name in names:
            b = mf if name == f"{P}.json" else (cached / name).read_bytes()
            if sha256_bytes(b) != want[name]:
                raise ValueError(name)
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            (out / name).write_bytes(b)
    except (OSError, ValueError, KeyError, TypeError) as e:
        warn_cache(f"optctl cache: cached package {cached} fails its checksums ({type(e).__name__}: {e}); "
                   "regenerating it")
        _discard_cached(cached)
        return False
    return True


def _publish_cached(root: Path, name: str, files: dict[str, bytes]) -> None:
    """Put ``files`` (with their checksums) into the cache as ``root/name``, built in a
    private folder and renamed into place; a concurrent writer that won is kept."""
    cached = root / name
    if cached.is_dir() and (cached / CHECKSUMS).exists():
        return
    tmp = Path(tempfile.mkdtemp(prefix=f"{name}{TMP_MARK}{os.getpid()}.", dir=root))
    try:
        for fname, b in files.items():
            (tmp / fname).parent.mkdir(parents=True, exist_ok=True)
            (tmp / fname).write_bytes(b)
        (tmp / CHECKSUMS).write_text(_checksum_text(files), encoding="utf-8")
        try:
            os.rename(tmp, cached)  # atomic publish of the complete folder
        except OSError:
            if cached.is_dir() and not (cached / CHECKSUMS).exists():
                _discard_cached(cached)  # an unverifiable leftover: replace it
                os.rename(tmp, cached)
            else:
                raise
    except OSError:
        pass  # a concurrent writer won, or the cache is read-only: the package is out already
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _inside(a: Path, b: Path) -> bool:
    """``True`` when ``a`` is ``b`` or lies inside it."""
    try:
        a.relative_to(b)
        return True
    except ValueError:
        return False


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _stage_out(out: Path) -> Path:
    """A private sibling ``.<name>.tmp.<pid>.<rand>`` of ``out`` to write the package
    into; temporary siblings of ``out`` older than an hour (a killed run) are removed."""
    parent = out.parent
    parent.mkdir(parents=True, exist_ok=True)
    clean_stale_tmp(parent, STALE_TMP_S, dirs=True, prefix=f".{out.name}{TMP_MARK}")
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}{TMP_MARK}{os.getpid()}.", dir=parent))
    mask = os.umask(0o022)
    os.umask(mask)
    os.chmod(stage, 0o777 & ~mask)  # mkdtemp's 0o700 would become out's mode
    return stage


def _publish_out(stage: Path, out: Path) -> None:
    """Make the complete package in ``stage`` the folder ``out`` in one rename.

    Files of an existing ``out`` that the package does not write are kept (hard
    links, or copies, into the stage before the swap). Only when ``out`` holds the
    working directory (``--out .``), which cannot be swapped, are the files moved in
    one by one (each atomically)."""
    if out.exists() and not out.is_dir():
        raise CodegenError(f"output path {out} is a file; give a folder")
    if out.is_dir() and _inside(Path.cwd().resolve(), out):
        for f in sorted(stage.rglob("*")):
            if f.is_file():
                dst = out / f.relative_to(stage)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(f, dst)
        shutil.rmtree(stage, ignore_errors=True)
        return
    if out.is_dir():
        ours = {p.name for p in stage.iterdir()}
        for p in out.iterdir():
            if p.name in ours:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.copytree(p, stage / p.name, symlinks=True, copy_function=_link_or_copy)
            elif p.is_symlink():
                os.symlink(os.readlink(p), stage / p.name)
            else:
                _link_or_copy(str(p), str(stage / p.name))
    atomic_replace_dir(stage, out)


def _read_index(index: Path, P: str) -> str | None:
    try:
        name = index.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        return None
    return name if re.fullmatch(re.escape(P) + r"-[0-9a-f]{20}", name) else None


def generate_package(
    law: CasadiLaw,
    out_dir: str | os.PathLike,
    prefix: str | None = None,
    *,
    trajectory: tuple[np.ndarray, np.ndarray] | Callable[[CasadiLaw], tuple[np.ndarray, np.ndarray]] | None = None,
    trajectory_id: str | None = None,
    use_cache: bool = True,
) -> Path:
    """Emit the embedded C package of ``law`` into ``out_dir``.

    Parameters
    ----------
    law : CasadiLaw
        Any step-protocol law. Optional attributes ``p_names`` (or ``param_names``)
        and ``x_names`` name the parameter ids and state indices in the header;
        ``codegen_expand = False`` keeps the law's MX graph in the core instead of
        expanding it to one SX routine (for short-circuit branches, e.g. a QP
        fallback that must run only when needed).
    out_dir : path
        Folder to write (created; existing generated files are overwritten, other
        files are left alone). The package is written into a temporary sibling
        folder and renamed into place, so an interruption (``kill -9``, Ctrl-C, an
        error) at any moment leaves ``out_dir`` complete — old or new — or absent.
    prefix : str, optional
        C prefix of every symbol and file; default ``sanitize_prefix(law.name)``.
    trajectory : (Y, R) or callable, optional
        Measurements and references to record the Python reference on for the C
        test, or a maker ``law -> (Y, R)``; default: the registry's maker for this
        law name, else :func:`synthetic_trajectory`.
    trajectory_id : str, optional
        Names a deterministic maker; with it a cached package is found from the law
        alone, without running the maker (what :func:`generate` uses).
    use_cache : bool
        Reuse ``$OPTCTL_CACHE_DIR/packages/<prefix>-<hash>`` (default). ``False``
        regenerates from scratch (used to check byte-identical regeneration).

    Returns
    -------
    pathlib.Path
        ``out_dir``.
    """
    if not isinstance(law, CasadiLaw):
        raise CodegenError(f"generate_package needs a CasadiLaw, got {type(law).__name__}")
    P = sanitize_prefix(law.name) if prefix is None else sanitize_prefix(prefix)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CodegenError(f"output path {out} is a file; give a folder")
    dest = out.resolve()
    root = cache_subdir("packages") if use_cache else None
    index = None
    if trajectory is None:
        from optctl.codegen.targets import trajectory_for

        maker = trajectory_for(law.name)
        if maker is not None:
            trajectory, trajectory_id = maker, trajectory_id or f"registry:{law.name}"
        else:
            trajectory, trajectory_id = synthetic_trajectory, trajectory_id or "synthetic:200:0"
    if callable(trajectory) and trajectory_id is not None and root is not None:
        trajectory_id = trajectory_id + ":" + _source_digest(trajectory)
        index = cache_subdir("packages", "index") / _quick_key(law, P, trajectory_id)
        hit = _read_index(index, P)
        if hit is not None:
            stage = _stage_out(dest)
            try:
                if _copy_cached(root / hit, P, stage):
                    _publish_out(stage, dest)
                    return out
            finally:
                if stage.exists():
                    shutil.rmtree(stage, ignore_errors=True)
    if callable(trajectory):
        from optctl.sim.loop import CONTROLLER_BACKEND

        # record with the Python law: a maker that simulates must not re-enter code
        # generation through the C backend (optctl run --backend c, nothing cached)
        tok = CONTROLLER_BACKEND.set("casadi")
        try:
            trajectory = trajectory(law)
        finally:
            CONTROLLER_BACKEND.reset(tok)
    traj = record_trajectory(law, *trajectory)
    src_hash = package_hash(law, P, traj)
    name = f"{P}-{src_hash[:20]}"
    files: dict[str, bytes] | None = None
    # the package is written into a private sibling of out and renamed into place:
    # an interruption at any moment leaves out complete (old or new) or absent
    stage = _stage_out(dest)
    try:
        if root is None or not _copy_cached(root / name, P, stage):
            shutil.rmtree(stage)  # drop a partial copy of a corrupt entry
            stage.mkdir(mode=0o777)
            files = {f: t.encode("utf-8") for f, t in package_files(law, P, traj, src_hash).items()}
            for fname, b in files.items():
                (stage / fname).parent.mkdir(parents=True, exist_ok=True)
                (stage / fname).write_bytes(b)
        _publish_out(stage, dest)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
    if root is not None:
        if files is not None:
            _publish_cached(root, name, files)
        if index is not None:
            try:
                atomic_write_text(index, name + "\n")
            except OSError:
                pass  # a read-only cache only costs the quick look-up next time
    return out


# ---------------------------------------------------------------------------
# CLI entry points


def _qp_targets() -> dict[str, tuple[str, Callable[[str | os.PathLike], Path]]]:
    """Generatable QP solvers that are not ``CasadiLaw`` s (OSQP embedded C)."""

    def mpc(n: int, name: str):
        def make(out_dir):
            from optctl.codegen.mpc_osqp import embedded_rho, generate_mpc_qp, platform_mpc, record_qp_sequence

            m, mdl = platform_mpc(20, n=n)
            seq = record_qp_sequence(m, mdl, 150, seed=1)
            return generate_mpc_qp(m, out_dir, name, embedded_rho(seq), seq)

        return make

    return {
        "mpc20_osqp": ("linear MPC QP (masked outer-loop model, 6 legs, N = 20) as OSQP embedded C, "
                       "vectors mode", mpc(6, "mpc20_osqp")),
        "mpc20_osqp_leg": ("linear MPC QP of one leg (N = 20) as OSQP embedded C, vectors mode",
                           mpc(1, "mpc20_osqp_leg")),
    }


def list_targets() -> list[tuple[str, str]]:
    """``(name, description)`` of every generatable target, sorted by name.

    ``optctl codegen --list`` prints one ``name  description`` line per entry: the
    law registry (:mod:`optctl.codegen.targets`) plus the OSQP-embedded QP solvers.
    """
    from optctl.codegen.targets import targets

    rows = [(name, t[0]) for name, t in targets().items()]
    rows += [(name, t[0]) for name, t in _qp_targets().items()]
    return sorted(rows)


def generate(name: str, out_dir: str | os.PathLike, rig=None, gains: dict[str, float] | None = None) -> Path:
    """Build target ``name`` and generate its package into ``out_dir``.

    Parameters
    ----------
    name : str
        Target name (``optctl codegen --list``).
    out_dir : path
        Package folder.
    rig : Rig, str or path, optional
        Build the law for this rig (an :class:`optctl.rig.Rig`, a built-in rig name or
        a ``.toml`` rig file) and record the replay trajectory on its simulated plant.
        Only targets registered with ``rig_legs`` accept one
        (:func:`optctl.codegen.targets.rig_legs`).
    gains : dict, optional
        ``{parameter name: value}`` set as the law's default parameters (names of
        ``law.param_names``, as saved by the experiments' tuning).

    The package cache key includes the rig's content hash and the gains.

    Raises
    ------
    CodegenError
        If ``name`` is not a known target (the message lists them), or it is tied to
        one rig by nature / needs another number of legs than ``rig`` has.
    ConfigError
        A bad rig file or an unknown gain name.
    """
    from optctl.codegen.targets import TIED_TO, rig_legs, targets, trajectory_for

    qp = _qp_targets()
    if name in qp:
        if rig is not None or gains:
            raise CodegenError(f"codegen target {name!r} is a fixed QP benchmark: it takes no rig and no gains")
        return qp[name][1](out_dir)
    reg = targets()
    if name not in reg:
        raise CodegenError(f"unknown codegen target {name!r}; known: {', '.join(n for n, _ in list_targets())}")
    _, factory = reg[name]
    maker: Callable | None = trajectory_for(name)
    tid_extra = ""
    if rig is not None:
        from optctl.rig import Rig

        rig = Rig.coerce(rig)
        need = rig_legs(name)
        if need is None:
            ok_names = ", ".join(sorted(rig_legs()))
            own, why = TIED_TO.get(name, (None, None))
            tied = f"tied to the {own} rig by nature ({why})" if own else "tied to its own rig"
            raise CodegenError(f"codegen target {name!r} is {tied} and does not accept a rig "
                               f"(rig {rig.name!r} has {rig.n_legs} legs); targets that do: {ok_names}")
        if need != rig.n_legs:
            raise CodegenError(f"codegen target {name!r} needs a {need}-leg rig; rig {rig.name!r} has {rig.n_legs} legs")
        law = factory(rig)
        if maker is not None:
            inner, rig_ = maker, rig

            def maker(law, _inner=inner, _rig=rig_):  # noqa: F811 - the rig's trajectory
                return _inner(law, _rig)

            tid_extra += f":maker={_source_digest(inner)}"
        tid_extra += f":rig={rig.content_hash}"
    else:
        law = factory()
    if gains:
        from optctl.rig import apply_gains

        law = apply_gains(law, gains, what=f"codegen target {name!r}")
        tid_extra += ":gains=" + json.dumps({k: float(v) for k, v in sorted(gains.items())}, sort_keys=True)
    if maker is None:
        maker, tid = synthetic_trajectory, "synthetic:200:0"
    else:
        tid = f"registry:{name}"
    return generate_package(law, out_dir, prefix=name, trajectory=maker, trajectory_id=tid + tid_extra)
