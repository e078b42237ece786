"""All symbols prefixed in the OSQP embedded MPC packages (:mod:`optctl.codegen.mpc_osqp`).

Two packages of different problems under different prefixes: the one-leg MPC QP with
horizon 20 (83 variables, 142 rows, prefix ``mpc20_leg_a``) and horizon 10 (prefix
``mpc10_leg_b``), each recorded along its own closed loop (seeds 1 and 2, 40 steps).
Checked: every external defined symbol of each static library (``nm -g
--defined-only``) starts with its prefix, the two symbol sets are disjoint, one C
program linking *both whole archives* (``--whole-archive``: every member, so any
duplicate symbol is a link error) builds and calls both solvers alternately, each
step's status equals the Python OSQP status and the solution meets the replay
tolerance ``10 (eps_abs + eps_rel max(1, |z_ref|_inf))`` of ``make test``, and it
equals bit for bit what each package gives when loaded alone (ctypes). Control: the
same OSQP sources compiled without the renaming header collide (``multiple
definition``), so the link check can fail.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(
    any(shutil.which(t) is None for t in ("gcc", "make", "nm")), reason="needs gcc, make and nm"
)
pytest.importorskip("osqp")

from optctl.codegen.mpc_osqp import (  # noqa: E402
    EMBEDDED_SETTINGS,
    EmbeddedQP,
    embedded_rho,
    generate_mpc_qp,
    osqp_global_symbols,
    platform_mpc,
    record_qp_sequence,
)

PREFIXES = {"mpc20_leg_a": (20, 1), "mpc10_leg_b": (10, 2)}  # prefix: (horizon N, recording seed)
STEPS = 40


def _run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, **kw)


def _defined(path) -> set[str]:
    r = _run(["nm", "-g", "-P", "--defined-only", str(path)])
    assert r.returncode == 0, r.stderr
    return {f[0] for f in (x.split() for x in r.stdout.splitlines()) if len(f) >= 2 and len(f[1]) == 1}


@pytest.fixture(scope="module")
def pkgs(tmp_path_factory):
    root = tmp_path_factory.mktemp("osqp_prefix")
    out = {}
    for p, (N, seed) in PREFIXES.items():
        mpc, mdl = platform_mpc(N, n=1)
        seq = record_qp_sequence(mpc, mdl, STEPS, seed=seed)
        d = generate_mpc_qp(mpc, root / p, p, embedded_rho(seq), seq)
        r = _run(["make", "-s", "-C", str(d), "all"])
        assert r.returncode == 0, r.stderr[-2000:]
        out[p] = (mpc, seq, d)
    return root, out


def test_every_library_symbol_is_prefixed(pkgs):
    _, P = pkgs
    syms = {}
    for p, (_, _, d) in P.items():
        s = _defined(d / f"lib{p}.a")
        assert len(s) > 100, len(s)  # the whole OSQP solver is in the archive (its data: static const)
        bad = sorted(x for x in s if not x.startswith(p + "_"))
        assert bad == [], bad[:10]
        for name in ("osqp_solve", "osqp_update_data_vec", "QDLDL_factor", "csc_Axpy", "OSQP_STATUS_MESSAGE",
                     "osqp_bind", "qp_solve"):
            assert f"{p}_{name}" in s, name
        syms[p] = s
        # the header renames exactly OSQP's unprefixed globals, sorted, with no duplicates
        hdr = (d / "osqp" / f"{p}_osqp_names.h").read_text()
        pairs = re.findall(r"^#define (\w+) (\w+)$", hdr, flags=re.M)
        olds = [a for a, _ in pairs if not a.endswith("_OSQP_NAMES_H")]
        assert olds == sorted(set(olds)) and len(olds) > 100
        assert all(b == f"{p}_{a}" for a, b in pairs if a in olds)
        assert olds == osqp_global_symbols(d / "osqp", p)
        assert "osqp_solve" in olds and not any(a.startswith(p + "_") for a in olds)
        # references the archive leaves open: libc only (memset, ...), never prefixed by
        # the renaming and never an OSQP name (a TU that missed the header)
        r = _run(["nm", "-u", "-P", str(d / f"lib{p}.a")])
        und = {f[0] for f in (x.split() for x in r.stdout.splitlines()) if len(f) >= 2 and f[1] == "U"}
        open_refs = und - s
        assert not any(x.startswith(p + "_") for x in open_refs), open_refs
        assert not (open_refs & set(olds)), open_refs & set(olds)
    a, b = syms.values()
    assert not (a & b)


def test_unrenamed_osqp_sources_collide(pkgs, tmp_path):
    """Control: without ``<prefix>_osqp_names.h`` the two packages' OSQP objects define
    the same symbols and cannot be linked together."""
    _, P = pkgs
    objs = []
    for p, (_, _, d) in P.items():
        o = tmp_path / p
        o.mkdir()
        osqp = d / "osqp"
        srcs = sorted((osqp / "src").glob("*.c")) + [osqp / f"{p}_workspace.c"]
        r = _run(["gcc", "-std=c99", "-O0", "-w", f"-I{osqp}", f"-I{osqp / 'inc/public'}",
                  f"-I{osqp / 'inc/private'}", "-c", *map(str, srcs)], cwd=o)
        assert r.returncode == 0, r.stderr[-2000:]
        objs += sorted(o.glob("*.o"))
    r = _run(["gcc", "-nostdlib", "-r", *map(str, objs), "-o", str(tmp_path / "both.o")])
    assert r.returncode != 0 and "multiple definition" in r.stderr and "osqp_solve" in r.stderr, r.stderr[-1500:]
    # the renamed archives of the same packages combine
    libs = [str(d / f"lib{p}.a") for p, (_, _, d) in P.items()]
    r = _run(["gcc", "-nostdlib", "-r", "-Wl,--whole-archive", *libs, "-Wl,--no-whole-archive",
              "-o", str(tmp_path / "both_renamed.o")])
    assert r.returncode == 0, r.stderr[-1500:]


MAIN2 = r"""/* one program, two OSQP-based packages: solves alternately, writes every z */
#include <stdio.h>
#include <stdlib.h>

