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
    # imperfections off: their kinematic calibration error moves the true joints on purpose
    plant = HydraulicPlatformPlant(design, mismatch=False, compiled=False, noise=False, imperfections=False)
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


# -- Rig: files, identity, errors -------------------------------------------------------
import optctl  # noqa: E402
from optctl.exceptions import ConfigError  # noqa: E402
from optctl.rig import DEFAULT_DT_S, Rig  # noqa: E402


@pytest.mark.parametrize("fname, n", [("lab6.toml", 6), ("lab8.toml", 8)])
def test_test_rigs_pass_check(fname, n):
    rig = optctl.Rig.from_toml(RIGS / fname)
    assert rig.n_legs == n and not rig.is_builtin and rig.builtin_name is None
    assert rig.dt_s == DEFAULT_DT_S
    chk = rig.check()
    assert chk.ok, str(chk)
    text = str(chk)
    for word in ("to retracted", "f_h neutral", "conditioning", "valve flow", "supply"):
        assert word in text
    d = chk.data
    assert len(d["neutral_q_m"]) == n and min(d["margin_retracted_m"]) > 0 and min(d["margin_extended_m"]) > 0
    # the 6-leg rig is mid-stroke by construction (lab6.toml: q_min = q0 - 175 mm)
    if n == 6:
        assert d["margin_retracted_m"] == pytest.approx([0.175] * 6, abs=1e-6)
        assert rig.platform().params.m_kg == pytest.approx(392.0)


def test_builtin_identity_and_hash():
    z = Rig.builtin("zju6dof")
    assert z.is_builtin and z.builtin_name == "zju6dof" and z.n_legs == 6
    assert Rig.builtin("shaking_table").n_legs == 8
    # same content in memory (other key order, ints for floats) = same hash, still built-in
    sec = z.sections
    sec = {s: dict(reversed(list(v.items()))) for s, v in reversed(list(sec.items()))}
    sec["fluid"]["p_supply_Pa"] = 14000000  # int spelling
    m = Rig(sec, name="copy")
    assert m.content_hash == z.content_hash and m.is_builtin and m.source is None
    w = z.with_(body__m_payload_kg=300.0)
    assert w.content_hash != z.content_hash and not w.is_builtin
    assert w.platform().params.m_kg == pytest.approx(z.platform().params.m_kg + 100.0)
    # the control period is part of the content
    c = z.with_(control__dt_s=0.001)
    assert c.dt_s == 0.001 and c.content_hash != z.content_hash
    assert c.plant(compiled=False, noise=False).dt_s == 0.001


def test_comments_and_path_do_not_change_hash(tmp_path):
    text = (RIGS / "lab6.toml").read_text()
    stripped = "\n".join(line.split("#")[0].rstrip() for line in text.splitlines())
    f = tmp_path / "other_name.toml"
    f.write_text(stripped)
    assert Rig.from_toml(f).content_hash == Rig.from_toml(RIGS / "lab6.toml").content_hash


@pytest.mark.parametrize("edit, words", [
    (lambda s: s.replace("m_rod_kg = 10.0", "m_rod_kg = -1.0"), ("[body]", "m_rod_kg")),
    (lambda s: s.replace("stroke_m = 0.350", "stroke_mm = 350"), ("[cylinder]", "stroke_mm")),
    (lambda s: s.replace("[control]", "") + "\n[control]\ndt_s = 0.0\n", ("[control]", "dt_s")),
    (lambda s: s + "\n[valve2]\nx = 1\n", ("valve2",)),
])
def test_bad_file_one_line_error(tmp_path, edit, words):
    f = tmp_path / "bad.toml"
    f.write_text(edit((RIGS / "lab6.toml").read_text()))
    with pytest.raises(ConfigError) as ei:
        Rig.from_toml(f)
    msg = str(ei.value)
    assert "\n" not in msg and str(f) in msg
    for w in words:
        assert w in msg


def test_missing_file_and_unknown_builtin():
    with pytest.raises(ConfigError, match="not found"):
        Rig.from_toml(RIGS / "nope.toml")
    with pytest.raises(ConfigError, match="built-in rigs"):
        Rig.builtin("nope")


