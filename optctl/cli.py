"""The ``optctl`` command line.

Subcommands::

    optctl list                                  experiments, one per line: name, description
    optctl run NAME [--out DIR] [--duration S] [--seed N] [--backend casadi|c]
                    [--rig FILE] [--retune] [--tune-budget N] [--force] [--quiet] [--no-plots] [--debug]
    optctl run NAME --campaign DIR --sample I [--out DIR]   one campaign sample alone
    optctl sweep NAME --samples N --out DIR [--rig FILE] [--vary SPEC]... [--duration S]
                    [--seed N] [--workers K | --scheduler ADDRESS] [--gains FILE.json]
                    [--tune-budget N] [--resume]    Monte Carlo campaign on Dask (optctl.campaign)
    optctl tune NAME CONTROLLER [--rig FILE] [--duration S] [--seed N] [--workers K | --scheduler ADDRESS]
                    [--budget N] [--out GAINS.json]  one controller's recorded tuning, batches on Dask
    optctl rig check FILE [--speed-m-s V]        what an engineer checks before running a rig
    optctl bench NAME [ARGS...] | --list         benchmark scripts (timing goals live there)
    optctl codegen NAME --out DIR [--rig FILE] [--gains FILE.json] [--force] | --list
                                                 embedded C packages

``NAME`` of ``run`` and ``codegen`` may also be ``module:factory``: ``module`` is
imported (from ``sys.path``, e.g. ``PYTHONPATH``) and ``factory()`` called; for
``run`` it returns an :class:`optctl.runner.Experiment`, for ``codegen`` a target as
:mod:`optctl.codegen.targets` registers them (a :class:`~optctl.codegen.targets.Target`
or a tuple ``(description, law_factory[, trajectory_maker])``) or a
:class:`~optctl.protocol.CasadiLaw`. Installed packages add experiments through the
entry-point group ``optctl.experiments``.

Every option is validated before any work (an error is one line stating the accepted
range, exit 2): ``--duration`` finite within the experiment's
``[min_duration_s, max_duration_s]``, ``--seed`` an integer in ``[0, 2**32)``, ``--out``
a folder that can be created (not a file, not a folder holding another run unless
``--force``), ``--rig`` a valid rig file that fits the experiment, ``--gains`` a JSON
object of finite numbers. A run folder is published atomically (complete or absent,
see :mod:`optctl.runner`).

Exit codes: 0 success; 1 a run, benchmark or rig check failed, or an internal error
(one line; the traceback with ``--debug`` or ``OPTCTL_DEBUG=1``); 2 usage error
(unknown name, bad option or file); 130 interrupted (Ctrl-C; no partial run folder).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import signal
import sys
import traceback
from pathlib import Path
from typing import Any, NoReturn

from optctl.exceptions import ConfigError, ExperimentError, OptctlError

__all__ = ["main", "build_parser", "load_gains", "MAX_SPEED_M_S"]

#: Largest platform speed ``optctl rig check --speed-m-s`` accepts [m/s].
MAX_SPEED_M_S = 10.0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (exit 2)."""

    def error(self, message: str) -> NoReturn:
        msg = " ".join(message.split())
        if msg.endswith("expected one argument"):
            msg += " (a value starting with '-' is written --option=VALUE)"
        self.exit(2, f"{self.prog}: error: {msg} (see {self.prog} --help)\n")


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return v


def _duration(text: str) -> float:
    v = _finite_float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0 s, got {text}")
    return v


def _seed(text: str) -> int:
    from optctl.runner import SEED_LIMIT

    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be an integer in [0, 2**32) = 0 .. {SEED_LIMIT - 1}, got {text!r}") from None
    if not 0 <= v < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**32) = 0 .. {SEED_LIMIT - 1}, got {text}")
    return v


def _speed(text: str) -> float:
    v = _finite_float(text)
    if not 0 < v <= MAX_SPEED_M_S:
        raise argparse.ArgumentTypeError(f"must be in (0, {MAX_SPEED_M_S:g}] m/s, got {text}")
    return v


def _add_debug(p: argparse.ArgumentParser) -> None:
    p.add_argument("--debug", action="store_true",
                   help="print the traceback of an internal error (also OPTCTL_DEBUG=1)")


