r"""Controller FMUs: any codegen target as an FMI 2.0 / 3.0 co-simulation FMU.

:func:`build_controller_fmu` generates the target's embedded C package
(:func:`optctl.codegen.package.generate`, the same package ``optctl codegen`` writes)
and wraps *that* package — its ``<P>_init/reset/step/set_param`` — in an FMI layer
(:mod:`optctl.fmi._layers`); there is no second implementation of the law.

Variables (value references from 1, in this order)

=================  ==========  ============  ==================================================
name               causality   variability   meaning
=================  ==========  ============  ==================================================
``y.<name>``       input       continuous    measurement channel (start 0)
``r.<name>``       input       continuous    reference channel (start 0)
``u.<name>``       output      discrete      command (the package's hold value on error)
``diag.<name>``    output      discrete      diagnostics (0 on hold)
``status``         output      discrete      package status (Integer; 0 ok, > 0 degraded, < 0 error)
``n_held``         output      discrete      periods held since initialisation (Integer)
``<param name>``   parameter   tunable       law parameter, its real name, unit and default
``x.<name>``       local       discrete      law state after the last period
``x0.<name>``      parameter   fixed         law state at initialisation / reset (default: the
                                             package's x0)
=================  ==========  ============  ==================================================

Names without a declared channel name become ``y[i]`` etc.; units come from the
names' unit suffixes (``_m``, ``_Pa``, ``_N``, ``_per_s``, ... :func:`optctl.fmi._build.unit_of`)
and are declared in ``UnitDefinitions``.

Timing: the communication step is the control period ``dt_s``
(``canHandleVariableCommunicationStepSize = false``); ``doStep(t, k dt)`` runs ``k``
periods with the inputs held. After a ``doStep`` from ``t`` the outputs are the
command computed from the inputs set at ``t`` (a co-simulation FMU has no direct
feed-through), so a master closing a loop sets the plant's measurement, steps the
controller, then feeds its command to the plant for the same period.

Status: the package's status is the ``status`` output; a negative one (error: non-finite
input or result, solver failure) makes that ``doStep`` return ``fmi2Error`` /
``fmi3Error`` with the outputs at the package's hold values (never NaN); a positive one
(degraded but valid: saturated, max iterations, fallback) returns ``fmi2Warning`` /
``fmi3Warning``. A rejected parameter (non-finite) is an ``fmi2Error`` of the setter,
the parameter unchanged. ``fmi2Reset`` / ``fmi3Reset`` return to the instantiated state
(default parameters, ``x0``); re-initialisation then restarts the law.

The archive holds ``sources/`` (the package's library sources and the wrapper; FMI 3:
``buildDescription.xml``), ``binaries/linux64/<P>.so`` and
``resources/replay.json`` (the package's recorded Python trajectory, for
:func:`replay_data`).
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from optctl.exceptions import CodegenError, ConfigError
from optctl.fmi import _build as B
from optctl.fmi._layers import FMI2_LAYER, FMI3_LAYER

__all__ = ["build_controller_fmu", "build_law_fmu", "controller_variables", "replay_data", "package_replay"]

_MODEL_C = r"""/* fmu_@P@.c -- FMI @FMI@ co-simulation wrapper of the generated controller package "@P@"
 * (optctl fmu, see optctl.fmi.controller). Model part: value references -> the package's
 * workspace; the FMI layer follows. Do not edit: regenerate instead. */
#include <stdio.h>
#include <string.h>
#include <math.h>
#include "@P@.h"

#define MODEL_DT_S @U@_DT_S
#define MODEL_TOKEN "@TOKEN@"
#define NY_ @U@_NY
#define NR_ @U@_NR
#define NU_ @U@_NU
#define ND_ @U@_NDIAG
#define NP_ @U@_NP
#define NX_ @U@_NX
#define A_(n) @U@_ALLOC(n)

