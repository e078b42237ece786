"""Validated loading of TOML parameter files.

A schema names every section and key a file must (or may) hold, with its type and
physical constraint. Anything unknown, missing, mistyped or unphysical raises
:class:`~optctl.exceptions.ConfigError` naming the file, the section and the key, so
the message alone says what to fix. Keys carry their SI unit in the name
(``p_supply_Pa``, ``A1_m2``); comments in the files give the source of each value.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from optctl.exceptions import ConfigError

__all__ = ["Field", "load_params", "params_path", "read_toml", "validate"]


@dataclass(frozen=True)
class Field:
    """One key of a parameter schema.

    Parameters
    ----------
    kind : {"float", "int", "str", "bool", "vector", "matrix"}
        Expected type; ``vector`` is a list of numbers, ``matrix`` a list of rows.
    positive, nonneg : bool
        Physical sign constraint checked on every element.
    length : int or None
        Required vector length, or matrix row count.
    cols : int or None
        Required matrix column count.
    optional : bool
        Key may be absent; then ``default`` is used.
    default : Any
        Value for an absent optional key.
    choices : tuple or None
        Allowed values of a ``str`` field.
    lo, hi : float or None
        Accepted physical range of every element (inclusive), in the key's SI unit:
        a finite value outside it is rejected with the range in the message (no
        ``1e308`` kg masses reaching the models as non-finite forces).
    allowed : tuple of float or None
        Exact values a number may take (e.g. ``(1.0, -1.0)`` for a branch sign).
    """

    kind: str = "float"
    positive: bool = False
    nonneg: bool = False
    length: int | None = None
    cols: int | None = None
    optional: bool = False
    default: Any = None
    choices: tuple[str, ...] | None = None
    lo: float | None = None
    hi: float | None = None
    allowed: tuple[float, ...] | None = None


Schema = Mapping[str, Mapping[str, Field]]


def params_path(name_or_path: str | Path) -> Path:
    """Resolve a parameter file: an existing path, or the name of a shipped file.

    ``"zju6dof"`` resolves to ``optctl/models/params/zju6dof.toml``.
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        if not p.is_file():
            raise ConfigError(f"{p}: is a directory (or not a regular file), not a parameter file: give a .toml file")
        return p
    shipped = resources.files("optctl.models.params") / f"{name_or_path}.toml"
    if shipped.is_file():
        return Path(str(shipped))
    known = sorted(
        f.name[:-5]
        for f in resources.files("optctl.models.params").iterdir()
        if f.name.endswith(".toml")
    )
    raise ConfigError(
        f"parameter file {name_or_path!r} not found: give a path to a .toml file or "
        f"one of the shipped names {known}"
    )


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_value(where: str, f: Field, v: Any) -> Any:
    def check_num(x: Any, idx: str = "") -> float:
        if not _is_number(x):
            raise ConfigError(f"{where}{idx}: expected a number, got {type(x).__name__} {x!r}")
        xf = float(x)
        if not math.isfinite(xf):
            raise ConfigError(f"{where}{idx}: must be finite, got {x!r}")
        if f.positive and xf <= 0.0:
            raise ConfigError(f"{where}{idx}: must be > 0 (a physical quantity), got {x!r}")
        if f.nonneg and xf < 0.0:
            raise ConfigError(f"{where}{idx}: must be >= 0, got {x!r}")
        if (f.lo is not None and xf < f.lo) or (f.hi is not None and xf > f.hi):
            lo = f"[{f.lo:g}" if f.lo is not None else ("(0" if f.positive else ("[0" if f.nonneg else "(-inf"))
            hi = "inf)" if f.hi is None else f"{f.hi:g}]"
            raise ConfigError(f"{where}{idx}: {x!r} is outside the accepted range {lo}, {hi}")
        if f.allowed is not None and xf not in f.allowed:
            raise ConfigError(f"{where}{idx}: must be one of {[float(a) for a in f.allowed]}, got {x!r}")
        return xf

    if f.kind == "float":
        return check_num(v)
    if f.kind == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            raise ConfigError(f"{where}: expected an integer, got {type(v).__name__} {v!r}")
        return int(check_num(v))
    if f.kind == "str":
        if not isinstance(v, str):
            raise ConfigError(f"{where}: expected a string, got {type(v).__name__} {v!r}")
        if f.choices is not None and v not in f.choices:
            raise ConfigError(f"{where}: must be one of {list(f.choices)}, got {v!r}")
        return v
    if f.kind == "bool":
        if not isinstance(v, bool):
            raise ConfigError(f"{where}: expected true or false, got {v!r}")
        return v
    if f.kind == "vector":
        if not isinstance(v, list):
            raise ConfigError(f"{where}: expected a list of numbers, got {type(v).__name__}")
        if f.length is not None and len(v) != f.length:
            raise ConfigError(f"{where}: expected {f.length} numbers, got {len(v)}")
        return [check_num(x, f"[{i}]") for i, x in enumerate(v)]
    if f.kind == "matrix":
        if not isinstance(v, list) or not all(isinstance(r, list) for r in v):
            raise ConfigError(f"{where}: expected a list of rows (lists of numbers)")
        if f.length is not None and len(v) != f.length:
            raise ConfigError(f"{where}: expected {f.length} rows, got {len(v)}")
        out = []
        for i, r in enumerate(v):
            if f.cols is not None and len(r) != f.cols:
                raise ConfigError(f"{where}[{i}]: expected {f.cols} columns, got {len(r)}")
            out.append([check_num(x, f"[{i}][{j}]") for j, x in enumerate(r)])
        return out
    raise ConfigError(f"{where}: schema error, unknown field kind {f.kind!r}")  # pragma: no cover