def _sample_index(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a sample index (integer >= 0), got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a sample index (integer >= 0), got {text}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return v


def _add_sweep_parser(sub) -> None:
    s = sub.add_parser("sweep", help="Monte Carlo campaign of an experiment on Dask",
                       description="Run an experiment over N sampled plants and noise seeds on dask.distributed "
                       "(a local cluster of processes by default) and write DIR/samples.csv, summary.json and "
                       "report.md with plots; sample i depends on (--seed, i) only.")
    s.add_argument("name", help="experiment name (see `optctl list`) or module:factory")
    s.add_argument("--rig", type=Path, default=None, metavar="FILE", help="nominal rig (TOML; default built-in)")
    s.add_argument("--samples", type=_positive_int, required=True, metavar="N", help="number of samples")
    s.add_argument("--vary", action="append", default=None, metavar="SPEC",
                   help="section.key=DIST, repeatable: *0.5..1.2 (x nominal), +0..300 (+ nominal), A..B (value), "
                   "normal(M,SD), loguniform(A,B); default: the experiment's uncertainty set; --vary none: "
                   "only the noise seed")
    s.add_argument("--duration", type=_duration, default=None, help="simulated time of every sample [s]")
    s.add_argument("--seed", type=_seed, default=0, help="campaign seed, 0 <= N < 2**32 (default 0)")
    w = s.add_mutually_exclusive_group()
    w.add_argument("--workers", type=_positive_int, default=None, metavar="K",
                   help="local worker processes (default: the number of cores)")
    w.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask cluster, e.g. tcp://host:8786")
    s.add_argument("--gains", type=Path, default=None, metavar="FILE.json",
                   help="fixed gains {controller: {gain: value}} instead of tuning the nominal rig")
    s.add_argument("--tune-budget", type=_positive_int, default=None, metavar="N",
                   help="cap each of the nominal rig's gain searches at N evaluations")
    s.add_argument("--resume", action="store_true", help="continue the interrupted campaign in --out")
    s.add_argument("--out", type=Path, required=True, metavar="DIR", help="campaign folder")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--no-plots", action="store_true", help="skip report.md and its plots")
    _add_debug(s)


def _add_tune_parser(sub) -> None:
    t = sub.add_parser("tune", help="run an experiment's recorded tuning of one controller (batches on Dask)",
                       description="Run the experiment's recorded tuning procedure for CONTROLLER on the rig, "
                       "its candidate evaluations as batches on dask.distributed (a local cluster by default; "
                       "--workers 1: in this process); write the experiment's tuning cache entry (what "
                       "`optctl run NAME --rig FILE` then uses) and, with --out, the gains as a JSON object "
                       "{gain: value} (what `optctl codegen --gains` reads). Same gains whatever the workers. "
                       "An experiment tuned by the shared policy (optctl.tuning_policy, e.g. seed003/seed004) "
                       "runs its search here and its simulations on the workers; it has no cache entry.")
    t.add_argument("name", help="experiment name (see `optctl list`) or module:factory")
    t.add_argument("controller", help="the controller to tune (e.g. cascade-dob, p-ff, pid)")
    t.add_argument("--rig", type=Path, default=None, metavar="FILE", help="rig (TOML; default built-in)")
    t.add_argument("--duration", type=_duration, default=None,
                   help="the run length the gains are for [s] (default: the experiment's, as `optctl run`)")
    t.add_argument("--seed", type=_seed, default=0, help="run seed, 0 <= N < 2**32 (default 0, as `optctl run`)")
    w = t.add_mutually_exclusive_group()
    w.add_argument("--workers", type=_positive_int, default=None, metavar="K",
                   help="local worker processes (default: the number of cores; 1: in this process)")
    w.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="evaluate on an existing Dask cluster, e.g. tcp://host:8786")
    t.add_argument("--budget", type=_positive_int, default=None, metavar="N",
                   help="cap the search at N distinct evaluations (cached apart from the full procedure)")
    t.add_argument("--out", type=Path, default=None, metavar="GAINS.json", help="write the gains file here")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_debug(t)


