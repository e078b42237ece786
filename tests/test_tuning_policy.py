"""The one tuning policy (optctl.tuning_policy): robustness, roughness budget, edge rule.

The closed loops are a single valve-controlled cylinder moving a mass (exact
zero-order-hold discretisation of its linear model, valve saturation on the input,
end stops at +-20 mm), fused with the joint PID into one compiled loop: a tuning run
costs ~10 ms. Its hydraulic resonance depends on the bulk modulus, so the position
loop's gain limit does too: nominal stable up to Kp ~ 125 1/m, with the bulk modulus
x 0.6 only up to Kp ~ 75 — the nominal optimum (highest stable gain) diverges on the
x 0.6 plant, which is what the policy must reject.
"""

from __future__ import annotations

import math
import pickle
from functools import partial

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from optctl import tuning_policy as tp
from optctl.exceptions import ConfigError
from optctl.laws.pid import joint_pid_law, pid_params
from optctl.sim import simulate
from optctl.sim.loop import Plant
from optctl.sim.metrics import peak, rms

DT = 0.002


class AxisPlant(Plant):
    """One valve-controlled cylinder and a mass; x = [pos, vel, load pressure, spool]."""

    nu, nw = 1, 1
    alpha = 0.0  # no sensor low-pass
    raw_noise_dim = 1

    def __init__(self, variant: tp.PlantVariant = tp.NOMINAL, *, noise_m: float = 1e-5, stroke_m: float = 0.02):
        A, m, beta, Vt, Ct, b, tau_v = 2e-3, 500.0 * variant.payload_scale, 7e8 * variant.bulk_modulus_scale, \
            4e-4, 5e-12, 2000.0, 1 / 300
        Kq = 1e-3 * variant.flow_gain_scale
        c = 4 * beta / Vt
        Ac = np.array([[0, 1, 0, 0], [0, -b / m, A / m, 0], [0, -c * A, -c * Ct, c * Kq], [0, 0, 0, -1 / tau_v]])
        Bc = np.array([[0], [0], [0], [1 / tau_v]])
        M = sla.expm(np.block([[Ac, Bc], [np.zeros((1, 5))]]) * DT)
        self.Ad, self.Bd = M[:4, :4], M[:4, 4]
        self.dt_s, self.noise_m, self.stroke_m = DT, noise_m, stroke_m

    @property
    def noise_sd(self):
        return np.array([self.noise_m])

    def quantise(self, v):
        return v

    def raw_measure(self, x):
        return np.array([x[0]])

    def initial_state(self, rng):
        return np.zeros(4)

    def initial_sensor_state(self, x0):
        return np.array([x0[0]])

    def advance(self, x, u, w):
        return self.Ad @ x + self.Bd * float(np.clip(np.asarray(u, dtype=float).reshape(-1)[0], -1.0, 1.0))

    def measure(self, x, s, rng):
        y = np.array([x[0] + self.noise_m * rng.standard_normal()])
        return y, y

    def truth(self, x):
        return {"q": x[:1].copy()}

    def check(self, x):
        if not np.all(np.isfinite(x)):
            return "non-finite plant state"
        return f"end stop (x = {x[0]:.4f} m)" if abs(x[0]) > self.stroke_m else None

    def fused_period(self, law, delay=0):
        xp, s, c, yp = ca.MX.sym("xp", 4), ca.MX.sym("s", 1), ca.MX.sym("c", law.nx), ca.MX.sym("yprev", 1)
        r, eps, w, p = ca.MX.sym("r", law.nr), ca.MX.sym("eps", 1), ca.MX.sym("w", 1), ca.MX.sym("p", law.np_)
        y = xp[0] + self.noise_m * eps
        u, cn, st, dg = law.function(c, yp if delay else y, r, p)
        xn = ca.DM(self.Ad) @ xp + ca.DM(self.Bd) * ca.fmin(ca.fmax(u[0], -1), 1)
        return ca.Function("axis_period", [xp, s, c, yp, r, eps, w, p], [xn, y, cn, y, y, u, st, dg, xp[0]],
                           ["xp", "s", "c", "yprev", "r", "eps", "w", "p"],
                           ["xp_next", "s_next", "c_next", "yprev_next", "y", "u", "status", "diag", "truth"])

    def truth_from_vector(self, O):
        return {"q": O[:, :1]}

    def check_vector(self, O):
        bad = ~np.all(np.isfinite(O), axis=0) | (np.abs(O[0]) > self.stroke_m)
        if not bad.any():
            return None
        j = int(np.argmax(bad))
        return j, f"end stop (x = {O[0, j]:.4f} m)"


