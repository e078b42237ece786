r"""C and build templates of the OSQP embedded MPC package (:mod:`optctl.codegen.mpc_osqp`).

``@KEY@`` placeholders are filled by :func:`optctl.codegen.mpc_osqp._render`:
``P`` prefix, ``U`` upper-case prefix, ``NV``/``MC`` QP sizes, ``EPS``/``EPS_REL``
solver tolerances, ``MAXIT``, ``OSQP_SRCS`` (sorted vendored sources), ``EX_*``
example data. Data files (``<prefix>_seq.bin``, ``<prefix>_ref.bin``) are
documented in :data:`TEST_C`.
"""

from __future__ import annotations

__all__ = ["TEST_C", "FUZZ_C", "MAIN_C", "MAKEFILE", "CMAKELISTS"]

#: C test replaying the recorded Python OSQP solves through the wrapper.
TEST_C = r"""/* test_@P@.c -- replays the QP sequence of the Python MPC (recorded closed loop)
 * through @P@_qp_solve and fails (exit 1) on mismatch with the Python OSQP solution.
 *
 * Data (little-endian, written by optctl.codegen.mpc_osqp):
 *   @P@_seq.bin: int32 steps, n, m; then per step doubles q[n] l[m] u[m] z_warm[n] y_warm[m]
 *                (QP data and the warm start the Python MPC gave its solver).
 *   @P@_ref.bin: int32 steps, n, m; then per step doubles status, iters, z[n], y[m]
 *                (status code of @P@_qp.h and the solution of the Python OSQP).
 * Pass: every status equal, and per step
 *   max_i |z_i - z_ref_i| <= TOL_FACTOR * (eps_abs + eps_rel * max(1, max_i |z_ref_i|))
 * with eps_abs = @EPS@, eps_rel = @EPS_REL@ (the solver tolerance, scaled variables),
 * TOL_FACTOR = 10. The same ADMM iteration (rho, scaling, warm start, termination
 * checks) runs in Python and C, so the measured deviation is at rounding level;
 * the bound is what any correct OSQP build must meet. Prints one summary line. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "@P@_qp.h"

#define TOL_FACTOR 10.0
#define EPS_ABS @EPS@
#define EPS_REL @EPS_REL@

static double q[@U@_N], l[@U@_M], u[@U@_M], zw[@U@_N], yw[@U@_M];
static double zr[@U@_N], yr[@U@_M], z[@U@_N], y[@U@_M];
static @P@_qp_ws ws; /* the solver's memory */

static int read_hdr(FILE *f, int *steps)
{
    int h[3];
    if (f == NULL || fread(h, sizeof(int), 3, f) != 3 || h[1] != @U@_N || h[2] != @U@_M) {
        return 0;
    }
    *steps = h[0];
    return 1;
}

static int rd(FILE *f, double *v, int n)
{
    return fread(v, sizeof(double), (size_t)n, f) == (size_t)n;
}

int main(int argc, char **argv)
{
    const char *seq_path = argc > 1 ? argv[1] : "@P@_seq.bin";
    const char *ref_path = argc > 2 ? argv[2] : "@P@_ref.bin";
    FILE *fs = fopen(seq_path, "rb");
    FILE *fr = fopen(ref_path, "rb");
    int steps = 0, steps_ref = -1, k, i, it, st, n_fail = 0, max_dit = 0, first_fail = -1;
    double worst = 0.0, worst_ratio = 0.0, worst_y = 0.0, sr[2];
    if (!read_hdr(fs, &steps) || !read_hdr(fr, &steps_ref) || steps != steps_ref || steps <= 0) {
        printf("test_@P@: FAIL cannot read %s / %s (or sizes differ from n=%d m=%d)\n", seq_path,
               ref_path, @U@_N, @U@_M);
        return 1;
    }
    for (k = 0; k < steps; ++k) {
        double dz = 0.0, dy = 0.0, zmax = 1.0, tol;
        if (!rd(fs, q, @U@_N) || !rd(fs, l, @U@_M) || !rd(fs, u, @U@_M) || !rd(fs, zw, @U@_N)
            || !rd(fs, yw, @U@_M) || !rd(fr, sr, 2) || !rd(fr, zr, @U@_N) || !rd(fr, yr, @U@_M)) {
            printf("test_@P@: FAIL short read at step %d\n", k);
            return 1;
        }
        st = @P@_qp_solve(&ws, q, l, u, zw, yw, z, y, &it);
        for (i = 0; i < @U@_N; ++i) {
            double d = fabs(z[i] - zr[i]);
            dz = d > dz || d != d ? d : dz;
            zmax = fabs(zr[i]) > zmax ? fabs(zr[i]) : zmax;
        }
        for (i = 0; i < @U@_M; ++i) {
            double d = fabs(y[i] - yr[i]);
            dy = d > dy ? d : dy;
        }
        tol = TOL_FACTOR * (EPS_ABS + EPS_REL * zmax);
        worst = dz > worst ? dz : worst;
        worst_ratio = dz / tol > worst_ratio ? dz / tol : worst_ratio;
        worst_y = dy > worst_y ? dy : worst_y;
        if (abs(it - (int)sr[1]) > max_dit) {
            max_dit = abs(it - (int)sr[1]);
        }
        if (st != (int)sr[0] || !(dz <= tol)) {
            if (first_fail < 0) {
                first_fail = k;
                printf("test_@P@: step %d status %d (expected %d) max|dz| %.3e > tol %.3e?\n", k, st,
                       (int)sr[0], dz, tol);
            }
            ++n_fail;
        }
    }
    fclose(fs);
    fclose(fr);
    printf("test_@P@: %s steps %d failed %d max|dz| %.3e (%.3e of tol) max|dy| %.3e "
           "max|d iters| %d\n", n_fail ? "FAIL" : "PASS", steps, n_fail, worst, worst_ratio, worst_y,
           max_dit);
    return n_fail ? 1 : 0;
}
"""

