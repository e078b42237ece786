"""The split RTI of the cylinder NMPC on the condensed dense QP (``optctl.codegen.nmpc_dense``).

Checks: the condensed QP the preparation builds is the RTI's sparse QP (quadprog on the
sparse QP of ``HydraulicNMPC.qp_fn`` gives the same step); the dense law equals the qrqp
law (the former ``nmpc_rti``) along recorded closed loops within the stated tolerance;
the iteration cap and an infeasible QP give FALLBACK with the qrqp law's fallback
command; the generated package (strict flags, -O0) replays the Python form through
``<P>_step`` and through ``<P>_prepare`` / ``<P>_feedback`` (bit-identical to the step),
prefixed symbols, no heap/stdio. Closed loops: :func:`optctl.mpc.nonlinear.nmpc_cylinder_trajectory`
(air-release plant, seeded sensor noise). No timing here (``make bench``, ``optctl bench peers``).
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from optctl.protocol import Status

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
DT, M_KG = 0.002, 120.0


def _design(N: int):
    from optctl.models.hydraulics import load_cylinder
    from optctl.mpc.nonlinear import HydraulicNMPC

    return HydraulicNMPC(load_cylinder("zju6dof"), m_kg=M_KG, dt_s=DT, N=N, solver="rti", preview=True)


@pytest.fixture(scope="module")
def n20():
    from optctl.codegen.nmpc_dense import DenseRTILaw

    nm = _design(20)
    return nm, DenseRTILaw(nm), nm.casadi_law(name="nmpc_rti_qrqp")


@pytest.fixture(scope="module")
def n8():
    from optctl.codegen.nmpc_dense import DenseRTILaw

    nm = _design(8)
    return nm, DenseRTILaw(nm, name="nmpc_rti8"), nm.casadi_law(name="nmpc_rti8_qrqp")


def _replay(law, Y, R):
    s = law.initial_state()
    U, S, D, X = [], [], [], []
    for k in range(len(Y)):
        u, s, info = law.step(s, Y[k], R[k])
        U.append(u[0])
        S.append(info.status)
        D.append(info.diag)
        X.append(s)
    return np.array(U), np.array(S), np.array(D), np.array(X)


def test_target_is_the_dense_split_rti():
    from optctl.codegen.nmpc_dense import DenseRTILaw
    from optctl.codegen.targets import rig_legs, targets, trajectory_for
    from optctl.mpc import nonlinear

    t = targets()
    assert "nmpc_rti" in t and "nmpc_rti_qrqp" not in t and rig_legs("nmpc_rti") == 6
    assert "split RTI" in t["nmpc_rti"].description and trajectory_for("nmpc_rti") is not None
    assert nonlinear.CODEGEN_TARGETS == {}  # the qrqp form measured slower everywhere: no target
    law = t["nmpc_rti"].factory()
    assert isinstance(law, DenseRTILaw) and law.name == "nmpc_rti" and law.N == 20 and law.cap >= 1


@needs_cc
def test_c_condensing_and_post_equal_their_casadi_references(n8):
    """The generated C of the phases (``<P>_rti_condense``: condensing, Cholesky, R^-1, M;
    ``<P>_rti_post``: plan update / fallback) against the all-CasADi graphs of the same
    math (``prep_fn`` with its unrolled SX Cholesky, ``post_fn``) along a saturating loop
    with a reference step: equal to rounding (1e-12 relative per block of ``pd``)."""
    from optctl.mpc.nonlinear import nmpc_cylinder_trajectory

    nm, law, _ = n8
    Y, R = nmpc_cylinder_trajectory(law, steps=60, seed=4, step_m=0.02)
    s = law.initial_state()
    keys = list(law.off)
    for k in range(len(Y)):
        a, b = law.prepare(s, Y[k], R[k]), law.prepare_reference(s, Y[k], R[k])
        for i, key in enumerate(keys):
            o, e = law.off[key], (law.off[keys[i + 1]] if i + 1 < len(keys) else law.npd)
            np.testing.assert_allclose(a[o:e], b[o:e], rtol=0, atol=1e-12 * max(1.0, np.abs(b[o:e]).max()),
                                       err_msg=f"step {k}: {key}")
        for x_, y_ in zip(law.feedback(s, Y[k], a), law.feedback_reference(s, Y[k], a)):
            np.testing.assert_allclose(x_, y_, rtol=1e-12, atol=1e-12)
        _, s, _ = law.step(s, Y[k], R[k])


@needs_cc
def test_condensed_step_equals_the_sparse_rti_qp(n8):
    """At instances of a saturating closed loop (active valve bounds), the dense law's step
    (preparation + feedback QP + plan update) equals the sparse Gauss-Newton QP of
    ``qp_fn`` solved by quadprog (a different, dense Goldfarb-Idnani solver) to 1e-7."""
    quadprog = pytest.importorskip("quadprog")
    from optctl.mpc.nonlinear import nmpc_cylinder_trajectory

    nm, law, _ = n8
    Y, R = nmpc_cylinder_trajectory(law, steps=60, seed=1)
    s = law.initial_state()
    n_act = 0
    sl = nm._sl
    for k in range(len(Y)):
        valid = s[sl["valid"]] > 0.5
        u, s_new, info = law.step(s, Y[k], R[k])
        if k % 6 == 3 and valid and info.status == Status.OK:
            wbar, _ = nm.shift(s[sl["w"]], s[sl["lam"]], Y[k][4])
            par = nm._par(Y[k], R[k], s[sl["u_prev"]])
            Hu, g, A, lo, hi, _ = (np.asarray(v.full() if hasattr(v, "full") else v, float)
                                   for v in nm.qp_fn(wbar, par))
            H = Hu + Hu.T - np.diag(np.diag(Hu))
            lo, hi, g = lo.ravel(), hi.ravel(), g.ravel()
            eq = lo == hi
            fin_lo, fin_hi = (~eq) & np.isfinite(lo), (~eq) & np.isfinite(hi)
            Cm = np.vstack([A[eq], A[fin_lo], -A[fin_hi]]).T
            b = np.r_[lo[eq], lo[fin_lo], -hi[fin_hi]]
            dw = quadprog.solve_qp(H, -g, Cm, b, int(eq.sum()))[0]
            np.testing.assert_allclose(s_new[sl["w"]], wbar + dw, rtol=0, atol=1e-7)
            n_act += int(np.count_nonzero(s_new[sl["lam"]]))
        s = s_new
    assert n_act > 0  # compared instances with active bounds


def test_dense_equals_qrqp_law_along_recorded_closed_loops(n20):
    """New vs old (the former ``nmpc_rti``, qrqp on the sparse KKT) on the target's
    recorded closed loops (N = 20, 200 steps: the valve-saturating 100 mm / 3 Hz sine,
    seed 0; the same with a 20 mm step entering the preview, seed 2).

    Tolerance: both solve the same Gauss-Newton QP by an exact active-set method; per
    step each is within 2.6e-8 (new) / 2.0e-8 (old) of quadprog on the sparse QP (scaled
    plan units, measured on the 200 steps of the step run: stopping tolerances and the
    rounding of a sparse QR vs the condensed Cholesky of an ill-conditioned KKT, whose
    pressure nodes are sensitive to the valve). The replay carries each law's own plan
    (its next linearisation point), so these differences accumulate in the plan tail:
    measured max |du_0| = 5.8e-8 / 2.7e-7 (normalised valve) and plan 1.6e-6 / 1.3e-5
    (scaled, in the last inputs) on the sine / the step run; closed loops 7.5e-11 /
    3.1e-10 m apart. Bounds: 1e-6 on u (1e-6 of the valve range; 10x below the 1e-5 the
    qrqp law is held to against OSQP), 1e-4 on the plan (scaled), 1e-8 m on the closed
    loop, identical statuses."""
    from optctl.mpc.nonlinear import nmpc_cylinder_trajectory

    nm, new, old = n20
    for seed, step_m in ((0, 0.0), (2, 0.02)):
        Y, R = nmpc_cylinder_trajectory(old, steps=200, seed=seed, step_m=step_m)
        Uo, So, Do, Xo = _replay(old, Y, R)
        Un, Sn, Dn, Xn = _replay(new, Y, R)
        assert np.all(So == Status.OK) and np.array_equal(Sn, So)
        assert np.abs(Uo).max() == pytest.approx(1.0)  # the valve saturates
        assert np.abs(Un - Uo).max() < 1e-6
        assert np.abs(Xn[:, nm._sl["w"]] - Xo[:, nm._sl["w"]]).max() < 1e-4
        np.testing.assert_allclose(Dn[:, 1], Do[:, 1], rtol=1e-5)  # nlp cost at the linearisation point
        assert Dn[:, 0].max() < new.cap  # never at the cap
        Y2, _ = nmpc_cylinder_trajectory(new, steps=200, seed=seed, step_m=step_m)
        assert np.abs(Y2[:, 0] - Y[:, 0]).max() < 1e-8  # [m]


def test_stress_run_stays_below_the_cap_without_fallbacks(n20):
    """The saturating stress run (square wave through the stroke bound, +4 kN load step;
    ``nmpc_stress_trajectory``, N = 20, 1200 steps, seed 0): every step solved (status OK,
    no fallback), the valve saturated on most steps and the stroke bound reached, at most
    52 iterations measured -- the default cap (100) leaves about 2x."""
    from optctl.mpc.nonlinear import nmpc_stress_trajectory

    nm, new, _ = n20
    Y, R = nmpc_stress_trajectory(new, steps=1200, seed=0)
    U, S, D, _ = _replay(new, Y, R)
    assert np.all(S == Status.OK) and np.all(D[:, 2] == 0)
    assert np.mean(np.abs(U) >= 0.999 * nm.u_max) > 0.5
    assert Y[:, 0].max() > nm.ubw[nm._ix[1]] * nm.sx[0] - 1e-3  # [m] at the stroke bound
    assert D[:, 0].max() <= 60 and new.cap >= 1.9 * D[:, 0].max()


def test_iteration_cap_and_infeasible_qp_fall_back_like_the_qrqp_law(n8):
    """Cap 1 on a saturating loop: capped steps return FALLBACK, diag[2] = 2 and the
    shifted plan's command; an infeasible QP (piston 1 mm from the stroke end moving out
    at 2 m/s) gives FALLBACK, diag[2] = -1 and the qrqp law's fallback command and plan."""
    from optctl.codegen.nmpc_dense import DenseRTILaw
    from optctl.mpc.nonlinear import nmpc_cylinder_trajectory

    nm, law, old = n8
    capped = DenseRTILaw(nm, cap=1, name="nmpc_rti8_cap1")
    Y, R = nmpc_cylinder_trajectory(law, steps=80, seed=0, step_m=0.02)
    s = capped.initial_state()
    n_cap = 0
    for k in range(len(Y)):
        wbar = nm.shift(s[nm._sl["w"]], s[nm._sl["lam"]], Y[k][4])[0] if s[nm._sl["valid"]] > 0.5 else None
        u, s_new, info = capped.step(s, Y[k], R[k])
        assert np.isfinite(u[0]) and abs(u[0]) <= nm.u_max
        if info.diag[2] == 2:
            n_cap += 1
            assert info.status == Status.FALLBACK and info.diag[0] == 1
            if wbar is not None and s[nm._sl["fails"]] + 1 < nm.N:
                assert u[0] == pytest.approx(np.clip(wbar[nm._iu[0]], -nm.u_max, nm.u_max), abs=1e-12)
        s = s_new
    assert n_cap >= 3
    x0 = np.array([0.25, 0.0, *Y[0][2:4]])
    y_bad = np.r_[nm.cyl.stroke_m - 0.001, 2.0, x0[2:], Y[0][4]]
    r = np.full(nm.N + 1, 0.25)
    s_run = _replay(law, Y[:20], R[:20])[3][-1]
    for s in (law.initial_state(), s_run):
        u, sn, info = law.step(s, y_bad, r)
        uo, so, io = old.step(s, y_bad, r)
        assert info.status == io.status == Status.FALLBACK and info.diag[2] == -1
        assert u[0] == pytest.approx(uo[0], abs=1e-12)
        for key in ("u_prev", "valid", "fails", "k"):
            assert sn[nm._sl[key]] == so[nm._sl[key]]
        np.testing.assert_allclose(sn[nm._sl["w"]], so[nm._sl["w"]], rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None or shutil.which("nm") is None,
                    reason="needs gcc, make and nm")
