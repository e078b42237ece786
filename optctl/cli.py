"""The ``optctl`` command line.

Subcommands::

    optctl list                                  experiments, one per line: name, description
    optctl run NAME [--out DIR] [--duration S] [--seed N] [--backend casadi|c] [--quiet]
    optctl bench NAME [ARGS...] | --list         benchmark scripts (timing goals live there)
    optctl codegen NAME --out DIR | --list       embedded C packages

Exit codes: 0 success, 1 a run or benchmark failed, 2 usage error (unknown name,
bad option).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from optctl.exceptions import OptctlError

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="optctl",
        description="Optimisation-based control of hydraulic parallel manipulators: "
        "run the scripted experiments, benchmarks and C code generation.",
    )
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND")
    sub.required = True
    sub.add_parser("list", help="list experiments (name, then a short description)",
                   description="Print one experiment per line: its name, then a short description.")
    r = sub.add_parser("run", help="run an experiment", description="Run an experiment, print the "
                       "comparison table and write metrics.json, timeseries.npz, PNG plots and report.md.")
    r.add_argument("name", help="experiment name (see `optctl list`)")
    r.add_argument("--out", type=Path, default=None, help="output folder (default: runs/NAME)")
    r.add_argument("--duration", type=float, default=None, help="simulated time [s] (default: the experiment's)")
    r.add_argument("--seed", type=int, default=0, help="random seed of noise and disturbances (default 0)")
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.add_argument("--backend", choices=("casadi", "c"), default="casadi",
                   help="run the CasADi laws as CasADi functions (default; fused compiled loop) or as "
                   "their generated embedded C packages (software in the loop)")
    b = sub.add_parser("bench", help="run a benchmark script", description="Run a benchmark "
                       "(timings are reported, never asserted).")
    b.add_argument("name", nargs="?", help="benchmark name (see --list)")
    b.add_argument("--list", action="store_true", help="list the benchmarks")
    b.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark")
    c = sub.add_parser("codegen", help="generate an embedded C package",
                       description="Generate a self-contained C99 package for a law, estimator, allocator or MPC.")
    c.add_argument("name", nargs="?", help="target name (see --list)")
    c.add_argument("--out", type=Path, default=None, help="output folder")
    c.add_argument("--list", action="store_true", help="list generatable targets")
    return p


def _cmd_list() -> int:
    from optctl.runner import registry

    for name, exp in sorted(registry().items()):
        print(f"{name}  {exp.description}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from optctl.runner import get_experiment, run_experiment

    get_experiment(args.name)  # usage error before any work
    out = args.out if args.out is not None else Path("runs") / args.name
    res = run_experiment(
        args.name, out, duration_s=args.duration, seed=args.seed, progress=not args.quiet,
        plot=not args.no_plots, backend=args.backend,
    )
    print(res.table())
    print(f"\nwrote {out}/metrics.json, timeseries.npz, report.md" + ("" if args.no_plots else " and plots"))
    return 0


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


def _cmd_codegen(args: argparse.Namespace) -> int:
    from optctl.codegen import package

    if args.list:
        for name, desc in package.list_targets():
            print(f"{name}  {desc}")
        return 0
    if not args.name or args.out is None:
        print("optctl codegen: give NAME and --out DIR (or --list)", file=sys.stderr)
        return 2
    names = [n for n, _ in package.list_targets()]
    if args.name not in names:
        print(f"optctl codegen: unknown target {args.name!r}; known: {', '.join(names)}", file=sys.stderr)
        return 2
    path = package.generate(args.name, args.out)
    print(f"wrote {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.cmd == "list":
            return _cmd_list()
        if args.cmd == "run":
            return _cmd_run(args)
        if args.cmd == "bench":
            return _cmd_bench(args, parser)
        if args.cmd == "codegen":
            return _cmd_codegen(args)
    except OptctlError as exc:
        from optctl.exceptions import ConfigError, ExperimentError

        print(f"optctl {args.cmd}: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, (ExperimentError, ConfigError)) else 1
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