def axis_plant(variant: tp.PlantVariant) -> Plant:
    """The variant as plant-construction options: factors into the model, loop gain as a block."""
    return variant.with_loop_gain(AxisPlant(variant))


_T = np.arange(1000) * DT  # 2 s
_A, _F = 0.010, 1.0  # 10 mm, 1 Hz
REF = np.c_[_A * np.sin(2 * np.pi * _F * _T), _A * 2 * np.pi * _F * np.cos(2 * np.pi * _F * _T),
            -_A * (2 * np.pi * _F) ** 2 * np.sin(2 * np.pi * _F * _T)]
LAW = joint_pid_law(1, DT, ny=1)
BOUND_MM = 5.0


def evaluate(gains, variant, seed, *, Kd=0.0):
    """Module-level (picklable) evaluation: RMS error [mm] after 0.5 s, peak error [mm]."""
    tr = simulate(axis_plant(variant), LAW, REF, seed=seed,
                  params=pid_params(1, gains["Kp"], gains.get("Ki", 0.0), gains.get("Kd", Kd)))
    e = (tr.ref[:, :1] - tr.truth["q"])[250:]
    if tr.diverged or not len(e):
        return tp.summarise(tr, metric=math.inf, error=math.inf)
    return tp.summarise(tr, metric=1e3 * rms(e), error=1e3 * peak(e))


SET_BETA = tp.HYDRAULIC_SET.subset(["bulk_modulus_x0.6"])
NOMINAL_ONLY = tp.UncertaintySet("nominal only", (tp.NOMINAL,))
SET_END = tp.HYDRAULIC_SET.subset(["bulk_modulus_x0.6", "loop_gain_x2"])


# -- the set and its realisation -----------------------------------------------------------------


def test_hydraulic_set_is_the_issue_set():
    s = {v.name: v.factors() for v in tp.HYDRAULIC_SET.variants}
    assert s == {"nominal": {}, "payload_+50%": {"payload_scale": 1.5}, "bulk_modulus_x0.6": {"bulk_modulus_scale": 0.6},
                 "flow_gain_+15%": {"flow_gain_scale": 1.15}, "flow_gain_-15%": {"flow_gain_scale": 0.85},
                 "loop_gain_x2": {"loop_gain": 2.0}}
    assert all(v.reason for v in tp.HYDRAULIC_SET.variants + tp.PLANAR_SET.variants)
    assert tp.PLANAR_SET.nominal.is_nominal and {"inertia_scale", "friction_scale", "torque_constant_scale",
                                                  "loop_gain"} <= {k for v in tp.PLANAR_SET.variants
                                                                   for k in v.factors()}
    with pytest.raises(ConfigError, match="first variant must be the nominal"):
        tp.UncertaintySet("bad", (tp.HYDRAULIC_SET["loop_gain_x2"],))
    with pytest.raises(ConfigError, match="bulk_modulus_scale must be"):
        tp.PlantVariant("x", bulk_modulus_scale=0.0)


def test_hydraulic_variants_are_plant_construction_options():
    """Each variant changes the simulated plant's physics, nothing else."""
    from optctl.rig import Rig

    rig = Rig.builtin("zju6dof")
    kw = dict(mismatch=False, compiled=False)
    nom = tp.NOMINAL.hydraulic_plant(rig, **kw)
    beta = tp.HYDRAULIC_SET["bulk_modulus_x0.6"].cached_hydraulic_plant(rig, **kw)
    assert beta.cylinders[0].beta_e_Pa == pytest.approx(0.6 * nom.cylinders[0].beta_e_Pa)
    kq = tp.HYDRAULIC_SET["flow_gain_-15%"].cached_hydraulic_plant(rig, **kw)
    assert kq.cylinders[0].kq == pytest.approx(0.85 * nom.cylinders[0].kq)
    pay = tp.HYDRAULIC_SET["payload_+50%"].hydraulic_plant(rig, **kw)
    assert pay.true_platform.params.m_kg - nom.true_platform.params.m_kg == pytest.approx(0.5 * 200.0)
    given = tp.HYDRAULIC_SET["payload_+50%"].hydraulic_plant(rig, payload_kg=300.0, mismatch=False, compiled=False)
    assert given.mismatch_report["payload_kg"] == pytest.approx(450.0)
    lg = tp.HYDRAULIC_SET["loop_gain_x2"].with_loop_gain(nom)  # what hydraulic_plant() wraps around it
    assert isinstance(lg, tp.CommandGainPlant) and lg.gain == 2.0 and hasattr(lg, "fused_period")
    # the design model the controllers use is untouched
    assert rig.sections["fluid"]["beta_e_Pa"] == nom.cylinders[0].beta_e_Pa
    with pytest.raises(ConfigError, match="planar"):
        tp.PLANAR_SET["friction_x1.5"].hydraulic_plant(rig, **kw)
    # per-process plant cache keyed by content (rig hash, variant, keywords), never by object
    v = tp.HYDRAULIC_SET["bulk_modulus_x0.6"]
    assert v.cached_hydraulic_plant(Rig.builtin("zju6dof"), **kw) is beta  # same content, new rig object
    assert tp.HYDRAULIC_SET["flow_gain_-15%"].cached_hydraulic_plant(rig, **kw) is kq is not beta
    assert tp._plant_key("hydraulic", None, rig.content_hash, v, {"env": print}) is None  # not plain data


