"""FMI export (issue #19): controller FMUs around the generated C packages and the plant
FMU of the simulated rig, checked with FMPy.

* ``fmpy.validate_fmu`` finds no problem (cascade_ik6 FMI 2.0 and 3.0, plant FMI 2.0);
* FMPy's ``simulate_fmu`` on the package's recorded replay reproduces the Python law's
  commands and statuses to the package's tolerance;
* a tunable parameter changed through FMI mid-run changes the commands exactly as
  ``law.step`` with that parameter; ``doStep`` over k periods = k steps; a bad input is
  ``fmi2Error`` with the held (finite) command; reset restarts the law;
* the plant FMU equals the simulator's plant (fed the same noise samples), its own
  seeded noise has the simulator's statistics;
* controller FMU + plant FMU in a loop reproduce ``optctl.sim.simulate`` of the
  seed-001 cascade-dob set-up (the ``optctl run seed001-dob-cascade`` loop) bit for bit
  with the noise fed in.

``OPTCTL_FMU_ALL=1`` adds the other issue targets (sync_cascade6, alloc8, mpc20_leg,
nmpc_rti; FMI 2 and 3): their package generation takes 10-110 s each on this machine.
"""

from __future__ import annotations

import os
import shutil
import sys
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from optctl.cli import main  # noqa: E402
from optctl.fmi import build_controller_fmu, build_plant_fmu, replay_data  # noqa: E402
from optctl.fmi.master import Slave, closed_loop  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmu")
    return {
        ("cascade_ik6", 2): build_controller_fmu("cascade_ik6", d / "cascade_ik6_2.fmu", fmi=2),
        ("cascade_ik6", 3): build_controller_fmu("cascade_ik6", d / "cascade_ik6_3.fmu", fmi=3),
        ("plant", 2): build_plant_fmu(d / "plant_2.fmu", fmi=2),
        ("plant", 3): build_plant_fmu(d / "plant_3.fmu", fmi=3),
    }


def _law(name):
    from optctl.codegen.targets import targets

    return targets()[name][1]()


def replay_with_fmpy(path):
    """FMPy's own simulate_fmu along the package's replay; returns (U, status, replay)."""
    rd = replay_data(path)
    md = read_model_description(str(path))
    ins = [v.name for v in md.modelVariables if v.causality == "input"]
    x0n = [v.name for v in md.modelVariables if v.name.startswith("x0.")]
    un = [v.name for v in md.modelVariables if v.name.startswith("u.")]
    N, dt = len(rd["status"]), float(md.defaultExperiment.stepSize)
    sig = np.zeros(N, dtype=[("time", float)] + [(n, float) for n in ins])
    sig["time"] = np.arange(N) * dt
    for j, v in enumerate(np.hstack([rd["y"], rd["r"]]).T):
        sig[ins[j]] = v
    res = simulate_fmu(str(path), start_time=0.0, stop_time=N * dt, output_interval=dt, input=sig,
                       start_values={n: float(v) for n, v in zip(x0n, rd["x0"])}, output=un + ["status"])
    # the outputs after the doStep from t_k are step k's command
    return np.column_stack([res[n] for n in un])[1 : N + 1], np.asarray(res["status"][1 : N + 1]), rd


def assert_replay(path):
    U, st, rd = replay_with_fmpy(path)
    sc = np.where(rd["u_scale"] > 0, rd["u_scale"], 1.0)
    assert U.shape == rd["u"].shape
    assert np.all(np.abs(U - rd["u"]) <= rd["rtol"] * sc + rd["atol"])
    assert np.array_equal(st, rd["status"])


@pytest.mark.parametrize("fmi", [2, 3])
def test_controller_fmu_validates_and_replays(fmus, fmi):
    path = fmus[("cascade_ik6", fmi)]
    assert validate_fmu(str(path)) == []
    assert_replay(path)
    md = read_model_description(str(path))
    assert md.coSimulation.canHandleVariableCommunicationStepSize is False
    law = _law("cascade_ik6")
    assert float(md.defaultExperiment.stepSize) == law.dt_s
    tun = [v for v in md.modelVariables if v.causality == "parameter" and v.variability == "tunable"]
    assert [v.name for v in tun] == list(law.param_names)
    assert [float(v.start) for v in tun] == [float(a) for a in law.default_params()]
    units = {v.name: v.unit for v in tun}
    assert units["ki_per_s"] == "1/s" and units["m_kg"] == "kg" and units["Fd_prior0_N"] == "N"
    assert {u.name for u in md.unitDefinitions} >= {"1/s", "kg", "N", "rad/s"}
    kinds = {(v.causality, v.variability) for v in md.modelVariables if v.name.startswith("x.")}
    assert kinds == {("local", "discrete")}
    assert sum(v.causality == "input" for v in md.modelVariables) == law.ny + law.nr
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    plat = "linux64" if fmi == 2 else "x86_64-linux"
    assert f"binaries/{plat}/cascade_ik6.so" in names
    assert {"sources/cascade_ik6.c", "sources/cascade_ik6_core.c", "sources/fmu_cascade_ik6.c"} <= names
    if fmi == 3:
        assert "sources/buildDescription.xml" in names