def _cmd_tune(args: argparse.Namespace) -> int:
    from optctl.campaign.tune import check_controller_name, tune_controller

    check_controller_name(args.controller)
    if args.out is not None and args.out.is_dir():
        raise ConfigError(f"--out {args.out}: is a folder; give a file name (gains.json)")
    res = tune_controller(args.name, args.controller, rig=_load_rig(args.rig), duration_s=args.duration,
                          seed=args.seed, budget=args.budget, workers=args.workers, scheduler=args.scheduler,
                          out=args.out, progress=not args.quiet)
    print(f"{args.name} / {args.controller}: {res.evaluations} evaluations on {res.workers} worker(s), "
          f"{res.wall_s:.1f} s; cost {res.cost:.6g}")
    print("gains: " + json.dumps(res.gains))
    if res.record.get("robust_ok") is not None:  # the tuning policy (optctl.tuning_policy.tune)
        print(f"robust_ok: {res.record.get('robust_ok')}, {res.record.get('simulations')} simulations (tuning policy"
              + ("; the experiment tunes on every run)" if res.cache_file is None else ")"))
    if res.cache_file is not None:
        print(f"cache entry: {res.cache_file}")
    if res.out is not None:
        print(f"wrote {res.out}")
    return 0


def _read_gains_file(path: Path) -> dict:
    import json

    try:
        g = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--gains {path}: cannot read a JSON object ({exc})") from None
    if not isinstance(g, dict) or not all(isinstance(v, dict) for v in g.values()):
        raise ConfigError(f"--gains {path}: expected {{controller: {{gain: number}}}}")
    for c, gs in g.items():
        for k, v in gs.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"--gains {path}: {c}.{k} = {v!r} is not a finite number")
    return g


def _cmd_sweep(args: argparse.Namespace) -> int:
    from optctl.campaign import run_campaign

    vary = None if args.vary is None else ([] if args.vary == ["none"] else args.vary)
    gains = None if args.gains is None else _read_gains_file(args.gains)
    try:
        res = run_campaign(args.name, args.out, samples=args.samples, rig=_load_rig(args.rig), vary=vary,
                           duration_s=args.duration, seed=args.seed, workers=args.workers,
                           scheduler=args.scheduler, resume=args.resume, gains=gains, tune_budget=args.tune_budget,
                           progress=not args.quiet, report=not args.no_plots)
    except KeyboardInterrupt:
        print(f"optctl sweep: interrupted; the finished samples are in {args.out}/samples/ "
              "(continue with the same command and --resume)", file=sys.stderr)
        return 130
    n_ok = len(res.records) - res.failed
    print(f"{len(res.records)} samples ({n_ok} ran, {res.failed} failed; {res.ran} this call, "
          f"{res.wall_s:.1f} s)")
    print(f"wrote {res.out_dir}/: samples.csv, summary.json" + ("" if args.no_plots else ", report.md, plots/"))
    return 0