def test_planar_variants():
    from optctl.models.planar3rrr import load_planar3rrr

    p = load_planar3rrr()
    q0 = (0.2165, 0.25)
    nom = tp.NOMINAL.planar_plant(p, q0, compiled=False)
    inert = tp.PLANAR_SET["inertia_+30%"].planar_plant(p, q0, compiled=False)
    assert inert.model.params.I1_kgm2 == pytest.approx(1.3 * nom.model.params.I1_kgm2)
    assert inert.model.params.m_ee_kg == pytest.approx(1.3 * nom.model.params.m_ee_kg)
    fr = tp.PLANAR_SET["friction_x1.5"].planar_plant(p, q0, compiled=False)
    assert fr.model.params.f_c_Nm[0] == pytest.approx(1.5 * nom.model.params.f_c_Nm[0])
    kt = tp.PLANAR_SET["torque_constant_-15%"].planar_plant(p, q0, compiled=False)
    # torque = k sat(u): gain k on a drive limited at k tau_max
    assert isinstance(kt, tp.CommandGainPlant) and kt.gain == pytest.approx(0.85)
    assert kt.plant.params.tau_max_Nm == pytest.approx(0.85 * p.tau_max_Nm)
    assert not hasattr(kt, "fused_period")  # the planar plant has no fused loop: neither has its wrapper
    with pytest.raises(ConfigError, match="hydraulic"):
        tp.HYDRAULIC_SET["payload_+50%"].planar_plant(p, q0, compiled=False)


def test_command_gain_block_fused_equals_python_loop():
    """The x2 block is the same in the fused loop and the Python loop, and it does lower the margin."""
    plant = tp.CommandGainPlant(AxisPlant(), 2.0)
    assert isinstance(plant, Plant)
    p = pid_params(1, 50.0, 0.0, 0.0)
    a = simulate(plant, LAW, REF, seed=3, params=p, fused=False)
    b = simulate(plant, LAW, REF, seed=3, params=p, fused=True)
    assert a.n == b.n and a.diverged == b.diverged
    assert np.allclose(a.truth["q"], b.truth["q"], rtol=1e-9, atol=1e-12)
    assert np.allclose(2.0 * a.u, b.u, atol=1e-12)  # fused logs the command at the valve
    one = simulate(AxisPlant(), LAW, REF, seed=3, params=p)
    assert not np.allclose(one.truth["q"], b.truth["q"])
    # Kp = 100 is stable on the nominal plant, not with the loop gain doubled
    assert evaluate({"Kp": 100.0}, tp.NOMINAL, 1)["error"] < BOUND_MM
    assert evaluate({"Kp": 100.0}, tp.HYDRAULIC_SET["loop_gain_x2"], 1)["error"] > BOUND_MM


# -- roughness ----------------------------------------------------------------------------------


