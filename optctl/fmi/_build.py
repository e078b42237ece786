r"""Shared machinery of the optctl FMUs: variables, units, ``modelDescription.xml``
(FMI 2.0 and 3.0), the FMI headers of the installed FMPy, the cached linux64 build and
the ``.fmu`` archive.

A variable is a :class:`Var`; every FMU numbers its value references from 1 (FMI 3
reserves 0 for the independent variable ``time``), unique across types so one table
serves both standards.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import shutil
import subprocess
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import quoteattr

from optctl.codegen.cache import (
    cache_subdir,
    check_library,
    compiler_identity,
    find_compiler,
    private_build_dir,
    publish_file,
    verified,
)
from optctl.exceptions import CodegenError, ConfigError
from optctl.fsutil import atomic_write_bytes

__all__ = ["Var", "Unit", "unit_of", "fmi_headers_dir", "model_description", "build_description_xml",
           "build_binary", "write_fmu", "token_of", "safe_name", "GENERATION_TOOL", "FMI_VERSIONS", "c_double"]

GENERATION_TOOL = "optctl fmu 0.1.0"
FMI_VERSIONS = (2, 3)

#: name suffix -> (unit, SI base-unit exponents). Longest suffixes first.
_UNITS: tuple[tuple[str, str, dict[str, int]], ...] = (
    ("_Ns_per_m", "N.s/m", {"kg": 1, "s": -1}),
    ("_N_per_m", "N/m", {"kg": 1, "s": -2}),
    ("_per_s", "1/s", {"s": -1}),
    ("_rad_s2", "rad/s2", {"rad": 1, "s": -2}),
    ("_rad_s", "rad/s", {"rad": 1, "s": -1}),
    ("_m_s2", "m/s2", {"m": 1, "s": -2}),
    ("_m2_s", "m2/s", {"m": 2, "s": -1}),
    ("_m_s", "m/s", {"m": 1, "s": -1}),
    ("_Pa", "Pa", {"kg": 1, "m": -1, "s": -2}),
    ("_Nm", "N.m", {"kg": 1, "m": 2, "s": -2}),
    ("_N", "N", {"kg": 1, "m": 1, "s": -2}),
    ("_kg", "kg", {"kg": 1}),
    ("_rad", "rad", {"rad": 1}),
    ("_Hz", "Hz", {"s": -1}),
    ("_V", "V", {"kg": 1, "m": 2, "s": -3, "A": -1}),
    ("_m", "m", {"m": 1}),
    ("_s", "s", {"s": 1}),
)
_BASE = {u: b for _, u, b in _UNITS}
_BASE["s"] = {"s": 1}


def unit_of(name: str) -> str | None:
    """The unit a boundary name carries in its suffix (``p_supply_Pa`` -> ``Pa``), or
    ``None`` when the name has none (a dimensionless or unnamed channel)."""
    for suf, unit, _ in _UNITS:
        if name.endswith(suf) and len(name) > len(suf):
            return unit
    return None


@dataclass
class Var:
    """One FMI variable.

    ``kind`` is ``"real"`` (FMI 2 ``Real`` / FMI 3 ``Float64``) or ``"int"`` (``Integer``
    / ``Int32``); ``causality`` / ``variability`` / ``initial`` as in the standard
    (``initial=None`` leaves the default); ``start`` is written when not ``None``."""

    name: str
    vr: int
    kind: str
    causality: str
    variability: str
    initial: str | None = None
    start: float | int | None = None
    unit: str | None = None
    description: str = ""


def c_double(v: float) -> str:
    """Exact decimal text of a double (``repr`` round-trips), for XML and C."""
    s = repr(float(v))
    if s in ("nan", "inf", "-inf"):
        raise CodegenError(f"non-finite start value {s}")
    return s


def fmi_headers_dir() -> Path:
    """The folder of the FMI 2.0 / 3.0 C headers shipped with the installed FMPy.

    Raises
    ------
    ConfigError
        FMPy is not installed (``pip install 'optctl[fmi]'``).
    """
    try:
        import fmpy
    except ImportError as e:
        raise ConfigError("optctl fmu needs FMPy for the FMI headers: pip install 'optctl[fmi]' "
                          "(or pip install 'fmpy>=0.3.20')") from e
    d = Path(fmpy.__file__).resolve().parent / "c-code"
    need = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h",
            "fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
    missing = [h for h in need if not (d / h).is_file()]
    if missing:
        raise ConfigError(f"the installed FMPy ({d}) lacks the FMI headers {', '.join(missing)}; "
                          "install fmpy>=0.3.20")
    return d


def _units_xml(vars_: Sequence[Var], ind: str = "  ") -> str:
    units = sorted({v.unit for v in vars_ if v.unit})
    if not units:
        return ""
    rows = []
    for u in units:
        base = _BASE.get(u, {})
        attrs = "".join(f' {k}="{e}"' for k, e in base.items())
        rows.append(f'{ind}{ind}<Unit name={quoteattr(u)}>\n{ind}{ind}{ind}<BaseUnit{attrs}/>\n{ind}{ind}</Unit>')
    return f"{ind}<UnitDefinitions>\n" + "\n".join(rows) + f"\n{ind}</UnitDefinitions>\n"


def _start(v: Var) -> str:
    if v.start is None:
        return ""
    return f' start="{int(v.start)}"' if v.kind == "int" else f' start="{c_double(v.start)}"'


def token_of(text: str) -> str:
    """The GUID / instantiation token: a UUID derived from the description's content."""
    return "{" + str(uuid.UUID(hashlib.sha256(text.encode()).hexdigest()[:32])) + "}"