@pytest.mark.skipif(shutil.which("cmake") is None, reason="FMPy builds source FMUs with cmake")
def test_source_fmu_rebuilds_with_fmpy_and_replays(fmus, tmp_path):
    """The sources inside are complete: FMPy's own build (buildDescription.xml, FMPy's
    headers, cmake) makes a binary that replays like the shipped one."""
    from fmpy.build import build_platform_binary

    d = tmp_path / "x"
    with zipfile.ZipFile(fmus[("cascade_ik6", 3)]) as z:
        for n in z.namelist():
            if not n.startswith("binaries/"):
                z.extract(n, d)
    build_platform_binary(str(d.resolve()))
    out = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(out, "w") as z:
        for f in sorted(d.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(d).as_posix())
    assert "binaries/x86_64-linux/cascade_ik6.so" in zipfile.ZipFile(out).namelist()
    assert_replay(out)


def test_replay_check_detects_a_wrong_command(fmus, monkeypatch):
    """The replay comparison is not vacuous: a perturbed expected command fails it."""
    real = replay_data

    def bad(path):
        rd = real(path)
        rd["u"] = rd["u"].copy()
        rd["u"][7, 2] += 1e-6 * max(1.0, rd["u_scale"][2])
        return rd

    monkeypatch.setattr(sys.modules[__name__], "replay_data", bad)
    with pytest.raises(AssertionError):
        assert_replay(fmus[("cascade_ik6", 2)])


def _python_run(law, rd, n, change=None):
    x = rd["x0"].copy()
    p = law.default_params()
    out = []
    for k in range(n):
        if change is not None and k == change[0]:
            p = p.copy()
            p[change[1]] = change[2]
        u, x, _ = law.step(x, rd["y"][k], rd["r"][k], p)
        out.append(np.asarray(u, dtype=float).reshape(-1))
    return np.array(out)


@pytest.mark.parametrize("fmi", [2, 3])
def test_tunable_parameter_change_matches_law_step(fmus, fmi):
    path = fmus[("cascade_ik6", fmi)]
    law = _law("cascade_ik6")
    rd = replay_data(path)
    i = list(law.param_names).index("ki_per_s")
    new = 1.3 * float(law.default_params()[i])
    n, k_change = 120, 40
    s = Slave(path)
    try:
        yn, rn, un = s.names("y."), s.names("r."), s.names("u.")
        s.set(s.names("x0."), rd["x0"])
        s.start()
        U = []
        for k in range(n):
            if k == k_change:
                s.set(["ki_per_s"], [new])
                assert s.get(["ki_per_s"])[0] == new
            s.set(yn, rd["y"][k])
            s.set(rn, rd["r"][k])
            s.step()
            U.append(s.get(un))
        if fmi == 3:
            assert s.get(["time"])[0] == n * s.dt_s
    finally:
        s.close()
    U = np.array(U)
    want = _python_run(law, rd, n, (k_change, i, new))
    sc = np.where(rd["u_scale"] > 0, rd["u_scale"], 1.0)
    assert np.all(np.abs(U - want) <= 1e-9 * sc)
    # and the change mattered: the commands after it differ from the default-parameter replay
    assert np.max(np.abs(U[k_change + 1 :] - rd["u"][k_change + 1 : n]) / sc) > 1e-6


def test_dostep_over_k_periods_is_k_steps_and_other_steps_are_refused(fmus):
    path = fmus[("cascade_ik6", 2)]
    rd = replay_data(path)

    def run(chunks):
        s = Slave(path)
        try:
            s.set(s.names("x0."), rd["x0"])
            s.start()
            s.set(s.names("y."), rd["y"][5])
            s.set(s.names("r."), rd["r"][5])
            for c in chunks:
                s.step(c)
            return s.get(s.names("u.")), s.get(s.names("x."))
        finally:
            s.close()

    u3, x3 = run([3])
    u1, x1 = run([1, 1, 1])
    assert np.array_equal(u3, u1) and np.array_equal(x3, x1)
    u2, x2 = run([1, 1])
    assert not np.array_equal(x2, x3)
    s = Slave(path)
    try:
        s.start()
        with pytest.raises(FMICallException):
            s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.5 * s.dt_s)
    finally:
        s.close()