def test_check_not_ok_outside_stroke_and_overload():
    lab6 = Rig.from_toml(RIGS / "lab6.toml")
    short = lab6.with_(geometry__q_min_m=1.20)  # neutral 1.189 m < fully retracted
    chk = short.check()
    assert not chk.ok and "q_min_m" in chk.problems[0] and "NOT OK" in str(chk)
    with pytest.raises(ConfigError, match="outside the stroke"):
        short.platform()
    heavy = lab6.with_(fluid__p_supply_Pa=0.5e6, fluid__p_return_Pa=0.1e6, body__m_payload_kg=2000.0)
    chk = heavy.check()
    assert not chk.ok and "supply can hold" in " ".join(chk.problems)
    # a slow valve only warns
    slow = lab6.with_(valve__Q_rated_m3_s=1e-5)
    chk = slow.check(speed_m_s=0.3)
    assert chk.ok and any("cannot move the platform" in w for w in chk.warnings)


def test_check_numbers_by_hand():
    """Static load and hydraulic frequency of the symmetric lab6 against hand formulas."""
    rig = Rig.from_toml(RIGS / "lab6.toml")
    d = rig.check().data
    pf = rig.platform()
    np.testing.assert_allclose(d["static_force_N"], pf.static_leg_forces(pf.X0), rtol=1e-9)
    cyl = rig.cylinder
    x = d["margin_retracted_m"][0]
    V1, V2 = cyl.V10_m3 + cyl.A1_m2 * x, cyl.V20_m3 + cyl.A2_m2 * (cyl.stroke_m - x)
    k = cyl.beta_e_Pa * (cyl.A1_m2 ** 2 / V1 + cyl.A2_m2 ** 2 / V2)
    m = d["reflected_mass_kg"][0]
    assert d["f_hydraulic_neutral_Hz"][0] == pytest.approx(np.sqrt(k / m) / (2 * np.pi), rel=1e-9)
    # heave at 0.2 m/s: leg speed = v * n_z, flow = A1 * that
    nz = pf.X0[2] / pf.lengths(pf.X0)[0]
    assert d["flow_needed_m3_s"][2] == pytest.approx(cyl.A1_m2 * 0.2 * nz, rel=1e-9)
    # the sampled conditioning is seeded: same numbers twice, others with another seed
    assert rig.check().data["cond_max"] == d["cond_max"]
    assert rig.check(seed=1).data["cond_max"] != d["cond_max"]


def test_reference_relative_to_rig():
    for rig in (Rig.builtin("zju6dof"), Rig.from_toml(RIGS / "lab6.toml")):
        ref = rig.heave(4.0, fraction=0.5, ramp_s=0.5)
        A = 0.5 * rig.heave_range_m()
        assert ref.X.shape == (2000, 6) and np.max(ref.X[:, 2] - rig.X0[2]) == pytest.approx(A, rel=1e-3)
        assert ref.joint.shape == (2000, 3 * rig.n_legs) and ref.pose.shape == (2000, 18)
    from optctl.exceptions import ModelError

    with pytest.raises(ModelError, match="stroke"):
        rig.heave(2.0, amplitude_m=1.5 * rig.heave_range_m())


def test_gains_by_parameter_name():
    rig = Rig.from_toml(RIGS / "lab6.toml")
    law = rig.cascade_law(ki_per_s=77.0, lam_per_s=5.0, velocity="kalman")
    p = law.default_params()
    assert p[law.param_names.index("ki_per_s")] == 77.0 and p[law.param_names.index("lam_per_s")] == 5.0
    assert law.dt_s == rig.dt_s
    pf = rig.platform()
    assert p[law.param_names.index("m_kg")] == pytest.approx(pf.params.m_rod_kg + pf.params.m_kg / 6)
    with pytest.raises(ConfigError, match="unknown gain 'kp'"):
        rig.cascade_law(kp=1.0)
    pid = rig.pid_law(Kp=33.0)
    assert pid.nu == 6