enum {
    VR_Y = 1,
    VR_R = VR_Y + NY_,
    VR_U = VR_R + NR_,
    VR_D = VR_U + NU_,
    VR_STATUS = VR_D + ND_,
    VR_NHELD = VR_STATUS + 1,
    VR_P = VR_NHELD + 1,
    VR_X = VR_P + NP_,
    VR_X0 = VR_X + NX_,
    VR_END = VR_X0 + NX_
};

typedef struct model {
    @P@_ws ws;
    double y[A_(NY_)], r[A_(NR_)], u[A_(NU_)], diag[A_(ND_)], p[A_(NP_)], x0[A_(NX_)];
    int status;
    int ready;
} model;

#define IN_(vr, base, n) ((vr) >= (unsigned)(base) && (vr) < (unsigned)(base) + (unsigned)(n))

static int model_instantiate(model *m) {
    @P@_params pp;
    memset(m, 0, sizeof(*m));
    @P@_params_default(&pp);
    memcpy(m->p, pp.p, sizeof(m->p));
    if (@P@_init(&m->ws, &pp) != 0) return -1;
    if (@P@_get_state(&m->ws, m->x0) != 0) return -1;
    m->ready = 0;
    return 0;
}

static int model_reset(model *m) { return model_instantiate(m); }

static int model_exit_init(model *m, char *msg) {
    @P@_params pp;
    int rc;
    memcpy(pp.p, m->p, sizeof(pp.p));
    rc = @P@_init(&m->ws, &pp);
    if (rc < 0) { snprintf(msg, 256, "@P@_init rejected the parameters (%s)", @P@_status_str(rc)); return -1; }
    rc = @P@_set_state(&m->ws, m->x0);
    if (rc < 0) { snprintf(msg, 256, "@P@_set_state rejected x0 (%s)", @P@_status_str(rc)); return -1; }
    memset(m->u, 0, sizeof(m->u));
    memset(m->diag, 0, sizeof(m->diag));
    m->status = 0;
    m->ready = 1;
    return 0;
}

static int model_get_real(const model *m, unsigned vr, double *v) {
    if (IN_(vr, VR_Y, NY_)) { *v = m->y[vr - VR_Y]; return 0; }
    if (IN_(vr, VR_R, NR_)) { *v = m->r[vr - VR_R]; return 0; }
    if (IN_(vr, VR_U, NU_)) { *v = m->u[vr - VR_U]; return 0; }
    if (IN_(vr, VR_D, ND_)) { *v = m->diag[vr - VR_D]; return 0; }
    if (IN_(vr, VR_P, NP_)) { *v = m->p[vr - VR_P]; return 0; }
    if (IN_(vr, VR_X, NX_)) { *v = m->ready ? m->ws.x[vr - VR_X] : m->x0[vr - VR_X]; return 0; }
    if (IN_(vr, VR_X0, NX_)) { *v = m->x0[vr - VR_X0]; return 0; }
    return -1;
}

static int model_set_real(model *m, unsigned vr, double v, int phase, char *msg) {
    if (IN_(vr, VR_Y, NY_)) { m->y[vr - VR_Y] = v; return 0; }  /* non-finite: the step holds, error */
    if (IN_(vr, VR_R, NR_)) { m->r[vr - VR_R] = v; return 0; }
    if (IN_(vr, VR_P, NP_)) {
        unsigned i = vr - VR_P;
        if (!isfinite(v)) { snprintf(msg, 256, "parameter %s: non-finite value rejected", @P@_param_name((@P@_param)i)); return -1; }
        if (m->ready && phase == 2) {
            int rc = @P@_set_param(&m->ws, (@P@_param)i, v);
            if (rc < 0) { snprintf(msg, 256, "parameter %s rejected (%s)", @P@_param_name((@P@_param)i), @P@_status_str(rc)); return -1; }
        }
        m->p[i] = v;
        return 0;
    }
    if (IN_(vr, VR_X0, NX_)) {
        if (phase == 2) { snprintf(msg, 256, "x0 is fixed: set it before initialisation (or after a reset)"); return -1; }
        if (!isfinite(v)) { snprintf(msg, 256, "x0: non-finite value rejected"); return -1; }
        m->x0[vr - VR_X0] = v;
        return 0;
    }
    snprintf(msg, 256, "value reference %u is not settable (output or state)", vr);
    return -1;
}

