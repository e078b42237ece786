r"""The FMI 2.0 / 3.0 co-simulation API layers (C), shared by every optctl FMU.

An FMU's C source is one file: a *model part* written by
:mod:`optctl.fmi.controller` or :mod:`optctl.fmi.plant`, followed by one of the
layers below. The model part defines ``struct model`` and these functions (every
one ``static``), which the layer calls:

==============================================  ============================================
``model_instantiate(model *m)``                 start values (parameters, inputs); 0 ok
``model_exit_init(model *m, char *msg)``        apply parameters, initial state; 0 / < 0
``model_reset(model *m)``                       back to the state after instantiation
``model_get_real(m, vr, &v)`` / ``set_real``    by value reference; < 0 unknown or refused
``model_get_int(m, vr, &v)`` / ``set_int``      the same for Integer/Int32 variables
``model_do_step(model *m, char *msg)``          one fixed period: 0 ok, 1 degraded, < 0 error
==============================================  ============================================

and the macros ``MODEL_DT_S`` (the fixed communication step) and ``MODEL_TOKEN`` (GUID /
instantiation token). What may be set when is the model's ``set_*`` decision (its
``phase`` argument: 0 instantiated, 1 initialisation mode, 2 stepping).

A ``doStep`` of ``h`` seconds must be a whole number ``k >= 1`` of periods (within
``1e-6`` of a period; the FMU declares ``canHandleVariableCommunicationStepSize =
false``) and runs ``k`` periods with the inputs held. Status mapping: a model step
returning ``< 0`` (the package's error statuses) stops the step with ``fmi2Error`` /
``fmi3Error`` (the outputs stay the package's hold values, never NaN), ``1`` (degraded
but valid) gives ``fmi2Warning`` / ``fmi3Warning``. The FMU instance itself is the only
allocation (FMI 2: the master's ``allocateMemory``; FMI 3: ``calloc``); the generated
controller package inside keeps its no-heap rule.
"""

from __future__ import annotations

__all__ = ["FMI2_LAYER", "FMI3_LAYER"]