#: Fuzz program (built with sanitizers by ``make fuzz``).
FUZZ_C = r"""/* fuzz_@P@.c -- feeds random and adversarial QP data to @P@_qp_solve (build with
 * -fsanitize=address,undefined: `make fuzz`). Base data: the recorded steps of
 * @P@_seq.bin. Cases (seeded xorshift64*, argv[1] cases, argv[2] seed):
 *   0 recorded step + recorded warm start   -> must reproduce the recorded solve (status >= 0,
 *                                              same z as a fresh replay: bad input before
 *                                              must not corrupt the solver)
 *   1 q scaled/perturbed (|q| <= 1e6, sometimes one |q_i| up to BIG) -> any status, finite output
 *   2 l, u shifted together (l <= u kept)    -> any status, finite output
 *   3 NaN in q, l, u, zw or yw               -> status < 0
 *   4 +-Inf in q, +Inf in l or -Inf in u      -> status < 0
 *   5 -Inf in l / +Inf in u (legal: no bound), l_i = -BIG or -1e300, u_i = BIG or 1e300 (legal)
 *                                            -> any status, finite output
 *   6 huge (1e21 .. 1e308) in q, l, u, zw, yw -> status < 0
 *   7 l > u in one row                        -> status < 0
 *   8 warm start = previous output, random data (random length chains)
 * Always: return value a documented status, z and y finite, 0 <= iters <= MAX_ITER.
 * Prints one JSON line; exit 1 on any violation. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "@P@_qp.h"

#define REC (2 * @U@_N + 3 * @U@_M)
#define MAX_STEPS 4096

static double data[MAX_STEPS][REC];
static double q[@U@_N], l[@U@_M], u[@U@_M], zw[@U@_N], yw[@U@_M], z[@U@_N], y[@U@_M];
static double zk[MAX_STEPS][@U@_N];
static int stk[MAX_STEPS];
static @P@_qp_ws ws; /* the solver's memory */
static unsigned long long rs = 88172645463325252ULL;

static unsigned long long rnd(void)
{
    rs ^= rs >> 12;
    rs ^= rs << 25;
    rs ^= rs >> 27;
    return rs * 2685821657736338717ULL;
}

static double unif(void) { return (double)(rnd() >> 11) * (1.0 / 9007199254740992.0); }

static int finite_all(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!(v[i] - v[i] == 0.0)) {
            return 0;
        }
    }
    return 1;
}

static double huge(void)
{
    double e = 21.0 + 287.0 * unif();
    return (rnd() & 1 ? 1.0 : -1.0) * pow(10.0, e > 308.0 ? 308.0 : e);
}

int main(int argc, char **argv)
{
    long n_case = argc > 1 ? atol(argv[1]) : 100000L;
    unsigned long long seed = argc > 2 ? strtoull(argv[2], NULL, 10) : 1ULL;
    const char *path = argc > 3 ? argv[3] : "@P@_seq.bin";
    FILE *f = fopen(path, "rb");
    int hdr[3], steps, k, i, it, st, chain = 0;
    long c, count[9] = {0}, n_viol = 0, n_neg = 0, n_ok = 0, n_pos = 0;
    double max_dz0 = 0.0;
    if (f == NULL || fread(hdr, sizeof(int), 3, f) != 3 || hdr[1] != @U@_N || hdr[2] != @U@_M
        || hdr[0] <= 0) {
        printf("{\"error\": \"cannot read %s\"}\n", path);
        return 1;
    }
    steps = hdr[0] > MAX_STEPS ? MAX_STEPS : hdr[0];
    for (k = 0; k < steps; ++k) {
        if (fread(data[k], sizeof(double), REC, f) != REC) {
            printf("{\"error\": \"short read\"}\n");
            return 1;
        }
    }
    fclose(f);
    /* reference: a clean replay of every recorded step */
    for (k = 0; k < steps; ++k) {
        const double *r = data[k];
        stk[k] = @P@_qp_solve(&ws, r, r + @U@_N, r + @U@_N + @U@_M, r + @U@_N + 2 * @U@_M,
                              r + 2 * @U@_N + 2 * @U@_M, zk[k], y, &it);
    }
    rs ^= seed * 0x9E3779B97F4A7C15ULL;
    if (rs == 0) {
        rs = 1;
    }
    for (c = 0; c < n_case; ++c) {
        int mode = (int)(rnd() % 9), bad = 0, idx;
        const double *r;
        k = (int)(rnd() % (unsigned long long)steps);
        r = data[k];
        memcpy(q, r, sizeof q);
        memcpy(l, r + @U@_N, sizeof l);
        memcpy(u, r + @U@_N + @U@_M, sizeof u);
        if (mode == 8 && chain > 0) {
            memcpy(zw, z, sizeof zw);
            memcpy(yw, y, sizeof yw);
        } else {
            memcpy(zw, r + @U@_M * 2 + @U@_N, sizeof zw);
            memcpy(yw, r + 2 * @U@_N + 2 * @U@_M, sizeof yw);
        }
        switch (mode) {
        case 1: {
            double s = pow(10.0, 6.0 * unif() - 3.0);
            for (i = 0; i < @U@_N; ++i) {
                q[i] = s * (q[i] + (unif() - 0.5) * (rnd() % 4 == 0 ? 1e3 : 1.0));
                q[i] = q[i] > 1e6 ? 1e6 : (q[i] < -1e6 ? -1e6 : q[i]);
            }
            if (rnd() % 4 == 0) { /* legal extreme: |q_i| up to the limit BIG */
                q[rnd() % @U@_N] = (rnd() & 1 ? 1.0 : -1.0) * @U@_BIG * unif();
            }
            break;
        }
        case 2: {
            double s = pow(10.0, 4.0 * unif() - 2.0);
            for (i = 0; i < @U@_M; ++i) {
                double d = s * (unif() - 0.5);
                if (l[i] > -1e29) {
                    l[i] += d;
                }
                if (u[i] < 1e29) {
                    u[i] += d;
                }
            }
            break;
        }
        case 3:
            idx = (int)(rnd() % 5);
            bad = 1;
            if (idx == 0) { q[rnd() % @U@_N] = NAN; }
            else if (idx == 1) { l[rnd() % @U@_M] = NAN; }
            else if (idx == 2) { u[rnd() % @U@_M] = NAN; }
            else if (idx == 3) { zw[rnd() % @U@_N] = NAN; }
            else { yw[rnd() % @U@_M] = NAN; }
            break;
        case 4:
            idx = (int)(rnd() % 3);
            bad = 1;
            if (idx == 0) { q[rnd() % @U@_N] = rnd() & 1 ? INFINITY : -INFINITY; }
            else if (idx == 1) { l[rnd() % @U@_M] = INFINITY; }
            else { u[rnd() % @U@_M] = -INFINITY; }
            break;
        case 5:
            for (i = 0; i < 1 + (int)(rnd() % 8); ++i) {
                if (rnd() & 1) { l[rnd() % @U@_M] = -INFINITY; } else { u[rnd() % @U@_M] = INFINITY; }
            }
            if (rnd() % 2 == 0) { /* legal extremes: -BIG <= l, u <= BIG, "no bound" beyond 1e30 */
                i = (int)(rnd() % @U@_M);
                l[i] = rnd() & 1 ? -@U@_BIG : -1e300;
                i = (int)(rnd() % @U@_M);
                u[i] = rnd() & 1 ? @U@_BIG : 1e300;
            }
            break;
        case 6:
            idx = (int)(rnd() % 5);
            bad = 1;
            if (idx == 0) { q[rnd() % @U@_N] = huge(); }
            else if (idx == 1) { i = (int)(rnd() % @U@_M); l[i] = fabs(huge()); }
            else if (idx == 2) { i = (int)(rnd() % @U@_M); u[i] = -fabs(huge()); }
            else if (idx == 3) { zw[rnd() % @U@_N] = huge(); }
            else { yw[rnd() % @U@_M] = huge(); }
            break;
        case 7:
            i = (int)(rnd() % @U@_M);
            bad = 1;
            if (u[i] > 1e29) { u[i] = 0.0; l[i] = 1.0; } else { l[i] = u[i] + 1e-9 + unif() * 10.0; }
            break;
        case 8:
            for (i = 0; i < @U@_N; ++i) { q[i] += (unif() - 0.5) * 10.0; }
            for (i = 0; i < @U@_M; ++i) {
                double d = (unif() - 0.5) * 0.1;
                if (l[i] > -1e29) { l[i] += d; }
                if (u[i] < 1e29) { u[i] += d; }
            }
            break;
        default:
            break;
        }
        ++count[mode];
        st = @P@_qp_solve(&ws, q, l, u, zw, yw, z, y, &it);
        chain = (mode == 8 || rnd() % 4 != 0) ? chain + 1 : 0;
        if (st < 0) { ++n_neg; } else if (st == 0) { ++n_ok; } else { ++n_pos; }
        if (!finite_all(z, @U@_N) || !finite_all(y, @U@_M) || it < 0 || it > @U@_MAX_ITER
            || (bad && st >= 0) || !(st == 0 || st == 2 || st == 3 || (st <= -1 && st >= -5))) {
            if (n_viol < 5) {
                printf("violation: case %ld mode %d step %d status %d iters %d\n", c, mode, k, st, it);
            }
            ++n_viol;
            chain = 0;
        }
        if (mode == 0) {
            double dz = 0.0;
            for (i = 0; i < @U@_N; ++i) {
                double d = fabs(z[i] - zk[k][i]);
                dz = d > dz || d != d ? d : dz;
            }
            max_dz0 = dz > max_dz0 ? dz : max_dz0;
            if (st != stk[k] || !(dz <= 1e-9 * (1.0 + fabs(zk[k][0])) + 1e-9)) {
                if (n_viol < 5) {
                    printf("violation: clean replay of step %d after fuzz: status %d (%d) dz %.3e\n",
                           k, st, stk[k], dz);
                }
                ++n_viol;
            }
        }
    }
    printf("{\"prefix\": \"@P@\", \"cases\": %ld, \"seed\": %llu, \"violations\": %ld, \"ok\": %ld, "
           "\"positive\": %ld, \"negative\": %ld, \"max_dz_clean_replay\": %.3e, \"per_mode\": [",
           n_case, seed, n_viol, n_ok, n_pos, n_neg, max_dz0);
    for (i = 0; i < 9; ++i) {
        printf("%ld%s", count[i], i < 8 ? ", " : "]}\n");
    }
    return n_viol ? 1 : 0;
}
"""