static int model_get_int(const model *m, unsigned vr, int *v) {
    if (vr == (unsigned)VR_STATUS) { *v = m->status; return 0; }
    if (vr == (unsigned)VR_NHELD) { *v = (int)m->ws.n_held; return 0; }
    return -1;
}

static int model_set_int(model *m, unsigned vr, int v, int phase, char *msg) {
    (void)m; (void)v; (void)phase;
    snprintf(msg, 256, "value reference %u is not settable (output)", vr);
    return -1;
}

static int model_do_step(model *m, char *msg) {
    @P@_info info;
    int rc = @P@_step(&m->ws, m->y, m->r, m->u, &info);
    m->status = rc;
    memcpy(m->diag, info.diag, sizeof(m->diag));
    if (rc < 0) {
        snprintf(msg, 256, "@P@ step %lu: status %d (%s)", m->ws.n_steps, rc, @P@_status_str(rc));
        return -1;
    }
    if (rc > 0) {
        snprintf(msg, 256, "@P@ step %lu: status %d (%s)", m->ws.n_steps, rc, @P@_status_str(rc));
        return 1;
    }
    return 0;
}
"""


def _channel_names(names: list[str], n: int, stem: str) -> list[str]:
    if len(names) == n:
        out = [B.safe_name(nm, f"{stem}[{i}]") for i, nm in enumerate(names)]
        if len(set(out)) == n:
            return out
    return [f"{stem}[{i}]" for i in range(n)]


def controller_variables(manifest: dict) -> list[B.Var]:
    """The FMU's variables for a package manifest (``<P>.json``), in value-reference order."""
    d, nm = manifest["dims"], manifest["names"]
    ny, nr, nu, nd, np_, nx = d["ny"], d["nr"], d["nu"], d["ndiag"], d["np"], d["nx"]
    vr = 1
    out: list[B.Var] = []

    def add(names, stem, prefix, **kw):
        nonlocal vr
        for i, c in enumerate(_channel_names(list(names), kw.pop("n"), stem)):
            start = kw["starts"][i] if "starts" in kw else kw.get("start")
            out.append(B.Var(f"{prefix}{c}" if prefix else c, vr, "real", kw["causality"], kw["variability"],
                             kw.get("initial"), start, B.unit_of(c), kw["what"] + f" {i}"))
            vr += 1

    add(nm["y"], "y", "y.", n=ny, causality="input", variability="continuous", start=0.0, what="measurement")
    add(nm["r"], "r", "r.", n=nr, causality="input", variability="continuous", start=0.0, what="reference")
    add(nm["u"], "u", "u.", n=nu, causality="output", variability="discrete", initial="exact", start=0.0,
        what="command")
    add(nm["diag"], "diag", "diag.", n=nd, causality="output", variability="discrete", initial="exact", start=0.0,
        what="diagnostic")
    out.append(B.Var("status", vr, "int", "output", "discrete", "exact", 0, None,
                     "package status of the last period: 0 ok, > 0 degraded but valid, < 0 error (command held)"))
    out.append(B.Var("n_held", vr + 1, "int", "output", "discrete", "exact", 0, None,
                     "periods with a negative status since initialisation"))
    vr += 2
    pn = _channel_names(list(nm["p"]), np_, "p")
    for i, c in enumerate(pn):
        out.append(B.Var(c, vr, "real", "parameter", "tunable", "exact", manifest["p0"][i], B.unit_of(c),
                         f"law parameter {i} ({manifest['prefix']}_P_... id {i})"))
        vr += 1
    xn = _channel_names(list(nm["x"]), nx, "x")
    for i, c in enumerate(xn):
        out.append(B.Var(f"x.{c}", vr, "real", "local", "discrete", "calculated", None, B.unit_of(c),
                         f"law state {i} after the last period"))
        vr += 1
    for i, c in enumerate(xn):
        out.append(B.Var(f"x0.{c}", vr, "real", "parameter", "fixed", "exact", manifest["x0"][i], B.unit_of(c),
                         f"law state {i} at initialisation"))
        vr += 1
    return out