def _cmd_run_sample(args: argparse.Namespace) -> int:
    from optctl.campaign import load_spec, sample_result
    from optctl.runner import check_output_dir, resolve_experiment, write_run_folder

    if args.campaign is None or args.sample is None:
        raise ConfigError("--sample I and --campaign DIR go together: give both (the folder of optctl sweep --out)")
    spec, _ = load_spec(args.campaign)
    exp = resolve_experiment(args.name)
    if spec.experiment not in (exp.name, args.name):
        raise ConfigError(f"--campaign {args.campaign} is a campaign of {spec.experiment}, not {args.name}")
    if args.sample >= spec.samples:
        raise ConfigError(f"--sample must be < {spec.samples} (the campaign's samples), got {args.sample}")
    rig = _load_rig(args.rig)
    if rig is not None and rig.content_hash != spec.rig_hash:
        raise ConfigError(f"--rig {args.rig} is not the campaign's nominal rig ({spec.rig_name}); drop --rig")
    if args.out is not None:
        check_output_dir(args.out, args.force)
    from optctl.campaign import code_digest

    if spec.code is not None and spec.code != code_digest():
        print(f"note: this optctl's code (digest {code_digest()}) is not the one that ran the campaign "
              f"({spec.code}): the numbers may differ from its table", file=sys.stderr)
    res, noise_seed, values = sample_result(spec, args.sample, exp)
    print(f"sample {args.sample}: noise seed {noise_seed}"
          + "".join(f", {k} = {v!r}" for k, v in values.items()))
    print(res.table())
    if args.out is not None:
        write_run_folder(res, exp, args.out, plot=not args.no_plots, force=args.force)
        print(f"\nwrote {args.out}/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="optctl",
        description="Optimisation-based control of hydraulic parallel manipulators: "
        "run the scripted experiments, check a rig, benchmarks and C code generation.",
    )
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    sub.add_parser("list", help="list experiments (name, then a short description)",
                   description="Print one experiment per line: its name, then a short description.")
    r = sub.add_parser("run", help="run an experiment", description="Run an experiment, print the "
                       "comparison table and write metrics.json, timeseries.npz, settings.json, PNG plots, "
                       "report.md and manifest.json into a run folder published atomically.")
    r.add_argument("name", help="experiment name (see `optctl list`) or module:factory")
    r.add_argument("--out", type=Path, default=None, help="output folder (default: runs/NAME)")
    r.add_argument("--duration", type=_duration, default=None,
                   help="simulated time [s] (default: the experiment's; at least its min_duration_s, "
                   "at most 3600 s)")
    r.add_argument("--seed", type=_seed, default=0,
                   help="random seed of noise and disturbances, 0 <= N < 2**32 (default 0)")
    r.add_argument("--rig", type=Path, default=None, metavar="FILE",
                   help="run on this rig (TOML, or a built-in rig's name) instead of the built-in one; "
                        "see `optctl rig check`")
    r.add_argument("--retune", action="store_true", help="re-run the tuning procedure (ignore cached gains)")
    r.add_argument("--tune-budget", type=int, default=None, metavar="N",
                   help="cap each tuning search at N evaluations (a quick look on a new rig; cached apart "
                   "from the full procedure's gains)")
    r.add_argument("--tune-workers", type=_positive_int, default=1, metavar="K",
                   help="evaluate the tuning searches' candidates on K local Dask worker processes "
                   "(optctl.campaign.engine_tuning; same gains; default 1: in this process)")
    r.add_argument("--campaign", type=Path, default=None, metavar="DIR",
                   help="with --sample: the campaign folder (optctl sweep --out DIR) whose sample to rerun")
    r.add_argument("--sample", type=_sample_index, default=None, metavar="I",
                   help="rerun sample I of --campaign DIR alone (its plant, noise seed and gains)")
    r.add_argument("--force", action="store_true", help="replace an --out folder holding a previous run")
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.add_argument("--backend", choices=("casadi", "c"), default="casadi",
                   help="run the CasADi laws as CasADi functions (default; fused compiled loop) or as "
                   "their generated embedded C packages (software in the loop)")
    _add_debug(r)
    _add_sweep_parser(sub)
    _add_tune_parser(sub)
    g = sub.add_parser("rig", help="rig files: check one",
                       description="Work with rig description files (TOML).")
    gsub = g.add_subparsers(dest="rig_cmd", metavar="ACTION", parser_class=_Parser)
    gsub.required = True
    gc = gsub.add_parser("check", help="print a rig's check report",
                         description="Load a rig file and print what to check before running it: leg "
                         "lengths and stroke margins, static loads, hydraulic natural frequencies, workspace "
                         "conditioning, valve flow needed vs rated. Exit 0 if the rig can work, 1 if not, "
                         "2 for a bad file.")
    gc.add_argument("file", type=Path, help="rig TOML file")
    gc.add_argument("--speed-m-s", type=_speed, default=None, metavar="V",
                    help=f"platform speed [m/s] for the valve-flow check, 0 < V <= {MAX_SPEED_M_S:g}")
    _add_debug(gc)
    b = sub.add_parser("bench", help="run a benchmark script", description="Run a benchmark "
                       "(timings are reported, never asserted).")
    b.add_argument("name", nargs="?", help="benchmark name (see --list)")
    b.add_argument("--list", action="store_true", help="list the benchmarks")
    b.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark")
    c = sub.add_parser("codegen", help="generate an embedded C package",
                       description="Generate a self-contained C99 package for a law, estimator, allocator or MPC.")
    c.add_argument("name", nargs="?", help="target name (see --list) or module:factory")
    c.add_argument("--out", type=Path, default=None, help="output folder")
    c.add_argument("--rig", type=Path, default=None, metavar="FILE", help="generate for this rig (TOML)")
    c.add_argument("--gains", type=Path, default=None, metavar="FILE.json",
                   help="law parameters: a JSON object {parameter name: finite number}")
    c.add_argument("--force", action="store_true", help="replace an --out folder holding a generated package")
    c.add_argument("--list", action="store_true", help="list generatable targets")
    _add_debug(c)
    f = sub.add_parser("fmu", help="export a controller or the simulated rig as an FMI co-simulation FMU",
                       description="Build an FMI 2.0/3.0 co-simulation FMU of a codegen target (from its "
                       "generated C package) or, with NAME = plant, of the simulated rig (docs/fmu.md).")
    f.add_argument("name", help="codegen target (optctl codegen --list) or 'plant'")
    f.add_argument("--out", type=Path, required=True, metavar="FILE.fmu", help="the FMU file to write")
    f.add_argument("--rig", type=Path, default=None, metavar="FILE", help="build for this rig (TOML)")
    f.add_argument("--gains", type=Path, default=None, metavar="FILE.json",
                   help="law parameters: a JSON object {parameter name: finite number}")
    f.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default 2)")
    _add_debug(f)
    return p