FMI2_LAYER = r"""
/* ---------------------------------------------------------------------------------
 * FMI 2.0 co-simulation layer (optctl.fmi._layers.FMI2_LAYER)
 * --------------------------------------------------------------------------------- */
#include <stdio.h>
#include <string.h>
#include <math.h>
#include "fmi2Functions.h"

typedef struct {
    model m;
    fmi2CallbackFunctions cb;
    char name[128];
    int logging;
    int phase;              /* 0 instantiated, 1 initialisation mode, 2 stepping, 3 terminated, 4 error */
    long long n_periods;    /* periods run since initialisation */
    double t0;              /* start time */
} fmu2;

static void fmu_log2(fmu2 *c, fmi2Status s, const char *cat, const char *msg) {
    if (c->cb.logger != NULL && (c->logging || s >= fmi2Error)) {
        c->cb.logger(c->cb.componentEnvironment, c->name, s, cat, "%s", msg);
    }
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)n; (void)cats;
    if (c == NULL) return fmi2Error;
    ((fmu2 *)c)->logging = on ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean loggingOn) {
    fmu2 *c;
    (void)location; (void)visible;
    if (cb == NULL || cb->allocateMemory == NULL || cb->freeMemory == NULL) return NULL;
    if (type != fmi2CoSimulation) {
        if (cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "error",
                                   "this FMU supports co-simulation only");
        return NULL;
    }
    if (guid == NULL || strcmp(guid, MODEL_TOKEN) != 0) {
        if (cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "error",
                                   "GUID %s does not match this binary (%s)", guid ? guid : "(null)", MODEL_TOKEN);
        return NULL;
    }
    c = (fmu2 *)cb->allocateMemory(1, sizeof(fmu2));
    if (c == NULL) return NULL;
    memset(c, 0, sizeof(*c));
    c->cb = *cb;
    c->logging = loggingOn ? 1 : 0;
    strncpy(c->name, name ? name : "optctl", sizeof(c->name) - 1);
    if (model_instantiate(&c->m) != 0) {
        fmu_log2(c, fmi2Error, "error", "model instantiation failed");
        cb->freeMemory(c);
        return NULL;
    }
    return c;
}

void fmi2FreeInstance(fmi2Component c) {
    if (c != NULL) {
        fmu2 *f = (fmu2 *)c;
        fmi2CallbackFreeMemory fr = f->cb.freeMemory;
        fr(f);
    }
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    if (c == NULL) return fmi2Error;
    ((fmu2 *)c)->t0 = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    if (c == NULL) return fmi2Error;
    ((fmu2 *)c)->phase = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    fmu2 *f = (fmu2 *)c;
    char msg[256] = "";
    if (c == NULL) return fmi2Error;
    if (model_exit_init(&f->m, msg) < 0) {
        fmu_log2(f, fmi2Error, "error", msg[0] ? msg : "initialisation failed");
        f->phase = 4;
        return fmi2Error;
    }
    f->phase = 2;
    f->n_periods = 0;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    if (c == NULL) return fmi2Error;
    ((fmu2 *)c)->phase = 3;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    fmu2 *f = (fmu2 *)c;
    if (c == NULL) return fmi2Error;
    if (model_reset(&f->m) != 0) return fmi2Error;
    f->phase = 0;
    f->n_periods = 0;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    size_t i;
    if (c == NULL || (n > 0 && (vr == NULL || v == NULL))) return fmi2Error;
    for (i = 0; i < n; i++) {
        if (model_get_real(&((fmu2 *)c)->m, (unsigned)vr[i], &v[i]) < 0) {
            fmu_log2((fmu2 *)c, fmi2Error, "error", "fmi2GetReal: unknown value reference");
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    size_t i;
    if (c == NULL || (n > 0 && (vr == NULL || v == NULL))) return fmi2Error;
    for (i = 0; i < n; i++) {
        int x = 0;
        if (model_get_int(&((fmu2 *)c)->m, (unsigned)vr[i], &x) < 0) {
            fmu_log2((fmu2 *)c, fmi2Error, "error", "fmi2GetInteger: unknown value reference");
            return fmi2Error;
        }
        v[i] = x;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)vr; (void)v;
    return (c != NULL && n == 0) ? fmi2OK : fmi2Error;  /* no Boolean variables */
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)vr; (void)v;
    return (c != NULL && n == 0) ? fmi2OK : fmi2Error;  /* no String variables */
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    fmu2 *f = (fmu2 *)c;
    size_t i;
    char msg[256] = "";
    if (c == NULL || (n > 0 && (vr == NULL || v == NULL))) return fmi2Error;
    for (i = 0; i < n; i++) {
        if (model_set_real(&f->m, (unsigned)vr[i], v[i], f->phase >= 2 ? 2 : f->phase, msg) < 0) {
            fmu_log2(f, fmi2Error, "error", msg[0] ? msg : "fmi2SetReal refused");
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    fmu2 *f = (fmu2 *)c;
    size_t i;
    char msg[256] = "";
    if (c == NULL || (n > 0 && (vr == NULL || v == NULL))) return fmi2Error;
    for (i = 0; i < n; i++) {
        if (model_set_int(&f->m, (unsigned)vr[i], (int)v[i], f->phase >= 2 ? 2 : f->phase, msg) < 0) {
            fmu_log2(f, fmi2Error, "error", msg[0] ? msg : "fmi2SetInteger refused");
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)vr; (void)v;
    return (c != NULL && n == 0) ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)vr; (void)v;
    return (c != NULL && n == 0) ? fmi2OK : fmi2Error;
}

/* FMU state, directional derivatives, model exchange: not provided (capability flags
 * false in modelDescription.xml); each call reports that and returns fmi2Error. */
static fmi2Status unsupported2(fmi2Component c, const char *what) {
    if (c != NULL) fmu_log2((fmu2 *)c, fmi2Error, "error", what);
    return fmi2Error;
}
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return unsupported2(c, "fmi2GetFMUstate: not supported"); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; return unsupported2(c, "fmi2SetFMUstate: not supported"); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return unsupported2(c, "fmi2FreeFMUstate: not supported"); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)s; (void)n; return unsupported2(c, "FMU state serialisation: not supported"); }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { (void)s; (void)b; (void)n; return unsupported2(c, "FMU state serialisation: not supported"); }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { (void)s; (void)b; (void)n; return unsupported2(c, "FMU state serialisation: not supported"); }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return unsupported2(c, "fmi2GetDirectionalDerivative: not supported");
}
fmi2Status fmi2EnterEventMode(fmi2Component c) { return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) { (void)e; return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean a, fmi2Boolean *b, fmi2Boolean *d) { (void)a; (void)b; (void)d; return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { (void)t; return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) { (void)x; (void)n; return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real d[], size_t n) { (void)d; (void)n; return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real e[], size_t n) { (void)e; (void)n; return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { (void)x; (void)n; return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { (void)x; (void)n; return unsupported2(c, "model exchange: not supported"); }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v;
    return unsupported2(c, "fmi2SetRealInputDerivatives: not supported (inputs are sampled)");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v;
    return unsupported2(c, "fmi2GetRealOutputDerivatives: not supported (outputs are sampled)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    fmu2 *f = (fmu2 *)c;
    double kd;
    long long k, j;
    fmi2Status out = fmi2OK;
    char msg[256];
    (void)noSetPrior;
    if (c == NULL) return fmi2Error;
    if (f->phase != 2) {
        fmu_log2(f, fmi2Error, "error", "fmi2DoStep outside the stepping phase (initialise first, or the FMU is in error)");
        return fmi2Error;
    }
    kd = h / MODEL_DT_S;
    k = (long long)floor(kd + 0.5);
    if (k < 1 || fabs(kd - (double)k) > 1e-6) {
        snprintf(msg, sizeof msg, "fmi2DoStep: communication step %.17g s is not a whole number of control periods "
                 "(%.17g s); this FMU has a fixed step", h, MODEL_DT_S);
        fmu_log2(f, fmi2Error, "error", msg);
        return fmi2Error;
    }
    (void)t;
    for (j = 0; j < k; j++) {
        int rc;
        msg[0] = '\0';
        rc = model_do_step(&f->m, msg);
        f->n_periods++;
        if (rc < 0) {
            fmu_log2(f, fmi2Error, "error", msg[0] ? msg : "step failed");
            return fmi2Error;
        }
        if (rc > 0) {
            out = fmi2Warning;
            if (msg[0]) fmu_log2(f, fmi2Warning, "warning", msg);
        }
    }
    return out;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported2(c, "fmi2CancelStep: steps are synchronous"); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { (void)s; (void)v; return unsupported2(c, "fmi2GetStatus: steps are synchronous"); }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    fmu2 *f = (fmu2 *)c;
    if (c == NULL || v == NULL || s != fmi2LastSuccessfulTime) return fmi2Error;
    *v = f->t0 + (double)f->n_periods * MODEL_DT_S;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { (void)s; (void)v; return unsupported2(c, "fmi2GetIntegerStatus: not supported"); }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    if (c == NULL || v == NULL || s != fmi2Terminated) return fmi2Error;
    *v = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { (void)s; (void)v; return unsupported2(c, "fmi2GetStringStatus: not supported"); }
"""

