"""Parameter files: every bad input is a one-line ConfigError naming file, section and
key, with the accepted range (issue #14, defect 8).

Before: ``elbow_sign = 0.5`` named no file; a non-UTF-8 file gave a raw
``UnicodeDecodeError``, a folder named ``x.toml`` an ``IsADirectoryError``; a
``1e308`` kg mass was accepted and gave non-finite forces.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from optctl.exceptions import ConfigError
from optctl.models.config import params_path
from optctl.models.planar3rrr import load_planar3rrr
from optctl.models.stewart import load_platform


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and exc.type is ConfigError
    return msg


def _copy_with(tmp_path: Path, name: str, pattern: str, repl: str) -> Path:
    src = params_path(name).read_text(encoding="utf-8")
    new, n = re.subn(pattern, repl, src, count=1, flags=re.M)
    assert n == 1, pattern
    p = tmp_path / f"{name}.toml"
    p.write_text(new, encoding="utf-8")
    return p


def test_planar_elbow_sign_error_names_file_section_key(tmp_path):
    p = _copy_with(tmp_path, "planar3rrr", r"^elbow_sign\s*=.*$", "elbow_sign = [1.0, 0.5, -1.0]")
    with pytest.raises(ConfigError) as exc:
        load_planar3rrr(p)
    msg = _one_line(exc)
    assert str(p) in msg and "[geometry] elbow_sign[1]" in msg and "0.5" in msg


def test_non_utf8_file_and_directory_are_config_errors(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes("[geometry]\nR0_m = 1.10  # r\xe9sum\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError) as exc:
        load_platform(bad)
    msg = _one_line(exc)
    assert str(bad) in msg and "UTF-8" in msg
    folder = tmp_path / "x.toml"
    folder.mkdir()
    for loader in (load_platform, load_planar3rrr):
        with pytest.raises(ConfigError) as exc:
            loader(folder)
        assert str(folder) in _one_line(exc) and "directory" in str(exc.value)


@pytest.mark.parametrize(
    "name, override, where",
    [
        ("zju6dof", {"body__m_payload_kg": 1e308}, "[body] m_payload_kg"),
        ("zju6dof", {"body__m_platform_kg": 5e6}, "[body] m_platform_kg"),
        ("zju6dof", {"body__I_platform_kgm2": [110.0, 1e300, 200.0]}, "[body] I_platform_kgm2[1]"),
        ("zju6dof", {"fluid__p_supply_Pa": 1e12}, "[fluid] p_supply_Pa"),
        ("zju6dof", {"cylinder__stroke_m": 1e3}, "[cylinder] stroke_m"),
        ("zju6dof", {"geometry__h0_m": 1e5}, "[geometry] h0_m"),
        ("shaking_table", {"body__m_rod_kg": 1e308}, "[body] m_rod_kg"),
    ],
)
def test_physical_ranges_rejected_with_the_range(name, override, where):
    with pytest.raises(ConfigError) as exc:
        load_platform(name, **override)
    msg = _one_line(exc)
    assert where in msg and "accepted range" in msg and str(params_path(name)) in msg


def test_planar_mass_range(tmp_path):
    p = _copy_with(tmp_path, "planar3rrr", r"^m1_kg\s*=\s*[0-9.eE+-]+", "m1_kg = 1e308")
    with pytest.raises(ConfigError) as exc:
        load_planar3rrr(p)
    msg = _one_line(exc)
    assert "[links] m1_kg" in msg and "(0, 100000]" in msg


def test_shipped_files_inside_their_ranges():
    for name in ("zju6dof", "shaking_table"):
        load_platform(name)
    load_planar3rrr()