#include "mpc20_leg_a_qp.h"
#include "mpc10_leg_b_qp.h"

#define NA MPC20_LEG_A_N
#define MA MPC20_LEG_A_M
#define NB MPC10_LEG_B_N
#define MB MPC10_LEG_B_M

static double da[2 * NA + 3 * MA], db[2 * NB + 3 * MB], za[NA], ya[MA], zb[NB], yb[MB];
static mpc20_leg_a_qp_ws wsa; /* each package's solver memory */
static mpc10_leg_b_qp_ws wsb;

static FILE *open_seq(const char *path, int n, int m, int *steps)
{
    int h[3];
    FILE *f = fopen(path, "rb");
    if (f == NULL || fread(h, sizeof(int), 3, f) != 3 || h[1] != n || h[2] != m) {
        return NULL;
    }
    *steps = h[0];
    return f;
}

int main(int argc, char **argv)
{
    int sa = 0, sb = 0, k, ita, itb, sta, stb;
    FILE *fa, *fb, *fo;
    if (argc < 4) {
        return 2;
    }
    fa = open_seq(argv[1], NA, MA, &sa);
    fb = open_seq(argv[2], NB, MB, &sb);
    fo = fopen(argv[3], "wb");
    if (fa == NULL || fb == NULL || fo == NULL || sa != sb) {
        printf("cannot read the sequences\n");
        return 2;
    }
    for (k = 0; k < sa; ++k) {
        double rec[2];
        if (fread(da, sizeof(double), 2 * NA + 3 * MA, fa) != 2 * NA + 3 * MA
            || fread(db, sizeof(double), 2 * NB + 3 * MB, fb) != 2 * NB + 3 * MB) {
            return 2;
        }
        sta = mpc20_leg_a_qp_solve(&wsa, da, da + NA, da + NA + MA, da + NA + 2 * MA, da + 2 * NA + 2 * MA,
                                   za, ya, &ita);
        stb = mpc10_leg_b_qp_solve(&wsb, db, db + NB, db + NB + MB, db + NB + 2 * MB, db + 2 * NB + 2 * MB,
                                   zb, yb, &itb);
        rec[0] = sta;
        rec[1] = ita;
        fwrite(rec, sizeof(double), 2, fo);
        fwrite(za, sizeof(double), NA, fo);
        rec[0] = stb;
        rec[1] = itb;
        fwrite(rec, sizeof(double), 2, fo);
        fwrite(zb, sizeof(double), NB, fo);
    }
    fclose(fa);
    fclose(fb);
    fclose(fo);
    printf("solved %d steps in each package\n", sa);
    return 0;
}
"""


def test_one_program_links_and_solves_both_packages(pkgs, tmp_path):
    root, P = pkgs
    (pa, (mpc_a, seq_a, da)), (pb, (mpc_b, seq_b, db)) = P.items()
    na, nb = mpc_a.qp.n, mpc_b.qp.n
    assert (na, mpc_a.qp.m) == (83, 142) and nb < na  # different problems: a mix-up cannot pass
    (tmp_path / "main2.c").write_text(MAIN2)
    exe = tmp_path / "both"
    r = _run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{da}", f"-I{db}",
              str(tmp_path / "main2.c"), "-Wl,--whole-archive", str(da / f"lib{pa}.a"), str(db / f"lib{pb}.a"),
              "-Wl,--no-whole-archive", "-lm", "-o", str(exe)])
    assert r.returncode == 0, r.stderr[-2000:]
    out = tmp_path / "z.bin"
    r = _run([str(exe), str(da / f"{pa}_seq.bin"), str(db / f"{pb}_seq.bin"), str(out)])
    assert r.returncode == 0 and f"solved {STEPS} steps" in r.stdout, r.stdout + r.stderr
    rec = np.fromfile(out, dtype="<f8").reshape(STEPS, 4 + na + nb)
    got = {pa: (rec[:, 0], rec[:, 2:2 + na]), pb: (rec[:, 2 + na], rec[:, 4 + na:])}
    eps_abs, eps_rel = EMBEDDED_SETTINGS["eps_abs"], EMBEDDED_SETTINGS["eps_rel"]
    for p, (_, seq, d) in P.items():
        st, z = got[p]
        assert np.array_equal(st, seq["status"]) and np.all(st == 0)
        tol = 10 * (eps_abs + eps_rel * np.maximum(1.0, np.max(np.abs(seq["x"]), axis=1)))
        dz = np.max(np.abs(z - seq["x"]), axis=1)
        assert np.all(dz <= tol), (p, dz.max())
        assert dz.max() < 1e-8, (p, dz.max())  # same ADMM iteration as Python: rounding level
        # each package alone (its shared library through ctypes) gives the same bits
        E = EmbeddedQP(d, p)
        alone = np.array([E.solve(seq["q"][k], seq["l"][k], seq["u"][k], seq["x0"][k], seq["y0"][k])[0]
                          for k in range(STEPS)])
        assert np.array_equal(alone, z), (p, np.max(np.abs(alone - z)))


def test_package_make_test_and_fuzz_still_pass(pkgs):
    _, P = pkgs
    p, (_, _, d) = next(iter(P.items()))
    r = _run(["make", "-s", "-C", str(d), "test"])
    assert r.returncode == 0 and f"PASS steps {STEPS} failed 0" in r.stdout, r.stdout + r.stderr[-1500:]
    r = _run(["make", "-s", "-C", str(d), "fuzz", "FUZZ_N=3000"])
    assert r.returncode == 0 and '"violations": 0' in r.stdout, r.stdout[-1500:] + r.stderr[-1500:]
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr
    for o in sorted((d / "san").rglob("*.o")):  # sanitizer objects are renamed as well
        bad = [x for x in _defined(o) if not x.startswith(p + "_") and not x.startswith("__odr_asan")]
        assert bad == [], (o.name, bad[:5])