def _cmd_list() -> int:
    from optctl.runner import registry

    for name, exp in sorted(registry().items()):
        print(f"{name}  {exp.description}")
    return 0


def _load_rig(path: Path | None) -> Any:
    if path is None:
        return None
    from optctl.rig import BUILTIN_RIGS, Rig

    if not Path(path).exists() and str(path) in BUILTIN_RIGS:
        return Rig.builtin(str(path))  # a built-in rig by name (a file of that name wins)
    return Rig.from_toml(path)


def _cmd_run(args: argparse.Namespace) -> int:
    from optctl.runner import check_output_dir, resolve_experiment, run_experiment, validate_run_options

    if args.sample is not None or args.campaign is not None:
        return _cmd_run_sample(args)
    exp = resolve_experiment(args.name)  # usage errors before any work
    rig = _load_rig(args.rig)
    dur, _ = validate_run_options(exp, args.duration, args.seed, args.backend, rig, args.retune, args.tune_budget)
    out = args.out if args.out is not None else Path("runs") / exp.name
    check_output_dir(out, args.force)
    from contextlib import nullcontext

    tw = nullcontext()
    if args.tune_workers != 1:
        from optctl.campaign.tune import engine_tuning

        tw = engine_tuning(exp.name if ":" not in args.name else args.name, rig=rig, duration_s=dur, seed=args.seed,
                           retune=args.retune, tune_budget=args.tune_budget, workers=args.tune_workers, exp=exp)
    with tw:
        res = run_experiment(
            exp, out, duration_s=args.duration, seed=args.seed, progress=not args.quiet,
            plot=not args.no_plots, backend=args.backend, rig=rig, retune=args.retune, force=args.force,
            tune_budget=args.tune_budget,
        )
    print(res.table())
    print(f"\nwrote {out}/: metrics.json, timeseries.npz, report.md, manifest.json"
          + ("" if args.no_plots else " and plots"))
    return 0


def _cmd_rig(args: argparse.Namespace) -> int:
    rig = _load_rig(args.file)
    chk = rig.check() if args.speed_m_s is None else rig.check(speed_m_s=args.speed_m_s)
    print(str(chk))
    return 0 if chk.ok else 1