def test_error_status_is_fmi_error_with_finite_held_command_and_reset_restarts(fmus):
    path = fmus[("cascade_ik6", 2)]
    rd = replay_data(path)
    s = Slave(path)
    try:
        yn, rn, un = s.names("y."), s.names("r."), s.names("u.")
        s.set(s.names("x0."), rd["x0"])
        s.start()
        for k in range(3):
            s.set(yn, rd["y"][k])
            s.set(rn, rd["r"][k])
            s.step()
        u_ok = s.get(un)
        assert np.array_equal(u_ok, rd["u"][2])
        y_bad = rd["y"][3].copy()
        y_bad[0] = np.nan
        s.set(yn, y_bad)
        with pytest.raises(FMICallException):
            s.step()
        assert s.get_int(["status"])[0] == -1  # E_NONFINITE
        assert s.get_int(["n_held"])[0] == 1
        u_err = s.get(un)
        assert np.all(np.isfinite(u_err)) and np.array_equal(u_err, u_ok)  # the hold value
        with pytest.raises(FMICallException):  # a non-finite parameter is refused
            s.set(["ki_per_s"], [np.inf])
        # reset: back to the instantiated state; the replay restarts from step 0
        s.fmu.reset()
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s._k = 0
        s.set(s.names("x0."), rd["x0"])
        s.start()
        s.set(yn, rd["y"][0])
        s.set(rn, rd["r"][0])
        s.step()
        assert np.array_equal(s.get(un), rd["u"][0])
        assert s.get_int(["n_held"])[0] == 0
    finally:
        s.close()


def test_degraded_status_is_fmi2_warning_with_the_valid_command(tmp_path):
    """pid_axes saturates its valve voltage: status SATURATED (1) -> fmi2Warning, not an error."""
    path = build_controller_fmu("pid_axes", tmp_path / "pid_axes.fmu", fmi=2)
    md = read_model_description(str(path))
    assert {v.name: v.unit for v in md.modelVariables}["u.valve_0_V"] == "V"
    s = Slave(path)
    try:
        s.start()
        s.set(s.names("y."), np.zeros(3))
        s.set(s.names("r."), np.full(3, 1e3))
        rc = s.fmu.fmi2DoStep(s.fmu.component, 0.0, s.dt_s, 1)  # FMPy's raw call returns the status
        assert rc == 1  # fmi2Warning
        assert s.get_int(["status"])[0] == 1
        u = s.get(s.names("u."))
        assert np.all(np.isfinite(u)) and np.all(u > 0)
        s.set(s.names("r."), np.zeros(3))
        assert s.fmu.fmi2DoStep(s.fmu.component, s.dt_s, s.dt_s, 1) in (0, 1)
    finally:
        s.close()


def test_plant_fmu_validates_and_equals_the_simulator_plant(fmus):
    path = fmus[("plant", 2)]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["y.q1_m"] == "m" and units["y.P1_1_Pa"] == "Pa" and units["w.Fz_N"] == "N"
    assert units["truth.qd1_m_s"] == "m/s" and units["w.Mx_Nm"] == "N.m"
    ud = {u.name: u for u in md.unitDefinitions}
    assert ud["Pa"].baseUnit.kg == 1 and ud["Pa"].baseUnit.m == -1 and ud["Pa"].baseUnit.s == -2
    from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

    pl = HydraulicPlatformPlant("zju6dof", dt_s=0.002, mismatch=True, mismatch_seed=0)
    n, N = pl.n, 200
    rng, rng2 = np.random.default_rng(5), np.random.default_rng(5)
    s = Slave(path)
    try:
        yn, en, un = s.names("y."), s.names("eps."), s.names("u.")
        s.set_int(["noise_mode"], [2])
        s.set(en, rng2.standard_normal(len(en)))
        s.start()
        x = pl.initial_state(rng)
        y, sy = pl.measure(x, pl.initial_sensor_state(x), rng)
        w = np.array([0.0, 0.0, -200.0, 10.0, 0.0, 0.0])
        for k in range(N):
            assert np.array_equal(s.get(yn), y), k
            u = 0.05 * np.sin(2 * np.pi * k / 100 + np.arange(n))
            s.set(un, u)
            s.set(s.names("w."), w)
            s.set(en, rng2.standard_normal(len(en)))
            s.step()
            x = pl.advance(x, u, w)
            y, sy = pl.measure(x, sy, rng)
        xs = s.get(s.names("x."))
        assert np.max(np.abs(xs - x) / np.maximum(np.abs(x), 1.0)) <= 1e-9
        tq = s.get([f"truth.q{i + 1}_m" for i in range(n)])
        assert np.allclose(tq, pl.truth(x)["q"], rtol=1e-12, atol=0)
    finally:
        s.close()