def test_roughness_measures_high_band_only():
    t = np.arange(1000) * DT
    hf = 0.03 * np.sin(2 * np.pi * 150.0 * t)
    assert tp.roughness(hf, DT) == pytest.approx(0.03 / math.sqrt(2), rel=1e-3)
    # a large slow command over a non-integer number of periods has no high band
    slow = 0.6 * np.sin(2 * np.pi * 0.7 * t) + 0.1
    assert tp.roughness(slow, DT) < 1e-4
    assert tp.roughness(slow + hf, DT) == pytest.approx(0.03 / math.sqrt(2), rel=2e-2)
    # channels: RMS over channels; full scale normalises
    two = np.c_[hf, np.zeros_like(hf)]
    assert tp.roughness(two, DT) == pytest.approx(0.03 / 2, rel=1e-3)
    assert tp.roughness(10 * hf, DT, u_full_scale=10.0) == pytest.approx(tp.roughness(hf, DT))
    assert tp.roughness(np.r_[hf[:-1], np.nan], DT) == math.inf
    with pytest.raises(ConfigError, match="Nyquist"):
        tp.roughness(hf, DT, f_c_Hz=300.0)


def test_roughness_budget_rejects_rough_candidates():
    """Same loop, a budget below what high gains need: the tuner stays under it."""
    free = tp.tune(evaluate, {"Kp": (5.0, 200.0)}, initial={"Kp": 20.0}, uncertainty=NOMINAL_ONLY, budget=24,
                   seed=0, error_bound=BOUND_MM, extend_edges=False)
    budget = 0.6 * free.roughness
    tight = tp.tune(evaluate, {"Kp": (5.0, 200.0)}, initial={"Kp": 20.0}, uncertainty=NOMINAL_ONLY, budget=24,
                    seed=0, error_bound=BOUND_MM, roughness_budget=budget, extend_edges=False)
    assert tight.roughness <= budget < free.roughness
    assert tight.gains["Kp"] < free.gains["Kp"] and tight.cost > free.cost
    rejected = [e for e in tight.log if e["reason"].startswith("roughness")]
    assert rejected and all(e["cost"] == math.inf and e["nominal"]["roughness"] > budget for e in rejected)
    assert any(e["nominal"]["metric"] < tight.cost for e in rejected)  # better tracking, rejected anyway
    assert tight.policy["roughness_budget"] == budget


# -- robustness ----------------------------------------------------------------------------------


def test_candidate_diverging_on_soft_oil_is_rejected_though_best_nominal():
    space = {"Kp": (5.0, 200.0)}
    naive = tp.tune(evaluate, space, initial={"Kp": 20.0}, uncertainty=NOMINAL_ONLY, budget=24, seed=0,
                    error_bound=BOUND_MM, extend_edges=False)
    robust = tp.tune(evaluate, space, initial={"Kp": 20.0}, uncertainty=SET_BETA, budget=24, seed=0,
                     error_bound=BOUND_MM, extend_edges=False)
    # the nominal-only optimum is better on the nominal plant but diverges with the oil softened
    assert naive.cost < robust.cost
    check = tp.assess(evaluate, naive.gains, SET_BETA, seed=1000, error_bound=BOUND_MM)
    assert not check.robust_ok and set(check.failures) == {"bulk_modulus_x0.6"}
    assert check.variants["bulk_modulus_x0.6"]["diverged"]
    assert check.variants["nominal"]["error"] < BOUND_MM
    assert check.to_dict()["uncertainty_set"]["name"] == SET_BETA.name and check.to_dict()["seed"] == 1000
    # the policy chose a robust candidate and rejected the better-nominal ones for that reason
    assert robust.robust_ok and robust.variants["bulk_modulus_x0.6"]["error"] <= BOUND_MM
    assert robust.gains["Kp"] < naive.gains["Kp"]
    rej = [e for e in robust.log if e["robust_ok"] is False]
    assert rej and all("bulk_modulus_x0.6" in e["reason"] and e["cost"] == math.inf for e in rej)
    assert any(e["nominal"]["metric"] < robust.cost for e in rej)
    # tuned on seed + 1000, never on the reported seed
    assert robust.policy["tuning_seed"] == 1000 != robust.policy["reported_seed"]
    m = robust.metrics()
    assert m["robust_ok"] is True and m["roughness"] == pytest.approx(robust.roughness)
    d = robust.to_dict()
    assert d["robust_ok"] and d["policy"]["uncertainty_set"]["variants"][1]["name"] == "bulk_modulus_x0.6"


def test_no_robust_candidate_is_reported_not_raised():
    res = tp.tune(evaluate, {"Kp": (300.0, 600.0)}, uncertainty=SET_BETA, budget=6, seed=0,
                  error_bound=BOUND_MM, extend_edges=False)
    assert not res.robust_ok and res.cost == math.inf and "NO candidate met the policy" in res.procedure


