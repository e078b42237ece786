"""The public Rig API (issue 13): rig files, check, plant and laws built from a rig.

Also the regression tests of the plant defect: :class:`HydraulicPlatformPlant` used to
rebuild its "true" body by re-reading the design's source file, dropping overrides made
in memory and failing on a platform built in memory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from optctl.models.config import read_toml, validate
from optctl.models.hydraulics import cylinder_from_sections
from optctl.models.stewart import PLATFORM_SCHEMA, Platform, load_platform, platform_params_from_sections
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

RIGS = Path(__file__).parent / "rigs"


# -- plant defect (fails on the code before the fix) ----------------------------------
def test_plant_keeps_in_memory_overrides():
    """mismatch=False: the plant's body and joints are the design's, overrides included."""
    design = load_platform("zju6dof", body__m_payload_kg=92.0, geometry__R0_m=1.0)
    plant = HydraulicPlatformPlant(design, mismatch=False, compiled=False, noise=False)
    tp = plant.true_platform.params
    assert tp.m_kg == pytest.approx(design.params.m_kg, abs=1e-9)
    np.testing.assert_allclose(tp.a, design.params.a)
    np.testing.assert_allclose(tp.I_c_kgm2, design.params.I_c_kgm2)


def test_plant_of_in_memory_platform():
    """A platform built in memory (no file behind its source) gets a plant; the mismatch
    scales the in-memory payload (72 kg x 1.1 on lab6's 392 kg)."""
    _, data = read_toml(RIGS / "lab6.toml")
    sec = validate(data, PLATFORM_SCHEMA, "<memory>")
    design = Platform(platform_params_from_sections(sec, "<memory>"), cylinder_from_sections(sec, "<memory>"))
    plant = HydraulicPlatformPlant(design, mismatch=True, compiled=False, noise=False)
    assert plant.true_platform.params.m_kg == pytest.approx(392.0 + 0.1 * 72.0, abs=1e-9)
    assert plant.mismatch_report["payload_kg"] == pytest.approx(79.2)