def test_default_gain_cascade_holds_neutral_on_new_rig():
    """Defaults that work (issue 13): the default-gain cascade on lab6 (not built in)
    holds the neutral pose for 4 s on the mismatched plant without reaching an end stop.
    With the old default design mass (the 10 kg rod) it drifts into the extended end
    stop after 3.1 s."""
    rig = Rig.from_toml(RIGS / "lab6.toml")
    plant = rig.plant(mismatch=True, mismatch_seed=0)
    N = int(round(4.0 / rig.dt_s))
    q0 = rig.platform().lengths(rig.X0)
    ref = np.hstack([np.tile(q0, (N, 1)), np.zeros((N, 12))])
    from optctl.sim import simulate

    tr = simulate(plant, rig.cascade_law().compiled(), ref, seed=0)
    assert not tr.diverged and len(tr.t_s) == N
    err = np.abs(tr.truth["q"] - q0).max()
    assert err < 0.5 * 0.175, f"max leg error {err * 1e3:.1f} mm"


# -- codegen for a rig ----------------------------------------------------------------
def test_codegen_rig_mismatch_errors(tmp_path):
    from optctl.codegen.package import generate
    from optctl.codegen.targets import rig_legs
    from optctl.exceptions import CodegenError

    assert {"cascade6", "cascade_ik6", "sync_cascade6"} <= set(rig_legs())
    lab6, lab8 = Rig.from_toml(RIGS / "lab6.toml"), Rig.from_toml(RIGS / "lab8.toml")
    with pytest.raises(CodegenError, match=r"'alloc8' is tied to the shaking_table rig.*6 legs"):
        generate("alloc8", tmp_path / "a", rig=lab6)
    with pytest.raises(CodegenError, match=r"'cascade_ik6' needs a 6-leg rig; rig 'lab8' has 8 legs"):
        generate("cascade_ik6", tmp_path / "b", rig=lab8)
    with pytest.raises(ConfigError, match="unknown gain 'nope'"):
        generate("cascade6", tmp_path / "c", rig=lab6, gains={"nope": 1.0})
    assert not any(tmp_path.iterdir())  # refused before writing anything


def test_codegen_builds_for_the_rig(tmp_path, monkeypatch):
    """The law is built for the rig with the gains as defaults, the replay trajectory is
    recorded on the rig's plant, and the cache key names the rig's content and gains."""
    import optctl.codegen.package as pkg
    from optctl.codegen import trajectories as tj

    seen = {}

    def fake_generate_package(law, out_dir, prefix=None, *, trajectory=None, trajectory_id=None, **kw):
        seen.update(law=law, trajectory=trajectory, tid=trajectory_id)
        return out_dir

    monkeypatch.setattr(pkg, "generate_package", fake_generate_package)
    lab6 = Rig.from_toml(RIGS / "lab6.toml")
    pkg.generate("cascade6", tmp_path, rig=lab6, gains={"ki_per_s": 55.0})
    law = seen["law"]
    assert law.default_params()[law.param_names.index("ki_per_s")] == 55.0
    assert law.default_params()[law.param_names.index("m_kg")] == pytest.approx(10.0 + 392.0 / 6)
    assert lab6.content_hash in seen["tid"] and '"ki_per_s": 55.0' in seen["tid"]
    pkg.generate("cascade6", tmp_path, rig=lab6.with_(body__m_payload_kg=80.0))
    assert lab6.content_hash not in seen["tid"] and "gains" not in seen["tid"]
    # the recorded loop runs on lab6: the first measured leg lengths are lab6's neutral
    Y, R = tj.platform_closed_loop(law, seconds=0.02, seed=0, rig=lab6)
    q0 = lab6.platform().lengths(lab6.X0)
    np.testing.assert_allclose(Y[0, :6], q0, atol=1e-3)
    np.testing.assert_allclose(R[0, :6], q0, atol=1e-9)
    assert tj._plant(law.dt_s, lab6).design.params.m_kg == pytest.approx(392.0)
    assert tj._plant(law.dt_s).design.params.m_kg == pytest.approx(722.0)  # default: zju6dof