#: Example program: one QP solve (the first recorded step, cold start), printed.
MAIN_C = r"""/* main.c -- example use of @P@_qp_solve: one solve of the first recorded MPC QP
 * (cold start). Only the example prints; the library has no stdio. */
#include <stdio.h>

#include "@P@_qp.h"

static const double q[@U@_N] = {@EX_Q@};
static const double l[@U@_M] = {@EX_L@};
static const double u[@U@_M] = {@EX_U@};

int main(void)
{
    static double z_warm[@U@_N], y_warm[@U@_M], z[@U@_N], y[@U@_M];
    static @P@_qp_ws ws; /* the solver's memory: one per concurrent solve */
    int iters = 0, i;
    int st = @P@_qp_solve(&ws, q, l, u, z_warm, y_warm, z, y, &iters);
    printf("@P@: status %d (%s), %d iterations, z[0..%d] =", st, @P@_qp_status_str(st), iters,
           @U@_N < 4 ? @U@_N - 1 : 3);
    for (i = 0; i < @U@_N && i < 4; ++i) {
        printf(" %.6g", z[i]);
    }
    printf("\n");
    return st < 0 ? 1 : 0;
}
"""

#: Plain Makefile of the vectors-mode package.
MAKEFILE = r"""# Makefile -- OSQP embedded MPC QP "@P@" (optctl codegen).
#   make           lib@P@.a (wrapper and vendored OSQP in osqp/: strict flags) + example
#   make test      build and run the C replay test (test_@P@ vs @P@_ref.bin)
#   make fuzz      (= make sanitize) random/adversarial inputs under ASan+UBSan, FUZZ_N cases
#   make shared    lib@P@.so (ctypes)
#   make bench     C timing over @P@_seq.bin
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
# the vendored OSQP builds under the same strict warnings (optctl edits its sources where
# they warned: optctl.codegen.mpc_osqp._VENDOR_EDITS)
OSQP_FLAGS = -std=c99 -O2 -Wall -Wextra -Werror -pedantic
SAN_FLAGS = -std=c99 -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all
FUZZ_N ?= 100000
FUZZ_SEED ?= 1
INC = -Iosqp -Iosqp/inc/public -Iosqp/inc/private
# OSQP's external symbols renamed @P@_* (the wrapper includes the header itself)
NAMES_H = osqp/@P@_osqp_names.h
NAMES = -include $(NAMES_H)
OSQP_SRCS = @OSQP_SRCS_MK@
OSQP_OBJS = $(OSQP_SRCS:.c=.o)
SAN_OBJS = $(patsubst %.c,san/%.o,@P@_qp.c $(OSQP_SRCS))

all: lib@P@.a example_@P@

osqp/%.o: osqp/%.c $(NAMES_H)
	$(CC) $(OSQP_FLAGS) -fPIC $(INC) $(NAMES) -c $< -o $@

@P@_qp.o: @P@_qp.c @P@_qp.h $(NAMES_H)
	$(CC) $(CFLAGS) -fPIC $(INC) -c @P@_qp.c -o $@

lib@P@.a: @P@_qp.o $(OSQP_OBJS)
	ar rcs $@ @P@_qp.o $(OSQP_OBJS)

example_@P@: main.c @P@_qp.h lib@P@.a
	$(CC) $(CFLAGS) main.c lib@P@.a -lm -o $@

test_@P@: test_@P@.c @P@_qp.h lib@P@.a
	$(CC) $(CFLAGS) test_@P@.c lib@P@.a -lm -o $@

test: test_@P@
	./test_@P@ @P@_seq.bin @P@_ref.bin

# sanitizer objects: warnings shown, not fatal (the strict -Werror check is the normal
# build; the fuzz must also build deliberately broken mutants of the wrapper)
san/%.o: %.c $(NAMES_H)
	@mkdir -p $(dir $@)
	$(CC) $(SAN_FLAGS) -Wall -Wextra -pedantic $(INC) $(NAMES) -c $< -o $@

fuzz_@P@: fuzz_@P@.c @P@_qp.h $(SAN_OBJS)
	$(CC) $(SAN_FLAGS) -Wall -Wextra -Werror -pedantic fuzz_@P@.c $(SAN_OBJS) -lm -o $@

fuzz: fuzz_@P@
	ASAN_OPTIONS=detect_leaks=1:abort_on_error=0 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	./fuzz_@P@ $(FUZZ_N) $(FUZZ_SEED) @P@_seq.bin

sanitize: fuzz

shared: lib@P@.so

lib@P@.so: @P@_qp.o $(OSQP_OBJS)
	$(CC) -shared @P@_qp.o $(OSQP_OBJS) -lm -o $@

bench_@P@: bench_@P@.c lib@P@.a
	$(CC) -std=c99 -O2 -Wall -Wextra bench_@P@.c lib@P@.a -lm -o $@

bench: bench_@P@
	./bench_@P@ 100000

clean:
	rm -rf *.o osqp/*.o osqp/src/*.o san lib@P@.a lib@P@.so bench_@P@ example_@P@ test_@P@ fuzz_@P@

.PHONY: all test fuzz sanitize shared bench clean
"""

