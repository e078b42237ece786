r"""The simulated rig as an FMI 2.0 / 3.0 co-simulation FMU ("plant FMU").

:func:`build_plant_fmu` builds the :class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant`
of a rig (default ``zju6dof``; mismatch on with ``mismatch_seed = 0`` as in the seed-001
experiments) and generates C from *its* CasADi functions — the period map
``(x, u, w) -> x_next`` (fixed-step RK4 at the plant rate, quaternion renormalised:
:func:`~optctl.sim.hydraulic_platform.build_plant_functions`, the very function the
simulator compiles) and the output map ``x -> truth``. The sensor model around it is
the simulator's (:meth:`HydraulicPlatformPlant.measure`): per channel
``y_k = a s_{k-1} + (1 - a) Q(raw(x_k) + sd eps_k)`` with ``Q`` the quantiser
(``floor(v / q + 1/2) q``), ``a`` the low-pass pole, ``s_{-1} = raw(x_0)``.

Variables (value references from 1)

====================  ==========  ==========  =====================================================
name                  causality   variability meaning
====================  ==========  ==========  =====================================================
``u.u<i>``            input       continuous  valve command of leg i (held over the step, [-1, 1])
``w.<Fx_N ...>``      input       continuous  external wrench on the platform (base frame) N, N.m
``eps.<y name>``      input       continuous  standard-normal noise sample of each sensor channel,
                                              used with ``noise_mode = 2``
``y.<y name>``        output      discrete    sensor signals (lengths, pressures, ...)
``truth.<...>``       output      discrete    true signals: q, qd, qdd, P1, P2, Fp, Fleg, xv (per
                                              leg), pose X, twist, acceleration (6 each)
``noise_mode``        parameter   fixed       0 off (no noise, no quantisation), 1 internal seeded
                                              generator, 2 from the ``eps.*`` inputs (Integer)
``noise_seed``        parameter   fixed       seed of the internal generator (Integer)
``x.<...>``           local       discrete    plant state (13 + 4 n; + 2 + 2 n with imperfections)
====================  ==========  ==========  =====================================================

Timing: ``y`` at ``t_0`` is the first sample (computed at initialisation; with
``noise_mode = 2`` from the ``eps`` inputs set before ``exitInitializationMode``);
``doStep(t_k, k dt)`` advances with ``u, w`` held and leaves the sample at the end of
the step, whose noise is the ``eps`` set before that ``doStep``. A step that leaves a
non-finite state returns ``fmi2Error`` (``fmi3Error``) and keeps the last finite state
and outputs.

The internal generator (``noise_mode = 1``) is xoshiro256** seeded by splitmix64 with
Marsaglia's polar method: statistically the simulator's Gaussian noise, not numpy's
sequence (feed numpy's draws through ``eps`` to reproduce a run exactly).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.fmi import _build as B
from optctl.fmi._layers import FMI2_LAYER, FMI3_LAYER

__all__ = ["build_plant_fmu", "plant_for", "plant_variables", "WRENCH_NAMES"]

WRENCH_NAMES = ("Fx_N", "Fy_N", "Fz_N", "Mx_Nm", "My_Nm", "Mz_Nm")


def plant_for(rig=None, *, mismatch: bool = True, mismatch_seed: int = 0, load_cells: bool = False,
              accelerometers: bool = False, imperfections=None):
    """The simulated plant the FMU is built from (the seed-001 plant of ``rig``;
    ``imperfections`` as for :class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant`:
    ``None`` = the rig's ``[imperfections]`` section)."""
    from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

    kw = dict(mismatch=mismatch, mismatch_seed=mismatch_seed, load_cells=load_cells, noise=True,
              accelerometers=accelerometers, compiled=False)
    if imperfections is not None:
        kw["imperfections"] = imperfections
    if rig is None:
        return HydraulicPlatformPlant("zju6dof", dt_s=0.002, **kw)
    from optctl.rig import Rig

    return Rig.coerce(rig).plant(**kw)


def _truth_names(n: int, no: int | None = None) -> list[str]:
    per = (("q", "m"), ("qd", "m_s"), ("qdd", "m_s2"), ("P1", "Pa"), ("P2", "Pa"), ("Fp", "N"), ("Fleg", "N"),
           ("xv", ""))
    names = [f"{k}{i + 1}" + (f"_{u}" if u else "") for k, u in per for i in range(n)]
    names += ["x_m", "y_m", "z_m", "phi_rad", "theta_rad", "psi_rad"]
    names += ["vx_m_s", "vy_m_s", "vz_m_s", "wx_rad_s", "wy_rad_s", "wz_rad_s"]
    names += ["ax_m_s2", "ay_m_s2", "az_m_s2", "alpha_x_rad_s2", "alpha_y_rad_s2", "alpha_z_rad_s2"]
    if no is not None and no > len(names):  # with imperfections: the supply pressure
        extra = ["p_supply_Pa"] if no == len(names) + 1 else [f"o[{i}]" for i in range(len(names), no)]
        names += extra
    return names


def _state_names(n: int, nx: int | None = None) -> list[str]:
    names = _ideal_state_names(n)
    if nx is not None and nx == len(names) + 2 + 2 * n:  # imperfections (PlantImperfections.extra_states)
        names += (["p_s_Pa", "t_s"] + [f"u_delayed{i + 1}" for i in range(n)]
                  + [f"u_play{i + 1}" for i in range(n)])
    elif nx is not None and nx != len(names):
        names = [f"x[{i}]" for i in range(nx)]
    return names


def _ideal_state_names(n: int) -> list[str]:
    return (["rc_x_m", "rc_y_m", "rc_z_m", "quat_w", "quat_x", "quat_y", "quat_z", "vc_x_m_s", "vc_y_m_s",
             "vc_z_m_s", "omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s"]
            + [f"P1_{i + 1}_Pa" for i in range(n)] + [f"P2_{i + 1}_Pa" for i in range(n)]
            + [f"xv{i + 1}" for i in range(n)] + [f"vv{i + 1}_per_s" for i in range(n)])


def plant_variables(plant) -> list[B.Var]:
    """The plant FMU's variables in value-reference order (see the module docstring)."""
    n, ny = plant.n, plant.ny
    yn = plant.y_names()
    vr = 1
    out: list[B.Var] = []

    def add(name, kind, caus, var, initial=None, start=None, desc=""):
        nonlocal vr
        out.append(B.Var(name, vr, kind, caus, var, initial, start, B.unit_of(name.split(".", 1)[-1]), desc))
        vr += 1

    for i in range(n):
        add(f"u.u{i + 1}", "real", "input", "continuous", None, 0.0, f"valve command of leg {i + 1} (normalised)")
    for nm in WRENCH_NAMES:
        add(f"w.{nm}", "real", "input", "continuous", None, 0.0, "external wrench on the platform, base frame")
    for nm in yn:
        add(f"eps.{nm}", "real", "input", "continuous", None, 0.0, "standard-normal noise sample (noise_mode 2)")
    for nm in yn:
        add(f"y.{nm}", "real", "output", "discrete", "calculated", None, "sensor signal")
    for nm in _truth_names(n, int(plant._out_f.size1_out(0))):
        add(f"truth.{nm}", "real", "output", "discrete", "calculated", None, "true plant signal")
    add("noise_mode", "int", "parameter", "fixed", "exact", 1,
        "0 no noise and no quantisation, 1 internal seeded generator, 2 noise from the eps inputs")
    add("noise_seed", "int", "parameter", "fixed", "exact", 0, "seed of the internal noise generator")
    for nm in _state_names(n, int(plant._step_f.size1_in(0))):
        add(f"x.{nm}", "real", "local", "discrete", "calculated", None, "plant state")
    assert ny == len(yn)
    return out


_MODEL_C = r"""/* fmu_@P@.c -- FMI @FMI@ co-simulation FMU of the simulated rig "@RIG@" (optctl fmu plant,
 * see optctl.fmi.plant): the CasADi-generated period map and output map of the
 * simulator (@P@_plant.c) with the simulator's sensor model. Do not edit: regenerate. */
#include <stdio.h>
#include <string.h>
#include <math.h>
#include <stdint.h>
#include "@P@_plant.h"

#define MODEL_DT_S @DT@
#define MODEL_TOKEN "@TOKEN@"
#define NL_ @N@
#define NXP_ @NXP@
#define NY_ @NY@
#define NO_ @NO@
#define NW_ 6
#define SZ_ARG_ @SZ_ARG@
#define SZ_RES_ @SZ_RES@
#define SZ_IW_ @SZ_IW@
#define SZ_W_ @SZ_W@

enum {
    VR_U = 1,
    VR_W = VR_U + NL_,
    VR_EPS = VR_W + NW_,
    VR_Y = VR_EPS + NY_,
    VR_T = VR_Y + NY_,
    VR_MODE = VR_T + NO_,
    VR_SEED = VR_MODE + 1,
    VR_X = VR_SEED + 1,
    VR_END = VR_X + NXP_
};

static const double X0_[NXP_] = {@X0@};
static const int ROWS_[NY_] = {@ROWS@};
static const double SD_[NY_] = {@SD@};
static const double INVQ_[NY_] = {@INVQ@};
static const double QSAFE_[NY_] = {@QSAFE@};
static const double NOQ_[NY_] = {@NOQ@};
static const double ALPHA_ = @ALPHA@;
static const int CAL_ = @CAL@;  /* sensor calibration errors (imperfections): raw = gain o + offset */
static const double GAIN_[NY_] = {@GAIN@};
static const double OFF_[NY_] = {@OFF@};

typedef struct model {
    double x[NXP_], xn[NXP_], o[NO_], y[NY_];
    double u[NL_], w[NW_], eps[NY_], u_last[NL_], w_last[NW_];
    int mode, seed;
    uint64_t rng[4];
    int have_spare;
    double spare;
    const double *arg[SZ_ARG_ > 0 ? SZ_ARG_ : 1];
    double *res[SZ_RES_ > 0 ? SZ_RES_ : 1];
    long long iw[SZ_IW_ > 0 ? SZ_IW_ : 1];
    double wk[SZ_W_ > 0 ? SZ_W_ : 1];
} model;

#define IN_(vr, base, n) ((vr) >= (unsigned)(base) && (vr) < (unsigned)(base) + (unsigned)(n))

/* xoshiro256** (Blackman & Vigna), seeded by splitmix64 */
static uint64_t rotl_(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
static uint64_t next_(model *m) {
    uint64_t *s = m->rng;
    uint64_t r = rotl_(s[1] * 5u, 7) * 9u, t = s[1] << 17;
    s[2] ^= s[0]; s[3] ^= s[1]; s[1] ^= s[2]; s[0] ^= s[3]; s[2] ^= t; s[3] = rotl_(s[3], 45);
    return r;
}
static void seed_(model *m, uint64_t seed) {
    int i;
    for (i = 0; i < 4; i++) {
        uint64_t z = (seed += 0x9E3779B97F4A7C15ull);
        z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
        z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
        m->rng[i] = z ^ (z >> 31);
    }
    m->have_spare = 0;
}
static double uniform_(model *m) { return ((double)(next_(m) >> 11) + 0.5) * (1.0 / 9007199254740992.0); }
static double normal_(model *m) {  /* Marsaglia polar */
    double a, b, s;
    if (m->have_spare) { m->have_spare = 0; return m->spare; }
    do { a = 2.0 * uniform_(m) - 1.0; b = 2.0 * uniform_(m) - 1.0; s = a * a + b * b; } while (s >= 1.0 || s == 0.0);
    s = sqrt(-2.0 * log(s) / s);
    m->spare = b * s; m->have_spare = 1;
    return a * s;
}

static int outputs_(model *m, const double *x) {
    int i;
    m->arg[0] = x; m->arg[1] = m->u_last; m->arg[2] = m->w_last;
    m->res[0] = m->o;
    if (@P@_out(m->arg, m->res, m->iw, m->wk, 0) != 0) return -1;
    for (i = 0; i < NO_; i++) if (!isfinite(m->o[i])) return -1;
    return 0;
}

/* the simulator's measure(): y = a s + (1 - a) Q(raw + sd eps) */
static void measure_(model *m, const double *s_prev) {
    int i;
    double yn[NY_];
    for (i = 0; i < NY_; i++) {
        double v = CAL_ ? GAIN_[i] * m->o[ROWS_[i]] + OFF_[i] : m->o[ROWS_[i]];
        if (m->mode != 0) {
            double e = m->mode == 1 ? normal_(m) : m->eps[i];
            v = v + SD_[i] * e;
            v = floor(v * INVQ_[i] + 0.5) * QSAFE_[i] + v * NOQ_[i];
        }
        yn[i] = ALPHA_ * s_prev[i] + (1 - ALPHA_) * v;
    }
    memcpy(m->y, yn, sizeof(yn));
}

static int model_instantiate(model *m) {
    memset(m, 0, sizeof(*m));
    memcpy(m->x, X0_, sizeof(m->x));
    m->mode = 1;
    m->seed = 0;
    return 0;
}

static int model_reset(model *m) { return model_instantiate(m); }

static int model_exit_init(model *m, char *msg) {
    double s0[NY_];
    int i;
    memcpy(m->x, X0_, sizeof(m->x));
    memset(m->u_last, 0, sizeof(m->u_last));
    memset(m->w_last, 0, sizeof(m->w_last));
    if (m->mode < 0 || m->mode > 2) { snprintf(msg, 256, "noise_mode must be 0, 1 or 2 (got %d)", m->mode); return -1; }
    seed_(m, (uint64_t)(int64_t)m->seed);
    if (outputs_(m, m->x) != 0) { snprintf(msg, 256, "non-finite plant outputs at the initial state"); return -1; }
    for (i = 0; i < NY_; i++) s0[i] = CAL_ ? GAIN_[i] * m->o[ROWS_[i]] + OFF_[i] : m->o[ROWS_[i]];
    measure_(m, s0);
    return 0;
}

static int model_get_real(const model *m, unsigned vr, double *v) {
    if (IN_(vr, VR_U, NL_)) { *v = m->u[vr - VR_U]; return 0; }
    if (IN_(vr, VR_W, NW_)) { *v = m->w[vr - VR_W]; return 0; }
    if (IN_(vr, VR_EPS, NY_)) { *v = m->eps[vr - VR_EPS]; return 0; }
    if (IN_(vr, VR_Y, NY_)) { *v = m->y[vr - VR_Y]; return 0; }
    if (IN_(vr, VR_T, NO_)) { *v = m->o[vr - VR_T]; return 0; }
    if (IN_(vr, VR_X, NXP_)) { *v = m->x[vr - VR_X]; return 0; }
    return -1;
}

static int model_set_real(model *m, unsigned vr, double v, int phase, char *msg) {
    (void)phase;
    if (IN_(vr, VR_U, NL_)) { m->u[vr - VR_U] = v; return 0; }
    if (IN_(vr, VR_W, NW_)) { m->w[vr - VR_W] = v; return 0; }
    if (IN_(vr, VR_EPS, NY_)) { m->eps[vr - VR_EPS] = v; return 0; }
    snprintf(msg, 256, "value reference %u is not settable (output or state)", vr);
    return -1;
}

static int model_get_int(const model *m, unsigned vr, int *v) {
    if (vr == (unsigned)VR_MODE) { *v = m->mode; return 0; }
    if (vr == (unsigned)VR_SEED) { *v = m->seed; return 0; }
    return -1;
}

static int model_set_int(model *m, unsigned vr, int v, int phase, char *msg) {
    if (vr != (unsigned)VR_MODE && vr != (unsigned)VR_SEED) {
        snprintf(msg, 256, "value reference %u is not an Integer parameter", vr);
        return -1;
    }
    if (phase == 2) { snprintf(msg, 256, "noise_mode and noise_seed are fixed: set them before initialisation"); return -1; }
    if (vr == (unsigned)VR_MODE) {
        if (v < 0 || v > 2) { snprintf(msg, 256, "noise_mode must be 0, 1 or 2 (got %d)", v); return -1; }
        m->mode = v;
    } else {
        m->seed = v;
    }
    return 0;
}

static int model_do_step(model *m, char *msg) {
    int i;
    double s_prev[NY_];
    for (i = 0; i < NL_; i++) if (!isfinite(m->u[i])) { snprintf(msg, 256, "non-finite valve command u%d", i + 1); return -1; }
    for (i = 0; i < NW_; i++) if (!isfinite(m->w[i])) { snprintf(msg, 256, "non-finite wrench input"); return -1; }
    if (m->mode == 2) for (i = 0; i < NY_; i++) if (!isfinite(m->eps[i])) { snprintf(msg, 256, "non-finite eps input"); return -1; }
    m->arg[0] = m->x; m->arg[1] = m->u; m->arg[2] = m->w;
    m->res[0] = m->xn;
    if (@P@_step(m->arg, m->res, m->iw, m->wk, 0) != 0) { snprintf(msg, 256, "plant period map failed"); return -1; }
    for (i = 0; i < NXP_; i++) if (!isfinite(m->xn[i])) { snprintf(msg, 256, "the plant state became non-finite; state and outputs kept"); return -1; }
    memcpy(s_prev, m->y, sizeof(s_prev));
    memcpy(m->u_last, m->u, sizeof(m->u_last));
    memcpy(m->w_last, m->w, sizeof(m->w_last));
    if (outputs_(m, m->xn) != 0) { snprintf(msg, 256, "non-finite plant outputs; state kept"); return -1; }
    memcpy(m->x, m->xn, sizeof(m->x));
    measure_(m, s_prev);
    return 0;
}
"""


def _arr(v) -> str:
    return ", ".join(B.c_double(a) for a in np.asarray(v, dtype=float).reshape(-1))


def build_plant_fmu(out: str | os.PathLike, *, rig=None, fmi: int = 2, mismatch: bool = True,
                    mismatch_seed: int = 0, load_cells: bool = False, accelerometers: bool = False,
                    imperfections=None) -> Path:
    """Build the plant FMU of ``rig`` (default ``zju6dof``) into ``out`` (``.fmu``).

    Parameters
    ----------
    out : path
        The ``.fmu`` file, written atomically.
    rig : Rig, str or path, optional
        A rig (object, built-in name or ``.toml`` file).
    fmi : {2, 3}
        FMI version.
    mismatch, mismatch_seed, load_cells, accelerometers, imperfections
        As for :class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant` (the
        defaults are the seed-001 plant; ``imperfections=None`` takes the rig's
        ``[imperfections]`` section: command delay, DAC, valve hysteresis, supply
        dynamics and the other physics are inside the CasADi period map, the sensor
        calibration errors in the FMU's sensor model).

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    if fmi not in B.FMI_VERSIONS:
        raise ConfigError(f"--fmi must be 2 or 3, got {fmi!r}")
    if Path(out).suffix.lower() != ".fmu":
        raise ConfigError(f"--out {out}: an FMU file name ends in .fmu")
    B.fmi_headers_dir()
    plant = plant_for(rig, mismatch=mismatch, mismatch_seed=mismatch_seed, load_cells=load_cells,
                      accelerometers=accelerometers, imperfections=imperfections)
    n = plant.n
    P = "optctl_plant"
    step_f, out_f = plant._step_f, plant._out_f
    si, oi = step_f.mx_in(), out_f.mx_in()
    fs = [ca.Function(f"{P}_step", si, step_f.call(si), ["x", "u", "w"], ["x_next"]),
          ca.Function(f"{P}_out", oi, out_f.call(oi), ["x", "u", "w"], ["y"])]
    with tempfile.TemporaryDirectory(prefix="optctl-fmu-plant-") as tmp:
        cg = ca.CodeGenerator(f"{P}_plant", {"with_header": True, "prefix": f"{P}_cs_", "casadi_int": "long long"})
        for f in fs:
            cg.add(f)
        cg.generate(tmp + os.sep)
        from optctl.codegen.csource import strip_unused_stdio

        core_c = strip_unused_stdio((Path(tmp) / f"{P}_plant.c").read_text())
        core_h = (Path(tmp) / f"{P}_plant.h").read_text()
    x0 = plant.initial_state(np.random.default_rng(0))
    no = int(out_f.size1_out(0))
    vars_ = plant_variables(plant)
    rig_name = getattr(plant.design.params, "source", "zju6dof")
    desc = (f"optctl simulated rig {Path(str(rig_name)).stem}: {n}-leg hydraulic platform, valve-controlled "
            f"cylinders, sensors; RK4 {plant.n_sub} x {plant.dt_s / plant.n_sub:g} s per {plant.dt_s:g} s step; "
            f"mismatch={'on' if mismatch else 'off'} (seed {mismatch_seed})")
    wrapper = f"fmu_{P}.c"
    sources = [f"{P}_plant.c", wrapper]
    xml, token = B.model_description(fmi, P, f"optctl_plant_{Path(str(rig_name)).stem}", desc, vars_,
                                     plant.dt_s, sources, 1.0)
    sz = [max(int(getattr(f, m)()) for f in fs) for m in ("sz_arg", "sz_res", "sz_iw", "sz_w")]
    no_q = plant._no_quant
    vals = {
        "P": P, "FMI": "2.0" if fmi == 2 else "3.0", "RIG": Path(str(rig_name)).stem, "DT": B.c_double(plant.dt_s),
        "TOKEN": token, "N": str(n), "NXP": str(x0.size), "NY": str(plant.ny), "NO": str(no),
        "SZ_ARG": str(sz[0]), "SZ_RES": str(sz[1]), "SZ_IW": str(sz[2]), "SZ_W": str(sz[3]),
        "X0": _arr(x0), "ROWS": ", ".join(str(r) for r in plant._y_rows()), "SD": _arr(plant.noise_sd),
        "INVQ": _arr(plant._inv_quant), "QSAFE": _arr(plant._quant_safe), "NOQ": _arr(no_q),
        "ALPHA": B.c_double(plant.alpha),
        "CAL": "1" if getattr(plant, "_calibrated", False) else "0",
        "GAIN": _arr(getattr(plant, "_s_gain", np.ones(plant.ny))),
        "OFF": _arr(getattr(plant, "_s_off", np.zeros(plant.ny))),
    }
    model_c = _MODEL_C
    for k, v in vals.items():
        model_c = model_c.replace(f"@{k}@", v)
    files = {f"{P}_plant.c": core_c.encode(), f"{P}_plant.h": core_h.encode(),
             wrapper: (model_c + (FMI2_LAYER if fmi == 2 else FMI3_LAYER)).encode()}
    units = [B.Unit(f"{P}_plant.c", ("-Wno-unused-parameter", "-ffp-contract=off")),
             B.Unit(wrapper, ("-ffp-contract=off",))]
    binary = B.build_binary(P, files, units, ["."], fmi)
    extra = {}
    if fmi == 3:
        extra["sources/buildDescription.xml"] = B.build_description_xml(P, sources, ["."]).encode()
    return B.write_fmu(out, P, xml, files, binary, extra, fmi)