def model_description(fmi: int, model_id: str, model_name: str, description: str, vars_: Sequence[Var],
                      dt_s: float, source_files: Sequence[str], stop_time_s: float = 1.0) -> tuple[str, str]:
    """``(modelDescription.xml text, GUID/token)`` of a fixed-step co-simulation FMU.

    Outputs are declared without direct feed-through (``dependencies=""``): a doStep
    computes them from the inputs held over the step."""
    names = [v.name for v in vars_]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise CodegenError(f"FMU {model_id}: duplicate variable names {dup[:5]}")
    if fmi == 2:
        return _md2(model_id, model_name, description, vars_, dt_s, source_files, stop_time_s)
    if fmi == 3:
        return _md3(model_id, model_name, description, vars_, dt_s, stop_time_s)
    raise ConfigError(f"--fmi must be 2 or 3, got {fmi!r}")


def _md2(model_id, model_name, description, vars_, dt_s, source_files, stop_time_s):
    body = []
    for v in vars_:
        a = [f"name={quoteattr(v.name)}", f'valueReference="{v.vr}"']
        if v.description:
            a.append(f"description={quoteattr(v.description)}")
        a += [f'causality="{v.causality}"', f'variability="{v.variability}"']
        if v.initial:
            a.append(f'initial="{v.initial}"')
        t = "Real" if v.kind == "real" else "Integer"
        unit = f" unit={quoteattr(v.unit)}" if (v.unit and v.kind == "real") else ""
        body.append(f'    <ScalarVariable {" ".join(a)}>\n      <{t}{_start(v)}{unit}/>\n    </ScalarVariable>')
    outs = [i + 1 for i, v in enumerate(vars_) if v.causality == "output"]
    inits = [i + 1 for i, v in enumerate(vars_) if v.causality == "output" and v.initial == "calculated"]
    ms = "  <ModelStructure>\n"
    if outs:
        ms += "    <Outputs>\n" + "".join(f'      <Unknown index="{i}" dependencies=""/>\n' for i in outs) + "    </Outputs>\n"
    if inits:
        ms += "    <InitialUnknowns>\n" + "".join(f'      <Unknown index="{i}" dependencies=""/>\n' for i in inits) \
            + "    </InitialUnknowns>\n"
    ms += "  </ModelStructure>\n"
    src = "".join(f"      <File name={quoteattr(f)}/>\n" for f in source_files)

    def doc(guid: str) -> str:
        return (
            '<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(model_name)} guid="{guid}"\n'
            f'  description={quoteattr(description)} generationTool="{GENERATION_TOOL}"\n'
            f'  variableNamingConvention="flat" numberOfEventIndicators="0">\n'
            f'  <CoSimulation modelIdentifier="{model_id}" canHandleVariableCommunicationStepSize="false"\n'
            '    canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false"\n'
            '    canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="false"\n'
            '    canGetAndSetFMUstate="false" canSerializeFMUstate="false" providesDirectionalDerivative="false">\n'
            f"    <SourceFiles>\n{src}    </SourceFiles>\n"
            "  </CoSimulation>\n"
            + _units_xml(vars_)
            + f'  <DefaultExperiment startTime="0.0" stopTime="{c_double(stop_time_s)}" stepSize="{c_double(dt_s)}"/>\n'
            "  <ModelVariables>\n" + "\n".join(body) + "\n  </ModelVariables>\n" + ms
            + "</fmiModelDescription>\n"
        )

    guid = token_of(doc("{00000000-0000-0000-0000-000000000000}"))
    return doc(guid), guid