def test_plant_fmu_with_imperfections_equals_the_simulator_plant(tmp_path):
    """Rig imperfections (command delay, DAC, hysteresis, supply dynamics in the period
    map; sensor gain/offset errors in the sensor model) are in the FMU too."""
    from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

    path = build_plant_fmu(tmp_path / "plant_imp.fmu", imperfections=True)
    assert validate_fmu(str(path)) == []
    pl = HydraulicPlatformPlant("zju6dof", dt_s=0.002, mismatch=True, mismatch_seed=0, imperfections=True)
    assert pl._calibrated and pl.nx > 13 + 4 * pl.n
    rng, rng2 = np.random.default_rng(6), np.random.default_rng(6)
    s = Slave(path)
    try:
        yn, en, un = s.names("y."), s.names("eps."), s.names("u.")
        assert len(s.names("x.")) == pl.nx and "truth.p_supply_Pa" in s.vars
        s.set_int(["noise_mode"], [2])
        s.set(en, rng2.standard_normal(len(en)))
        s.start()
        x = pl.initial_state(rng)
        y, sy = pl.measure(x, pl.initial_sensor_state(x), rng)
        for k in range(120):
            assert np.array_equal(s.get(yn), y), k
            u = 0.05 * np.sin(2 * np.pi * k / 100 + np.arange(pl.n))
            s.set(un, u)
            s.set(en, rng2.standard_normal(len(en)))
            s.step()
            x = pl.advance(x, u, np.zeros(6))
            y, sy = pl.measure(x, sy, rng)
        assert np.array_equal(s.get(s.names("x.")), x)
    finally:
        s.close()


def test_plant_fmu_fmi3_validates_and_equals_fmi2(fmus):
    assert validate_fmu(str(fmus[("plant", 3)])) == []
    with zipfile.ZipFile(fmus[("plant", 3)]) as z:
        assert "binaries/x86_64-linux/optctl_plant.so" in z.namelist()
    a, b = (_noise_run(fmus[("plant", f)], 1, 4, 40) for f in (2, 3))
    assert np.array_equal(a, b) and np.all(np.isfinite(a))


def _noise_run(path, mode, seed, N=400, eps=None):
    s = Slave(path)
    try:
        yn = s.names("y.")
        s.set_int(["noise_mode", "noise_seed"], [mode, seed])
        if eps is not None:
            s.set(s.names("eps."), eps[0])
        s.start()
        Y = []
        for k in range(N):
            Y.append(s.get(yn))
            if eps is not None and k + 1 < N:
                s.set(s.names("eps."), eps[k + 1])
            s.step()
        return np.array(Y)
    finally:
        s.close()


def test_plant_fmu_internal_noise_has_the_simulator_statistics(fmus):
    path = fmus[("plant", 2)]
    ny = sum(v.name.startswith("eps.") for v in read_model_description(str(path)).modelVariables)
    N = 300
    clean = _noise_run(path, 0, 0, N)
    sim = _noise_run(path, 2, 0, N, np.random.default_rng(11).standard_normal((N, ny))) - clean
    own = _noise_run(path, 1, 7, N) - clean
    own_b = _noise_run(path, 1, 8, N) - clean
    assert np.array_equal(_noise_run(path, 1, 7, N) - clean, own)  # seeded: reproducible
    assert not np.array_equal(own, own_b)
    for a, b in ((own, sim), (own_b, sim)):
        sd_a, sd_b = a[50:].std(axis=0), b[50:].std(axis=0)  # after the filter's start
        m = sd_b > 0
        assert np.all(np.abs(sd_a[m] / sd_b[m] - 1) < 0.35)
        assert abs(np.mean(sd_a[m] / sd_b[m]) - 1) < 0.1
        assert np.all(np.abs(a[50:].mean(axis=0)) <= 4 * sd_b / np.sqrt((N - 50) / 20) + 1e-12)