FMI3_LAYER = r"""
/* ---------------------------------------------------------------------------------
 * FMI 3.0 co-simulation layer (optctl.fmi._layers.FMI3_LAYER)
 * --------------------------------------------------------------------------------- */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include "fmi3Functions.h"

typedef struct {
    model m;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback logger;
    char name[128];
    int logging;
    int phase;              /* 0 instantiated, 1 initialisation mode, 2 stepping, 3 terminated, 4 error */
    long long n_periods;
    double t0;
} fmu3;

static void fmu_log3(fmu3 *c, fmi3Status s, const char *cat, const char *msg) {
    if (c->logger != NULL && (c->logging || s >= fmi3Error)) c->logger(c->env, s, cat, msg);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cats[]) {
    (void)n; (void)cats;
    if (c == NULL) return fmi3Error;
    ((fmu3 *)c)->logging = on ? 1 : 0;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                          fmi3Boolean log, fmi3InstanceEnvironment env, fmi3LogMessageCallback lm) {
    (void)name; (void)token; (void)res; (void)vis; (void)log;
    if (lm) lm(env, fmi3Error, "error", "this FMU supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                               fmi3Boolean log, fmi3InstanceEnvironment env, fmi3LogMessageCallback lm,
                                               fmi3ClockUpdateCallback cu, fmi3LockPreemptionCallback lp,
                                               fmi3UnlockPreemptionCallback up) {
    (void)name; (void)token; (void)res; (void)vis; (void)log; (void)cu; (void)lp; (void)up;
    if (lm) lm(env, fmi3Error, "error", "this FMU supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                         fmi3Boolean loggingOn, fmi3Boolean eventMode, fmi3Boolean earlyReturn,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback lm, fmi3IntermediateUpdateCallback iu) {
    fmu3 *c;
    (void)res; (void)vis; (void)eventMode; (void)earlyReturn; (void)req; (void)nreq; (void)iu;
    if (token == NULL || strcmp(token, MODEL_TOKEN) != 0) {
        if (lm) lm(env, fmi3Error, "error", "instantiation token does not match this binary");
        return NULL;
    }
    c = (fmu3 *)calloc(1, sizeof(fmu3));
    if (c == NULL) return NULL;
    c->env = env;
    c->logger = lm;
    c->logging = loggingOn ? 1 : 0;
    strncpy(c->name, name ? name : "optctl", sizeof(c->name) - 1);
    if (model_instantiate(&c->m) != 0) {
        fmu_log3(c, fmi3Error, "error", "model instantiation failed");
        free(c);
        return NULL;
    }
    return c;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stopDefined, fmi3Float64 stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    if (c == NULL) return fmi3Error;
    ((fmu3 *)c)->t0 = start;
    ((fmu3 *)c)->phase = 1;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    fmu3 *f = (fmu3 *)c;
    char msg[256] = "";
    if (c == NULL) return fmi3Error;
    if (model_exit_init(&f->m, msg) < 0) {
        fmu_log3(f, fmi3Error, "error", msg[0] ? msg : "initialisation failed");
        f->phase = 4;
        return fmi3Error;
    }
    f->phase = 2;
    f->n_periods = 0;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) { (void)c; return fmi3Error; }
fmi3Status fmi3Terminate(fmi3Instance c) {
    if (c == NULL) return fmi3Error;
    ((fmu3 *)c)->phase = 3;
    return fmi3OK;
}
fmi3Status fmi3Reset(fmi3Instance c) {
    fmu3 *f = (fmu3 *)c;
    if (c == NULL) return fmi3Error;
    if (model_reset(&f->m) != 0) return fmi3Error;
    f->phase = 0;
    f->n_periods = 0;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    size_t i;
    if (c == NULL || nv != n || (n > 0 && (vr == NULL || v == NULL))) return fmi3Error;
    for (i = 0; i < n; i++) {
        if (vr[i] == 0) {  /* the independent variable time */
            v[i] = ((fmu3 *)c)->t0 + (double)((fmu3 *)c)->n_periods * MODEL_DT_S;
            continue;
        }
        if (model_get_real(&((fmu3 *)c)->m, (unsigned)vr[i], &v[i]) < 0) {
            fmu_log3((fmu3 *)c, fmi3Error, "error", "fmi3GetFloat64: unknown value reference");
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Int32 v[], size_t nv) {
    size_t i;
    if (c == NULL || nv != n || (n > 0 && (vr == NULL || v == NULL))) return fmi3Error;
    for (i = 0; i < n; i++) {
        int x = 0;
        if (model_get_int(&((fmu3 *)c)->m, (unsigned)vr[i], &x) < 0) {
            fmu_log3((fmu3 *)c, fmi3Error, "error", "fmi3GetInt32: unknown value reference");
            return fmi3Error;
        }
        v[i] = x;
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    fmu3 *f = (fmu3 *)c;
    size_t i;
    char msg[256] = "";
    if (c == NULL || nv != n || (n > 0 && (vr == NULL || v == NULL))) return fmi3Error;
    for (i = 0; i < n; i++) {
        if (model_set_real(&f->m, (unsigned)vr[i], v[i], f->phase >= 2 ? 2 : f->phase, msg) < 0) {
            fmu_log3(f, fmi3Error, "error", msg[0] ? msg : "fmi3SetFloat64 refused");
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 v[], size_t nv) {
    fmu3 *f = (fmu3 *)c;
    size_t i;
    char msg[256] = "";
    if (c == NULL || nv != n || (n > 0 && (vr == NULL || v == NULL))) return fmi3Error;
    for (i = 0; i < n; i++) {
        if (model_set_int(&f->m, (unsigned)vr[i], (int)v[i], f->phase >= 2 ? 2 : f->phase, msg) < 0) {
            fmu_log3(f, fmi3Error, "error", msg[0] ? msg : "fmi3SetInt32 refused");
            return fmi3Error;
        }
    }
    return fmi3OK;
}

/* variable types this FMU does not have: only an empty request succeeds */
#define NOVAR_GET(fn, T) fmi3Status fn(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T v[], size_t nv) \
    { (void)vr; (void)v; (void)nv; return (c != NULL && n == 0) ? fmi3OK : fmi3Error; }
#define NOVAR_SET(fn, T) fmi3Status fn(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T v[], size_t nv) \
    { (void)vr; (void)v; (void)nv; return (c != NULL && n == 0) ? fmi3OK : fmi3Error; }
NOVAR_GET(fmi3GetFloat32, fmi3Float32)
NOVAR_GET(fmi3GetInt8, fmi3Int8)
NOVAR_GET(fmi3GetUInt8, fmi3UInt8)
NOVAR_GET(fmi3GetInt16, fmi3Int16)
NOVAR_GET(fmi3GetUInt16, fmi3UInt16)
NOVAR_GET(fmi3GetUInt32, fmi3UInt32)
NOVAR_GET(fmi3GetInt64, fmi3Int64)
NOVAR_GET(fmi3GetUInt64, fmi3UInt64)
NOVAR_GET(fmi3GetBoolean, fmi3Boolean)
NOVAR_GET(fmi3GetString, fmi3String)
NOVAR_SET(fmi3SetFloat32, fmi3Float32)
NOVAR_SET(fmi3SetInt8, fmi3Int8)
NOVAR_SET(fmi3SetUInt8, fmi3UInt8)
NOVAR_SET(fmi3SetInt16, fmi3Int16)
NOVAR_SET(fmi3SetUInt16, fmi3UInt16)
NOVAR_SET(fmi3SetUInt32, fmi3UInt32)
NOVAR_SET(fmi3SetInt64, fmi3Int64)
NOVAR_SET(fmi3SetUInt64, fmi3UInt64)
NOVAR_SET(fmi3SetBoolean, fmi3Boolean)
NOVAR_SET(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, size_t sz[], fmi3Binary v[], size_t nv) {
    (void)vr; (void)sz; (void)v; (void)nv;
    return (c != NULL && n == 0) ? fmi3OK : fmi3Error;
}
fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const size_t sz[], const fmi3Binary v[], size_t nv) {
    (void)vr; (void)sz; (void)v; (void)nv;
    return (c != NULL && n == 0) ? fmi3OK : fmi3Error;
}
fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Clock v[]) {
    (void)vr; (void)v;
    return (c != NULL && n == 0) ? fmi3OK : fmi3Error;
}
fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Clock v[]) {
    (void)vr; (void)v;
    return (c != NULL && n == 0) ? fmi3OK : fmi3Error;
}

/* not provided (capability flags false in modelDescription.xml): report and fail */
static fmi3Status unsupported3(fmi3Instance c, const char *what) {
    if (c != NULL) fmu_log3((fmu3 *)c, fmi3Error, "error", what);
    return fmi3Error;
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *n) { (void)vr; (void)n; return unsupported3(c, "variable dependencies: see modelDescription.xml"); }
fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference d, size_t e[], fmi3ValueReference i[], size_t l[], fmi3DependencyKind k[], size_t n) { (void)d; (void)e; (void)i; (void)l; (void)k; (void)n; return unsupported3(c, "variable dependencies: see modelDescription.xml"); }
fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *s) { (void)s; return unsupported3(c, "fmi3GetFMUState: not supported"); }
fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState s) { (void)s; return unsupported3(c, "fmi3SetFMUState: not supported"); }
fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *s) { (void)s; return unsupported3(c, "fmi3FreeFMUState: not supported"); }
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState s, size_t *n) { (void)s; (void)n; return unsupported3(c, "FMU state serialisation: not supported"); }
fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t n) { (void)s; (void)b; (void)n; return unsupported3(c, "FMU state serialisation: not supported"); }
fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t n, fmi3FMUState *s) { (void)s; (void)b; (void)n; return unsupported3(c, "FMU state serialisation: not supported"); }
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 r[], size_t nr) {
    (void)u; (void)nu; (void)k; (void)nk; (void)s; (void)ns; (void)r; (void)nr;
    return unsupported3(c, "directional derivatives: not supported");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 r[], size_t nr) {
    (void)u; (void)nu; (void)k; (void)nk; (void)s; (void)ns; (void)r; (void)nr;
    return unsupported3(c, "adjoint derivatives: not supported");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) { return unsupported3(c, "no structural parameters"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) { return unsupported3(c, "no structural parameters"); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 i[], fmi3IntervalQualifier q[]) { (void)vr; (void)n; (void)i; (void)q; return unsupported3(c, "no clocks"); }
fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 a[], fmi3UInt64 b[], fmi3IntervalQualifier q[]) { (void)vr; (void)n; (void)a; (void)b; (void)q; return unsupported3(c, "no clocks"); }
fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]) { (void)vr; (void)n; (void)s; return unsupported3(c, "no clocks"); }
fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 a[], fmi3UInt64 b[]) { (void)vr; (void)n; (void)a; (void)b; return unsupported3(c, "no clocks"); }
fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 i[]) { (void)vr; (void)n; (void)i; return unsupported3(c, "no clocks"); }
fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 a[], const fmi3UInt64 b[]) { (void)vr; (void)n; (void)a; (void)b; return unsupported3(c, "no clocks"); }
fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[]) { (void)vr; (void)n; (void)s; return unsupported3(c, "no clocks"); }
fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 a[], const fmi3UInt64 b[]) { (void)vr; (void)n; (void)a; (void)b; return unsupported3(c, "no clocks"); }
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) { return unsupported3(c, "no event mode"); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *d, fmi3Boolean *e, fmi3Boolean *f, fmi3Float64 *g) {
    (void)a; (void)b; (void)d; (void)e; (void)f; (void)g;
    return unsupported3(c, "no event mode");
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean a, fmi3Boolean *b, fmi3Boolean *d) { (void)a; (void)b; (void)d; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { (void)t; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) { (void)x; (void)n; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 d[], size_t n) { (void)d; (void)n; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 e[], size_t n) { (void)e; (void)n; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { (void)x; (void)n; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { (void)x; (void)n; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) { (void)n; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) { (void)n; return unsupported3(c, "model exchange: not supported"); }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return unsupported3(c, "no event mode"); }
fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 o[], fmi3Float64 v[], size_t nv) {
    (void)vr; (void)n; (void)o; (void)v; (void)nv;
    return unsupported3(c, "fmi3GetOutputDerivatives: not supported (outputs are sampled)");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference k, fmi3Float64 t) { (void)k; (void)t; return unsupported3(c, "scheduled execution: not supported"); }

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventNeeded, fmi3Boolean *terminate, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastTime) {
    fmu3 *f = (fmu3 *)c;
    double kd;
    long long k, j;
    fmi3Status out = fmi3OK;
    char msg[256];
    (void)noSetPrior;
    if (c == NULL) return fmi3Error;
    if (eventNeeded) *eventNeeded = fmi3False;
    if (terminate) *terminate = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastTime) *lastTime = t;
    if (f->phase != 2) {
        fmu_log3(f, fmi3Error, "error", "fmi3DoStep outside the stepping phase (initialise first, or the FMU is in error)");
        return fmi3Error;
    }
    kd = h / MODEL_DT_S;
    k = (long long)floor(kd + 0.5);
    if (k < 1 || fabs(kd - (double)k) > 1e-6) {
        snprintf(msg, sizeof msg, "fmi3DoStep: communication step %.17g s is not a whole number of control periods "
                 "(%.17g s); this FMU has a fixed step", h, MODEL_DT_S);
        fmu_log3(f, fmi3Error, "error", msg);
        return fmi3Error;
    }
    for (j = 0; j < k; j++) {
        int rc;
        msg[0] = '\0';
        rc = model_do_step(&f->m, msg);
        f->n_periods++;
        if (lastTime) *lastTime = t + (double)(j + 1) * MODEL_DT_S;
        if (rc < 0) {
            if (lastTime) *lastTime = t + (double)j * MODEL_DT_S;
            fmu_log3(f, fmi3Error, "error", msg[0] ? msg : "step failed");
            return fmi3Error;
        }
        if (rc > 0) {
            out = fmi3Warning;
            if (msg[0]) fmu_log3(f, fmi3Warning, "warning", msg);
        }
    }
    if (lastTime) *lastTime = t + h;
    return out;
}
"""