#: CMake build: library, example, test (ctest).
CMAKELISTS = r"""# CMakeLists.txt -- OSQP embedded MPC QP "@P@" (optctl codegen).
#   cmake -S . -B build && cmake --build build && ctest --test-dir build
cmake_minimum_required(VERSION 3.10)
project(@P@ C)

set(OSQP_SRCS
@OSQP_SRCS_CMAKE@)
set(OSQP_INC ${CMAKE_CURRENT_SOURCE_DIR}/osqp ${CMAKE_CURRENT_SOURCE_DIR}/osqp/inc/public
             ${CMAKE_CURRENT_SOURCE_DIR}/osqp/inc/private)

# vendored OSQP (embedded mode, re-entrant generated workspace): strict warnings as well
add_library(@P@_osqp OBJECT ${OSQP_SRCS})
target_include_directories(@P@_osqp PRIVATE ${OSQP_INC})
set_target_properties(@P@_osqp PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF
                      POSITION_INDEPENDENT_CODE ON)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(@P@_osqp PRIVATE -O2 -Wall -Wextra -Werror -pedantic)
endif()
# OSQP's external symbols renamed @P@_* (force-included; the wrapper includes it itself)
set(@U@_NAMES_H "${CMAKE_CURRENT_SOURCE_DIR}/osqp/@P@_osqp_names.h")
if(MSVC)
  target_compile_options(@P@_osqp PRIVATE "/FI${@U@_NAMES_H}")
else()
  target_compile_options(@P@_osqp PRIVATE -include "${@U@_NAMES_H}")
endif()

add_library(@P@ STATIC @P@_qp.c $<TARGET_OBJECTS:@P@_osqp>)
target_include_directories(@P@ PUBLIC ${CMAKE_CURRENT_SOURCE_DIR} PRIVATE ${OSQP_INC})
set_target_properties(@P@ PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF
                      POSITION_INDEPENDENT_CODE ON)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(@P@ PRIVATE -O2 -Wall -Wextra -Werror -pedantic)
endif()
find_library(M_LIB m)
if(M_LIB)
  target_link_libraries(@P@ PUBLIC ${M_LIB})
endif()

add_executable(example_@P@ main.c)
target_link_libraries(example_@P@ PRIVATE @P@)
set_target_properties(example_@P@ PROPERTIES C_STANDARD 99 C_EXTENSIONS OFF)

add_executable(test_@P@ test_@P@.c)
target_link_libraries(test_@P@ PRIVATE @P@)
set_target_properties(test_@P@ PROPERTIES C_STANDARD 99 C_EXTENSIONS OFF)

enable_testing()
add_test(NAME test_@P@ COMMAND test_@P@ ${CMAKE_CURRENT_SOURCE_DIR}/@P@_seq.bin
         ${CMAKE_CURRENT_SOURCE_DIR}/@P@_ref.bin)
"""