def validate(data: Mapping[str, Any], schema: Schema, source: str) -> dict[str, dict[str, Any]]:
    """Validate parsed TOML ``data`` against ``schema``; ``source`` names it in errors."""
    out: dict[str, dict[str, Any]] = {}
    unknown_sections = sorted(set(data) - set(schema))
    if unknown_sections:
        raise ConfigError(
            f"{source}: unknown section [{unknown_sections[0]}]; allowed: {sorted(schema)}"
        )
    for sec, fields in schema.items():
        sec_data = data.get(sec, {})
        if not isinstance(sec_data, Mapping):
            raise ConfigError(f"{source}: [{sec}] must be a table")
        unknown = sorted(set(sec_data) - set(fields))
        if unknown:
            raise ConfigError(
                f"{source}: [{sec}] {unknown[0]}: unknown key; allowed keys: {sorted(fields)}"
            )
        out[sec] = {}
        for key, f in fields.items():
            where = f"{source}: [{sec}] {key}"
            if key not in sec_data:
                if f.optional:
                    out[sec][key] = f.default
                    continue
                raise ConfigError(f"{where}: missing required key")
            out[sec][key] = _check_value(where, f, sec_data[key])
    return out


def load_params(name_or_path: str | Path, schema: Schema) -> dict[str, dict[str, Any]]:
    """Load and validate a parameter file.

    Parameters
    ----------
    name_or_path : str or Path
        Path to a ``.toml`` file or the name of a shipped file (see :func:`params_path`).
    schema : mapping
        ``{section: {key: Field}}``.

    Returns
    -------
    dict
        ``{section: {key: value}}`` with optional keys filled in.

    Raises
    ------
    ConfigError
        The file is missing, not TOML, or breaks the schema; the message names the
        file, section and key.
    """
    path, data = read_toml(name_or_path)
    return validate(data, schema, str(path))


def read_toml(name_or_path: str | Path) -> tuple[Path, dict[str, Any]]:
    """Resolve (:func:`params_path`) and parse a parameter file, unvalidated.

    Raises :class:`ConfigError` naming the file when it is missing or not TOML.
    """
    path = params_path(name_or_path)
    try:
        with open(path, "rb") as fh:
            return path, tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not UTF-8 text (a TOML file must be UTF-8): invalid byte at offset {exc.start}"
        ) from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a parameter file: give a .toml file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc.strerror or exc}") from None