def test_end_to_end_pid_parallel_map_matches_serial():
    """Kp and Ki of a PID on the hydraulic set's soft-oil and loop-gain plants (their loops
    are compiled by the tests above: this one only simulates); the batch map sees
    independent, picklable jobs and gives the serial result."""
    calls = []

    def recording_map(f, jobs):
        jobs = list(jobs)
        calls.append(len(jobs))
        pickle.dumps(jobs)  # what a Dask / process pool would ship
        return list(map(f, jobs))

    kw = dict(initial={"Kp": 20.0, "Ki": 10.0}, uncertainty=SET_END, budget=20, seed=0,
              error_bound=BOUND_MM, method="de", popsize=4, extend_edges=False)
    space = {"Kp": (5.0, 200.0), "Ki": (1.0, 500.0)}
    a = tp.tune(partial(evaluate, Kd=0.0), space, map_fn=recording_map, **kw)
    b = tp.tune(partial(evaluate, Kd=0.0), space, **kw)
    assert a.gains == b.gains and a.cost == b.cost and a.robust_ok and b.robust_ok
    assert max(calls) > 1  # a whole generation (or its variant runs) in one map
    assert set(a.variants) == {"nominal", "bulk_modulus_x0.6", "loop_gain_x2"}
    assert all(r["error"] <= BOUND_MM and not r["diverged"] for r in a.variants.values())


# -- the search range ----------------------------------------------------------------------------


def _bowl(gains, variant, seed):
    """No simulation: a smooth cost with its optimum at Kp = 300, Ki = 5."""
    c = math.log(gains["Kp"] / 300.0) ** 2 + math.log(gains["Ki"] / 5.0) ** 2
    return {"metric": 1.0 + c, "error": 0.0, "diverged": False, "roughness": 0.0}


@pytest.mark.parametrize("method", ["qmc-nm", "nelder-mead", "de"])
def test_optimum_on_an_edge_extends_the_range(method):
    space = {"Kp": (1.0, 100.0), "Ki": (1.0, 50.0)}
    stuck = tp.tune(_bowl, space, uncertainty=NOMINAL_ONLY, budget=40, seed=0, error_bound=1.0,
                    method=method, extend_edges=False)
    assert stuck.gains["Kp"] == pytest.approx(100.0, rel=0.05) and not stuck.extensions
    res = tp.tune(_bowl, space, uncertainty=NOMINAL_ONLY, budget=40, seed=0, error_bound=1.0, method=method)
    assert abs(math.log(res.gains["Kp"] / 300.0)) < 0.25 and abs(math.log(res.gains["Ki"] / 5.0)) < 0.25
    assert res.extensions and all(x["gain"] == "Kp" and x["side"] == "hi" for x in res.extensions)
    assert res.extensions[0]["new"] == [1.0, 400.0]
    assert res.policy["final_ranges"]["Kp"]["hi"] >= 400.0 and res.cost < stuck.cost
    # a hard limit is never crossed
    hard = tp.tune(_bowl, {"Kp": tp.GainRange(1.0, 100.0, hard_hi=150.0), "Ki": (1.0, 50.0)},
                   uncertainty=NOMINAL_ONLY, budget=40, seed=0, error_bound=1.0, method=method)
    assert 100.0 < hard.gains["Kp"] <= 150.0
    assert [x["new"] for x in hard.extensions] == [[1.0, 150.0]]


def test_bad_arguments_are_config_errors():
    with pytest.raises(ConfigError, match="method"):
        tp.tune(_bowl, {"Kp": (1, 2), "Ki": (1, 2)}, error_bound=1.0, method="bfgs")
    with pytest.raises(ConfigError, match="log range needs lo > 0"):
        tp.tune(_bowl, {"Kp": (0.0, 2.0)}, error_bound=1.0)
    with pytest.raises(ConfigError, match="initial gains"):
        tp.tune(_bowl, {"Kp": (1, 2), "Ki": (1, 2)}, initial={"Kp": 1.5}, error_bound=1.0)
    with pytest.raises(ConfigError, match="error_bound"):
        tp.tune(_bowl, {"Kp": (1, 2), "Ki": (1, 2)}, error_bound=0.0)
    with pytest.raises(ConfigError, match="must return"):
        tp.tune(lambda g, v, s: {"metric": 1.0}, {"Kp": (1, 2)}, error_bound=1.0, uncertainty=NOMINAL_ONLY)