def _cmd_bench(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from optctl.bench import benchmarks

    bm = benchmarks()
    if args.list or not args.name:
        for name, mod in bm.items():
            print(f"{name}  {getattr(mod, 'DESCRIPTION', '')}")
        return 0 if args.list else 2
    if args.name not in bm:
        print(f"optctl bench: unknown benchmark {args.name!r}; known: {', '.join(bm)}", file=sys.stderr)
        return 2
    return int(bm[args.name].main(list(args.args)) or 0)


def _finite_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_gains(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read ``--gains FILE.json``: a JSON object ``{parameter name: finite number}``.

    Raises
    ------
    ConfigError
        One line naming the file (and the key) when it cannot be read, is not JSON,
        not an object, or holds a non-finite or non-numeric value.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise ConfigError(f"--gains {p}: is a folder; give a JSON file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"--gains {p}: not UTF-8 text; give a JSON file") from None
    except OSError as exc:
        raise ConfigError(f"--gains {p}: cannot read it ({exc.strerror})") from None

    def no_constants(name: str) -> float:
        raise ValueError(f"{name} is not a finite number")

    try:
        obj = json.loads(text, parse_constant=no_constants)
    except ValueError as exc:
        raise ConfigError(f"--gains {p}: not valid JSON ({' '.join(str(exc).split())})") from None
    if not isinstance(obj, dict) or not obj:
        raise ConfigError(f"--gains {p}: must be a non-empty JSON object {{\"name\": number, ...}}")
    for k, v in obj.items():
        if not _finite_number(v):
            raise ConfigError(f"--gains {p}: key {k!r} must be a finite number, got {json.dumps(v)}")
    return obj


def _is_package_dir(path: Path) -> bool:
    """``path`` holds a package written by ``optctl codegen`` (a manifest JSON listing its files)."""
    for mf in path.glob("*.json"):
        try:
            files = json.loads(mf.read_text()).get("files")
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(files, list) and files and (path / "Makefile").is_file():
            return True
    return False


def _codegen_custom(spec: str, out: Path, rig: Any, gains: dict | None) -> Path:
    """Generate the package of a ``module:factory`` codegen target into ``out``."""
    from optctl.codegen import package
    from optctl.protocol import CasadiLaw
    from optctl.runner import load_factory

    factory = load_factory(spec)
    kw = {}
    if rig is not None:
        try:
            takes_rig = "rig" in inspect.signature(factory).parameters
        except (TypeError, ValueError):
            takes_rig = False
        if not takes_rig:
            raise ConfigError(f"codegen target {spec} does not take --rig (its factory has no 'rig' argument)")
        kw["rig"] = rig
    try:
        target = factory(**kw) if callable(factory) and not isinstance(factory, CasadiLaw) else factory
        traj = None
        if isinstance(target, CasadiLaw):
            law = target
        elif isinstance(target, tuple) and len(target) in (2, 3) and callable(target[1]):
            law = target[1]()
            traj = target[2] if len(target) == 3 else None
        else:
            raise ConfigError(
                f"{spec}() returned a {type(target).__name__}; it must return a CasadiLaw or a codegen "
                "target (description, law_factory[, trajectory_maker]) as optctl.codegen.targets registers"
            )
    except OptctlError:
        raise
    except Exception as exc:  # noqa: BLE001 - user code: one line
        raise ConfigError(f"{spec}() raised {type(exc).__name__}: {' '.join(str(exc).split())}") from exc
    if not isinstance(law, CasadiLaw):
        raise ConfigError(f"the law factory of {spec} returned a {type(law).__name__}, not a CasadiLaw")
    if gains:
        law = _with_gains(law, gains, spec)
    if traj is None:
        traj, tid = package.synthetic_trajectory, "synthetic:200:0"
    else:
        tid = f"user:{spec}"
    return package.generate_package(law, out, trajectory=traj, trajectory_id=tid)


def _with_gains(law: Any, gains: dict, where: str) -> Any:
    from optctl.rig import apply_gains

    return apply_gains(law, gains, what=f"--gains for {where}")


def _check_target_rig(name: str, rig: Any) -> None:
    """Refuse, before any work, a rig the codegen target ``name`` cannot take."""
    from optctl.codegen import targets as tg

    if not hasattr(tg, "rig_legs"):
        return
    reg = tg.targets()
    if name not in reg:  # the fixed QP benchmarks
        raise ConfigError(f"codegen target {name} is a fixed QP benchmark and takes no --rig")
    need = tg.rig_legs(name)
    if need is None:
        takes = ", ".join(sorted(tg.rig_legs())) or "none"
        raise ConfigError(f"codegen target {name} is tied to its own rig and takes no --rig; targets that do: {takes}")
    if need != rig.n_legs:
        raise ConfigError(f"codegen target {name} needs a {need}-leg rig; rig {rig.name!r} ({rig.source}) "
                          f"has {rig.n_legs} legs")


def _cmd_codegen(args: argparse.Namespace) -> int:
    from optctl.codegen import package
    from optctl.runner import check_output_dir, clean_stale_siblings, publish_folder

    if args.list:
        for name, desc in package.list_targets():
            print(f"{name}  {desc}")
        return 0
    if not args.name or args.out is None:
        print("optctl codegen: error: give NAME and --out DIR (or --list)", file=sys.stderr)
        return 2
    custom = ":" in args.name
    if not custom:
        names = [n for n, _ in package.list_targets()]
        if args.name not in names:
            print(f"optctl codegen: error: unknown target {args.name!r}; known: {', '.join(names)} "
                  "(or module:factory for your own)", file=sys.stderr)
            return 2
    out = check_output_dir(args.out, args.force, is_ours=_is_package_dir, what="a generated package")
    gains = load_gains(args.gains) if args.gains is not None else None
    rig = _load_rig(args.rig)
    kw: dict[str, Any] = {}
    if not custom:
        if rig is not None:
            kw["rig"] = rig
        if gains is not None:
            kw["gains"] = gains
        if kw:
            params = inspect.signature(package.generate).parameters
            missing = [k for k in kw if k not in params]
            if missing:
                raise ConfigError(f"optctl codegen of this version does not take --{missing[0]} yet")
        if rig is not None:
            _check_target_rig(args.name, rig)
    import tempfile

    from optctl.fsutil import TMP_MARK

    clean_stale_siblings(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}{TMP_MARK}{os.getpid()}.", dir=out.parent))
    try:
        if custom:
            _codegen_custom(args.name, tmp, rig, gains)
        else:
            package.generate(args.name, tmp, **kw)
        publish_folder(tmp, out, force=args.force)
    except BaseException:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"wrote {out}")
    return 0


def _cmd_fmu(args: argparse.Namespace) -> int:
    from optctl.codegen import package

    if args.out.suffix.lower() != ".fmu":
        print(f"optctl fmu: error: --out {args.out}: give a file name ending in .fmu", file=sys.stderr)
        return 2
    if args.out.is_dir():
        print(f"optctl fmu: error: --out {args.out} is a folder; give a file name ending in .fmu", file=sys.stderr)
        return 2
    rig = _load_rig(args.rig)
    if args.name == "plant":
        if args.gains is not None:
            print("optctl fmu: error: --gains is for a controller FMU, not the plant", file=sys.stderr)
            return 2
        from optctl.fmi import build_plant_fmu

        build_plant_fmu(args.out, rig=rig, fmi=args.fmi)
    else:
        names = [n for n, _ in package.list_targets()]
        if args.name not in names:
            print(f"optctl fmu: error: unknown target {args.name!r}; known: plant, {', '.join(names)}",
                  file=sys.stderr)
            return 2
        gains = load_gains(args.gains) if args.gains is not None else None
        if rig is not None:
            _check_target_rig(args.name, rig)
        from optctl.fmi import build_controller_fmu

        build_controller_fmu(args.name, args.out, rig=rig, gains=gains, fmi=args.fmi)
    print(f"wrote {args.out}")
    return 0


def _debug(args: argparse.Namespace | None) -> bool:
    return bool(getattr(args, "debug", False)) or os.environ.get("OPTCTL_DEBUG", "") not in ("", "0")


def _sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    cmd = args.cmd + (f" {args.rig_cmd}" if args.cmd == "rig" else "")
    old_term = None
    try:
        old_term = signal.signal(signal.SIGTERM, _sigterm)  # terminate = interrupt: clean up
    except ValueError:  # not the main thread
        pass
    try:
        if args.cmd == "list":
            return _cmd_list()
        if args.cmd == "run":
            return _cmd_run(args)
        if args.cmd == "sweep":
            return _cmd_sweep(args)
        if args.cmd == "tune":
            return _cmd_tune(args)
        if args.cmd == "rig":
            return _cmd_rig(args)
        if args.cmd == "bench":
            return _cmd_bench(args, parser)
        if args.cmd == "codegen":
            return _cmd_codegen(args)
        if args.cmd == "fmu":
            return _cmd_fmu(args)
    except OptctlError as exc:
        if _debug(args):
            traceback.print_exc()
        print(f"optctl {cmd}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2 if isinstance(exc, (ExperimentError, ConfigError)) else 1
    except KeyboardInterrupt:
        print(f"optctl {cmd}: interrupted (nothing written)", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the one place that turns a bug into one line
        if _debug(args):
            traceback.print_exc()
        hint = "" if _debug(args) else " (rerun with --debug or OPTCTL_DEBUG=1 for the traceback)"
        print(f"optctl {cmd}: internal error: {type(exc).__name__}: {' '.join(str(exc).split())}{hint}",
              file=sys.stderr)
        return 1
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