@pytest.fixture(scope="module")
def seed001(tmp_path_factory):
    """The seed-001 cascade-dob loop of ``optctl run seed001-dob-cascade`` (its plant,
    reference and law; default gains), short, with its simulate() trace."""
    from optctl.experiments.seed001_dob_cascade import EXPERIMENT as E
    from optctl.fmi.controller import build_law_fmu
    from optctl.sim import simulate

    plant = E._plant()
    _, _, ref = E.reference(plant.design, plant.dt_s, 0.3)
    law = E._cascade(plant, True)
    p = law.default_params()
    p[list(law.param_names).index("ki_per_s")] *= 1.1  # not the package default: set through FMI
    tr = simulate(plant, law, ref, seed=3, params=p)
    d = tmp_path_factory.mktemp("cl")
    fmu = build_law_fmu(law, d / "cascade_dob.fmu", fmi=2, trajectory=(tr.y, ref))
    return plant, law, p, ref, tr, fmu


def test_closed_loop_of_the_two_fmus_reproduces_simulate(fmus, seed001):
    plant, law, p, ref, tr, fmu = seed001
    eps = np.random.default_rng(3).standard_normal((len(ref), plant.ny))  # simulate's stream
    res = closed_loop(fmu, fmus[("plant", 2)], ref, noise_mode=2, eps=eps,
                      params=dict(zip(law.param_names, p)), x0_from_y0=law.initial_state)
    for key in ("y", "u"):
        a, b = res[key], getattr(tr, key)
        sc = np.max(np.abs(b), axis=0)
        assert np.all(np.abs(a - b) <= 1e-9 * np.where(sc > 0, sc, 1.0)), key
    assert np.array_equal(res["status"], tr.status)
    n = plant.n
    assert np.allclose(res["truth"][:, :n], tr.truth["q"], rtol=1e-9, atol=0)
    # the plant's own seeded noise: the same effect on the loop statistically. The statistic
    # is the rms command deviation from the noise-free loop (simulate's stream: 2.2-2.6e-3 over
    # seeds 3-5; the FMU's generator: 2.0-2.6e-3 over seeds 12-14, measured)
    pr = dict(zip(law.param_names, p))
    clean = closed_loop(fmu, fmus[("plant", 2)], ref, noise_mode=0, params=pr, x0_from_y0=law.initial_state)
    own = closed_loop(fmu, fmus[("plant", 2)], ref, noise_mode=1, seed=12, params=pr, x0_from_y0=law.initial_state)
    d_sim = np.sqrt(np.mean((res["u"] - clean["u"]) ** 2))
    d_own = np.sqrt(np.mean((own["u"] - clean["u"]) ** 2))
    assert d_sim > 0 and 0.7 < d_own / d_sim < 1.4
    assert not np.array_equal(own["u"], res["u"])


def test_cli_fmu_usage_errors_exit_2(tmp_path, capsys):
    assert main(["fmu", "no_such_target", "--out", str(tmp_path / "a.fmu")]) == 2
    assert "unknown target" in capsys.readouterr().err
    assert main(["fmu", "cascade6", "--out", str(tmp_path / "a.zip")]) == 2
    assert ".fmu" in capsys.readouterr().err
    assert main(["fmu", "plant", "--gains", str(tmp_path / "g.json"), "--out", str(tmp_path / "p.fmu")]) == 2
    with pytest.raises(SystemExit) as e:
        main(["fmu", "cascade6", "--fmi", "4", "--out", str(tmp_path / "a.fmu")])
    assert e.value.code == 2
    assert not list(tmp_path.glob("*.fmu"))


def test_cli_fmu_writes_a_valid_fmu(tmp_path, capsys):
    out = tmp_path / "c.fmu"
    assert main(["fmu", "cascade_ik6", "--out", str(out)]) == 0
    assert validate_fmu(str(out)) == []
    md = ET.fromstring(zipfile.ZipFile(out).read("modelDescription.xml"))
    assert md.get("fmiVersion") == "2.0"


@pytest.mark.skipif(os.environ.get("OPTCTL_FMU_ALL", "") in ("", "0"),
                    reason="set OPTCTL_FMU_ALL=1 (generation of these packages takes 10-110 s each)")
@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("name", ["sync_cascade6", "alloc8", "mpc20_leg", "nmpc_rti"])
def test_issue_targets_validate_and_replay(tmp_path, name, fmi):
    path = build_controller_fmu(name, tmp_path / f"{name}.fmu", fmi=fmi)
    assert validate_fmu(str(path)) == []
    assert_replay(path)