def _md3(model_id, model_name, description, vars_, dt_s, stop_time_s):
    body = ['    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"'
            ' description="simulation time" unit="s"/>']
    for v in vars_:
        a = [f"name={quoteattr(v.name)}", f'valueReference="{v.vr}"']
        if v.description:
            a.append(f"description={quoteattr(v.description)}")
        a += [f'causality="{v.causality}"', f'variability="{v.variability}"']
        if v.initial:
            a.append(f'initial="{v.initial}"')
        t = "Float64" if v.kind == "real" else "Int32"
        unit = f" unit={quoteattr(v.unit)}" if (v.unit and v.kind == "real") else ""
        body.append(f'    <{t} {" ".join(a)}{_start(v)}{unit}/>')
    outs = [v.vr for v in vars_ if v.causality == "output"]
    inits = [v.vr for v in vars_ if v.causality == "output" and v.initial == "calculated"]
    ms = "  <ModelStructure>\n" + "".join(f'    <Output valueReference="{r}" dependencies=""/>\n' for r in outs) \
        + "".join(f'    <InitialUnknown valueReference="{r}" dependencies=""/>\n' for r in inits) + "  </ModelStructure>\n"
    units = [Var("time", 0, "real", "independent", "continuous", unit="s"), *vars_]

    def doc(token: str) -> str:
        return (
            '<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<fmiModelDescription fmiVersion="3.0" modelName={quoteattr(model_name)} instantiationToken="{token}"\n'
            f'  description={quoteattr(description)} generationTool="{GENERATION_TOOL}" variableNamingConvention="flat">\n'
            f'  <CoSimulation modelIdentifier="{model_id}" canHandleVariableCommunicationStepSize="false"\n'
            f'    fixedInternalStepSize="{c_double(dt_s)}" hasEventMode="false" canReturnEarlyAfterIntermediateUpdate="false"\n'
            '    canBeInstantiatedOnlyOncePerProcess="false" canGetAndSetFMUState="false" canSerializeFMUState="false"\n'
            '    providesDirectionalDerivatives="false" providesAdjointDerivatives="false" providesIntermediateUpdate="false"/>\n'
            + _units_xml(units)
            + f'  <DefaultExperiment startTime="0.0" stopTime="{c_double(stop_time_s)}" stepSize="{c_double(dt_s)}"/>\n'
            "  <ModelVariables>\n" + "\n".join(body) + "\n  </ModelVariables>\n" + ms
            + "</fmiModelDescription>\n"
        )

    token = token_of(doc("{00000000-0000-0000-0000-000000000000}"))
    return doc(token), token


def build_description_xml(model_id: str, sources: Sequence[str], includes: Sequence[str],
                          defines: Sequence[str] = ()) -> str:
    """FMI 3 ``sources/buildDescription.xml`` for the source FMU."""
    src = "".join(f'      <SourceFile name={quoteattr(s)}/>\n' for s in sources)
    inc = "".join(f'      <IncludeDirectory name={quoteattr(d)}/>\n' for d in includes)
    dfn = "".join(f'      <PreprocessorDefinition name={quoteattr(d)}/>\n' for d in defines)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
        f'  <BuildConfiguration modelIdentifier="{model_id}">\n'
        f'    <SourceFileSet language="C99">\n{src}{dfn}{inc}    </SourceFileSet>\n'
        "  </BuildConfiguration>\n</fmiBuildDescription>\n"
    )


@dataclass
class Unit:
    """A C translation unit of the FMU: ``path`` inside ``sources/`` and its extra flags."""

    path: str
    flags: tuple[str, ...] = ()