_TD = re.compile(r"const (double|int) (\w+?)_td_(\w+)\[[^\]]*\] = \{(.*?)\};", re.S)


def package_replay(pkg_dir: str | os.PathLike) -> dict:
    """The recorded Python trajectory of a generated package (its ``<P>_testdata.c``,
    written with ``repr``, read back exactly) with its replay tolerance.

    Returns
    -------
    dict
        ``y, r, u, diag (N, n), status (N,), x0, p, u_scale, diag_scale, rtol, atol``.
    """
    d = Path(pkg_dir)
    man = json.loads(next(iter(sorted(d.glob("*.json")))).read_text())
    P = man["prefix"]
    text = (d / f"{P}_testdata.c").read_text()
    arr = {}
    for kind, _, key, body in _TD.findall(text):
        vals = [float(v) for v in body.replace("\n", " ").split(",") if v.strip()]
        arr[key] = np.array(vals, dtype=int if kind == "int" else float)
    h = (d / f"{P}_testdata.h").read_text()
    U = P.upper()
    rtol = float(re.search(rf"#define {U}_TD_RTOL (\S+)", h).group(1))
    atol = float(re.search(rf"#define {U}_TD_ATOL (\S+)", h).group(1))
    dims = man["dims"]
    N = int(man["test_steps"])
    out = {"rtol": rtol, "atol": atol, "status": arr["status"][:N]}
    for key, dim in (("y", "ny"), ("r", "nr"), ("u", "nu"), ("diag", "ndiag")):
        n = dims[dim]
        out[key] = arr[key][: N * n].reshape(N, n) if n else np.zeros((N, 0))
    out["x0"] = arr["x0"][: dims["nx"]]
    out["p"] = arr["p"][: dims["np"]]
    out["u_scale"] = arr["u_scale"][: dims["nu"]]
    out["diag_scale"] = arr["diag_scale"][: dims["ndiag"]]
    return out


def replay_data(fmu_path: str | os.PathLike) -> dict:
    """:func:`package_replay` of the package inside a controller FMU
    (``resources/replay.json``), as numpy arrays."""
    import zipfile

    with zipfile.ZipFile(fmu_path) as z:
        raw = json.loads(z.read("resources/replay.json"))
    return {k: (np.asarray(v, dtype=int if k == "status" else float) if isinstance(v, list) else v)
            for k, v in raw.items()}


def _library_files(pkg: Path, man: dict) -> dict[str, bytes]:
    """The package's library sources and headers (no tests, fuzz, bench, example, data)."""
    P = man["prefix"]
    skip = re.compile(rf"^(test_|test_threads_|fuzz_|bench_)|^main\.c$|^{re.escape(P)}_testdata\.")
    out = {}
    for name in man["files"]:
        if not name.endswith((".c", ".h")) or skip.search(Path(name).name):
            continue
        out[name] = (pkg / name).read_bytes()
    return out


def build_controller_fmu(name: str, out: str | os.PathLike, *, rig=None, gains: dict[str, float] | None = None,
                         fmi: int = 2, package_dir: str | os.PathLike | None = None) -> Path:
    """Build the co-simulation FMU of codegen target ``name`` into ``out`` (``.fmu``).

    Parameters
    ----------
    name : str
        A codegen target (``optctl codegen --list``) that is a step-protocol law.
    out : path
        The ``.fmu`` file, written atomically (complete or absent).
    rig, gains
        As for :func:`optctl.codegen.package.generate` (``--rig``, ``--gains``).
    fmi : {2, 3}
        FMI version.
    package_dir : path, optional
        Keep the generated C package there (default: a temporary folder).

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    ConfigError
        A bad ``fmi``, ``out`` or rig/gains; FMPy missing.
    CodegenError
        Unknown target, a target that is not a law, or a failed build.
    """
    from optctl.codegen.package import _qp_targets, generate

    if fmi not in B.FMI_VERSIONS:
        raise ConfigError(f"--fmi must be 2 or 3, got {fmi!r}")
    if Path(out).suffix.lower() != ".fmu":
        raise ConfigError(f"--out {out}: an FMU file name ends in .fmu")
    if name in _qp_targets():
        raise CodegenError(f"codegen target {name!r} is a bare QP solver, not a controller law; "
                           "its FMU would have no step protocol (pick a law, e.g. mpc20)")
    B.fmi_headers_dir()  # fail early without FMPy
    with tempfile.TemporaryDirectory(prefix="optctl-fmu-") as tmp:
        pkg = Path(package_dir) if package_dir is not None else Path(tmp) / name
        generate(name, pkg, rig=rig, gains=gains)
        return _wrap_package(pkg, name, out, fmi)