def test_package_replays_through_step_and_split_api(n8, tmp_path, monkeypatch):
    """N = 8 package (-O0): ``make test`` replays the Python form through ``<P>_step``
    (recorded tolerance 1e-9 x scale), its threaded form, and ``test_rti_<P>``:
    ``<P>_prepare`` + ``<P>_feedback`` equal to ``<P>_step`` bit for bit and to the
    recording, stale/absent preparation and NaN rejected. Embeddable: no heap/stdio,
    every symbol prefixed, no writable data. The trajectory includes capped steps."""
    from optctl.codegen import package as pkg
    from optctl.codegen.nmpc_dense import DenseRTILaw
    from optctl.mpc.nonlinear import nmpc_cylinder_trajectory

    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path / "cache"))
    nm, full, _ = n8
    law = DenseRTILaw(nm, cap=8, name="nmpc_rti8")  # the cold start needs 9: a mix of capped / solved steps
    Y, R = nmpc_cylinder_trajectory(full, steps=60, seed=0, step_m=0.02)
    tr = pkg.record_trajectory(law, Y, R)
    assert (tr["diag"][:, 2] == 2).sum() >= 10 and (tr["status"] == int(Status.OK)).sum() >= 10
    d = pkg.generate_package(law, tmp_path / "pkg", trajectory=(Y, R))
    r = subprocess.run(["make", "-s", "-j2", "-C", str(d), "test", "OPT=-O0"], capture_output=True, text=True,
                       timeout=900)
    out = r.stdout + r.stderr
    assert r.returncode == 0 and out.count("PASS") == 2 and "split == step == recording" in out, out[-3000:]
    lib = str(d / "libnmpc_rti8.a")
    undef = set(subprocess.run(["nm", "-u", lib], capture_output=True, text=True).stdout.split())
    assert not (undef & {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "puts", "fopen"})
    defined = subprocess.run(["nm", "-g", "--defined-only", lib], capture_output=True, text=True).stdout
    syms = [ln.split()[-1] for ln in defined.splitlines() if len(ln.split()) == 3]
    assert {"nmpc_rti8_prepare", "nmpc_rti8_feedback", "nmpc_rti8_step"} <= set(syms)
    assert all(s.startswith("nmpc_rti8_") for s in syms), syms
    writable = subprocess.run(["nm", lib], capture_output=True, text=True).stdout
    assert not [ln for ln in writable.splitlines() if len(ln.split()) == 3 and ln.split()[1] in "bBdD"]


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make")
def test_bench_peers_nmpc_rows_carry_the_split_phases(tmp_path, monkeypatch):
    """``optctl bench peers`` nmpc-saturating (12 steps, -O0, no timing asserted): the
    split slot's command equals the step's bit for bit, its phases are reported
    (feedback <= total), and the old qrqp package, a labelled peer, gives the same
    commands within the equivalence tolerance (1e-6)."""
    import json

    from optctl.bench.peers import ROW_KEYS, main

    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "peers.json"
    assert main(["--problems", "nmpc-saturating", "--steps", "12", "--pkg-opt=-O0", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert rows and all(r["problem"] == "nmpc-saturating" and set(ROW_KEYS) <= set(r) for r in rows)
    timed = [r for r in rows if r["peer_median_us"] is not None]
    old = [r for r in timed if "nmpc_rti_qrqp" in r["peer"]]
    assert len(old) == 1 and old[0]["peer_failures"] == 0 and old[0]["max_abs_u_diff"] < 1e-6
    r = old[0]
    assert r["optctl"] == "nmpc_rti_step" and r["optctl_split_max_abs_u_diff"] == 0.0
    assert r["optctl_split_failures"] == 0
    assert 0 < r["optctl_feedback_median_us"] < r["optctl_total_split_median_us"]
    assert r["optctl_prepare_median_us"] > 0