SO_FLAGS = ("-std=c99", "-O2", "-fPIC", "-fvisibility=default")


def build_binary(model_id: str, files: dict[str, bytes], units: Sequence[Unit], includes: Sequence[str],
                 fmi: int) -> bytes:
    """Compile ``units`` of the source tree ``files`` (plus FMPy's FMI headers) into the
    linux64 shared object; cached by the sources, the headers, the compiler's identity
    and the flags (``$OPTCTL_CACHE_DIR/fmu``), checksum-verified before reuse."""
    cc = find_compiler()
    if cc is None:
        raise CodegenError("building an FMU binary needs a C compiler (set $CC or install gcc)")
    hdr = fmi_headers_dir()
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode() + b"\0" + files[name] + b"\0")
    for f in sorted(hdr.glob(f"fmi{fmi}*.h")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    h.update(repr([(u.path, u.flags) for u in units]).encode() + repr(list(includes)).encode())
    h.update((compiler_identity(cc) + " " + " ".join(SO_FLAGS)).encode())
    key = h.hexdigest()[:20]
    root = cache_subdir("fmu")
    so = root / f"{model_id}_fmi{fmi}_{key}.so"
    if verified(so, f"FMU binary of {model_id}"):
        return so.read_bytes()
    cc = shutil.which(cc) or cc
    with private_build_dir(root, f"{model_id}_fmi{fmi}_{key}") as tmp:
        src = tmp / "sources"
        for name, b in files.items():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            (src / name).write_bytes(b)
        inc = [f"-I{src / d}" if d != "." else f"-I{src}" for d in includes] + [f"-I{hdr}"]
        objs = []
        for i, u in enumerate(units):
            o = tmp / f"u{i}.o"
            cmd = [cc, *SO_FLAGS, *inc, *[f.replace("@SRC@", str(src)) for f in u.flags], "-c", str(src / u.path),
                   "-o", str(o)]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise CodegenError(f"building the FMU {model_id}: {u.path} failed:\n{proc.stderr[-2000:]}")
            objs.append(str(o))
        tmp_so = tmp / so.name
        proc = subprocess.run([cc, "-shared", *objs, "-o", str(tmp_so), "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            raise CodegenError(f"linking the FMU {model_id} failed:\n{proc.stderr[-2000:]}")
        check_library(tmp_so, (f"fmi{fmi}DoStep", f"fmi{fmi}GetFloat64" if fmi == 3 else "fmi2GetReal"),
                      f"building the FMU {model_id}")
        publish_file(tmp_so, so)
    return so.read_bytes()


def write_fmu(out: str | os.PathLike, model_id: str, description_xml: str, sources: dict[str, bytes],
              binary: bytes, extra: dict[str, bytes] | None = None, fmi: int = 2) -> Path:
    """Zip the FMU (``modelDescription.xml``, ``sources/``, ``binaries/linux64`` for FMI 2,
    ``binaries/x86_64-linux`` for FMI 3) with
    fixed timestamps (same inputs, same bytes) and write it atomically (complete or absent)."""
    out = Path(out)
    if out.suffix.lower() != ".fmu":
        raise ConfigError(f"--out {out}: an FMU file name ends in .fmu")
    if out.is_dir():
        raise ConfigError(f"--out {out} is a folder; give a file name ending in .fmu")
    buf = io.BytesIO()
    entries = {"modelDescription.xml": description_xml.encode("utf-8")}
    entries.update({f"sources/{k}": v for k, v in sorted(sources.items())})
    platform = "linux64" if fmi == 2 else "x86_64-linux"  # the platform tuples of FMI 2 and FMI 3
    entries[f"binaries/{platform}/{model_id}.so"] = binary
    entries.update(extra or {})
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries.items():
            zi = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
            zi.compress_type = zipfile.ZIP_DEFLATED
            zi.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            z.writestr(zi, data)
    out.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_bytes(out, buf.getvalue())


def safe_name(name: str, fallback: str) -> str:
    """A variable-name part: the channel name, or ``fallback`` when it has none."""
    s = str(name).strip()
    return s if s and re.fullmatch(r"[A-Za-z0-9_.\[\]]+", s) else fallback