def build_law_fmu(law, out: str | os.PathLike, *, fmi: int = 2, trajectory=None,
                  package_dir: str | os.PathLike | None = None) -> Path:
    """The FMU of any :class:`~optctl.protocol.CasadiLaw` (not only registry targets):
    :func:`optctl.codegen.package.generate_package` of ``law`` (``trajectory``: its
    replay data ``(Y, R)`` or maker, as there), wrapped like :func:`build_controller_fmu`."""
    from optctl.codegen.package import generate_package

    if fmi not in B.FMI_VERSIONS:
        raise ConfigError(f"--fmi must be 2 or 3, got {fmi!r}")
    if Path(out).suffix.lower() != ".fmu":
        raise ConfigError(f"--out {out}: an FMU file name ends in .fmu")
    B.fmi_headers_dir()
    with tempfile.TemporaryDirectory(prefix="optctl-fmu-") as tmp:
        pkg = Path(package_dir) if package_dir is not None else Path(tmp) / "pkg"
        generate_package(law, pkg, trajectory=trajectory)
        return _wrap_package(pkg, law.name, out, fmi)


def _wrap_package(pkg: Path, name: str, out, fmi: int) -> Path:
    """Wrap the generated package in ``pkg`` as the FMU ``out``."""
    man = json.loads(next(iter(sorted(pkg.glob("*.json")))).read_text())
    P = man["prefix"]
    vars_ = controller_variables(man)
    lib = _library_files(pkg, man)
    replay = package_replay(pkg)
    vendor = man.get("vendor") or {}
    wrapper = f"fmu_{P}.c"
    sources = sorted([f for f in lib if f.endswith(".c") and f not in vendor.get("srcs", [])] + [wrapper])
    all_c = sources + list(vendor.get("srcs", []))
    desc = (f"optctl controller {man['law']!r} (codegen target {name}), generated C package {P} "
            f"(source hash {man['source_hash'][:16]}), fixed step {man['dt_s']} s")
    stop = max(1, len(replay["status"])) * float(man["dt_s"])
    xml, token = B.model_description(fmi, P, name, desc, vars_, float(man["dt_s"]), all_c, stop)
    model_c = _MODEL_C.replace("@P@", P).replace("@U@", P.upper()).replace("@TOKEN@", token) \
        .replace("@FMI@", "2.0" if fmi == 2 else "3.0")
    files = dict(lib)
    files[wrapper] = (model_c + (FMI2_LAYER if fmi == 2 else FMI3_LAYER)).encode()
    inc = ["."] + list(vendor.get("inc", []))
    units = []
    vflags = tuple(f"-I@SRC@/{d}" for d in vendor.get("inc", []))
    for f in sources:
        fl = ("-Wno-unused-parameter",) if f.endswith("_core.c") else ()
        units.append(B.Unit(f, fl))
    for f in vendor.get("srcs", []):
        units.append(B.Unit(f, vflags + ("-w", "-include", f"@SRC@/{vendor['include']}")))
    binary = B.build_binary(P, files, units, inc, fmi)
    extra = {"resources/replay.json": json.dumps(
        {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in replay.items()}).encode()}
    if fmi == 3:
        defines = ()
        extra["sources/buildDescription.xml"] = B.build_description_xml(P, all_c, inc, defines).encode()
    return B.write_fmu(out, P, xml, files, binary, extra, fmi)
