r"""Imports flow one way, and no two modules import each other (directly or around a loop).

Every module of the installed package (``optctl/``, ``models/`` as ``optctl.models``,
``estimators/`` as ``optctl.estimators``, ``experiments/`` as ``optctl.experiments``)
is parsed with :mod:`ast`; *every* ``import`` counts, including those inside
functions (a function-local import is still a dependency, only a later one).

The layer map (lowest first). A module may import modules of its own layer and of
any layer below, never above:

====  =====================  ==============================================================
 0    leaves                 ``optctl.exceptions``, ``optctl.fsutil``, ``optctl.protocol``,
                             ``optctl.runtime`` (the controller-backend switch),
                             ``optctl.codegen.build`` and ``optctl.codegen.cache`` (compile a
                             ``casadi.Function`` to a cached shared object: the simulator
                             compiles its plants with it)
 1    models / estimators    ``optctl.models.*``, ``optctl.estimators.*``, ``optctl.filters``
 2    sim                    ``optctl.sim.*``
 3    laws / mpc / alloc     ``optctl.laws.*``, ``optctl.mpc.*``, ``optctl.allocation*``,
                             ``optctl.sequencer``, ``optctl.codegen.alloc_law`` (the
                             closed-form allocation QP *law*, used by the laws)
 4    runner / codegen       ``optctl.runner``, ``optctl.tuning``, ``optctl.rig`` (the front
      targets                door: builds plants, laws, MPC and C packages of a rig), the package
                             ``optctl.codegen`` and every other ``optctl.codegen.*`` module
                             (targets, trajectory makers, package generator, SIL, embedded
                             OSQP generation, templates); ``optctl.fmi.*`` (FMUs of those
                             packages and of the simulated rig)
 5    experiments            ``optctl.experiments.*``
 6    tools                  ``optctl.cli``, ``optctl.__main__``, ``optctl.bench.*`` and the
                             package root ``optctl`` (a facade: the exception tree and, lazily,
                             ``optctl.Rig``; no module imports it bare); ``optctl.campaign.*``
                             (campaigns run experiments found by name)
====  =====================  ==============================================================

So the ``optctl.codegen`` package mixes layers on purpose: its build utility is a leaf,
its closed-form allocation law sits with the laws, the rest (targets and their
trajectory makers, package generator, SIL) is above laws and sim.

Plugin discovery by *name* -- the experiment registry (:func:`optctl.runner.registry`)
and the code-generation registry (:mod:`optctl.codegen.targets`, which also registers
the experiment-bound targets of ``optctl.experiments._codegen_targets``) import modules
through :func:`importlib.import_module` with a string -- is not a static dependency and
is not checked here; that is how a user's own experiments and targets plug in as well.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = {  # package prefix -> source folder (pyproject's package-dir mapping)
    "optctl": ROOT / "optctl",
    "optctl.models": ROOT / "models",
    "optctl.estimators": ROOT / "estimators",
    "optctl.experiments": ROOT / "experiments",
}
LAYER_NAMES = ("leaves", "models/estimators", "sim", "laws/mpc/allocation", "runner/codegen targets",
               "experiments", "tools")

# exact module -> layer, then prefix (module or package) -> layer; the longest match wins
_EXACT = {
    "optctl": 6,  # the package root: a facade (exceptions, lazily ``optctl.Rig``); no module imports it bare
    "optctl.exceptions": 0,
    "optctl.fsutil": 0,
    "optctl.protocol": 0,
    "optctl.runtime": 0,
    "optctl._lazy": 0,  # lazy package exports (stdlib only)
    "optctl.codegen.build": 0,
    "optctl.codegen.cache": 0,
    "optctl.filters": 1,
    "optctl.rig": 4,
    "optctl.sequencer": 3,
    "optctl.codegen.alloc_law": 3,
    "optctl.codegen.alloc_fast": 3,  # the certified 2-D allocation solver graph alloc_law builds on
    "optctl.runner": 4,
    "optctl.tuning": 4,
    "optctl.tuning_policy": 4,  # the one tuning policy: builds rig/sim plant variants, searches
    "optctl.codegen": 4,
    "optctl.cli": 6,
    "optctl.__main__": 6,
}
_PREFIX = {
    "optctl.models": 1,
    "optctl.estimators": 1,
    "optctl.sim": 2,
    "optctl.laws": 3,
    "optctl.mpc": 3,
    "optctl.allocation": 3,
    "optctl.codegen": 4,
    "optctl.fmi": 4,  # FMI export: wraps generated packages (codegen) and the simulated rig
    "optctl.experiments": 5,
    "optctl.bench": 6,
    "optctl.campaign": 6,
}


def layer_of(module: str) -> int | None:
    """Layer of ``module`` by the map above (``None``: not placed -- a test failure)."""
    if module in _EXACT:
        return _EXACT[module]
    best, layer = "", None
    for prefix, lay in _PREFIX.items():
        if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > len(best):
            best, layer = prefix, lay
    return layer


def modules() -> dict[str, Path]:
    """Every module of the package: dotted name -> file."""
    out: dict[str, Path] = {}
    for pkg, d in SOURCES.items():
        for f in sorted(d.rglob("*.py")):
            parts = list(f.relative_to(d).with_suffix("").parts)
            if pkg == "optctl" and parts and parts[0] in ("models", "estimators", "experiments"):
                continue  # not part of the optctl source tree (mapped folders live at the root)
            if "__pycache__" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([pkg, *parts])] = f
    return out


def imports_of(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The package modules ``name`` imports anywhere in its file (resolved to modules)."""

    def resolve(dotted: str) -> str | None:
        while dotted and dotted not in known:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "optctl":
                    out.add(resolve(a.name))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "optctl":
                continue
            for a in node.names:
                full = f"{mod}.{a.name}"
                out.add(full if full in known else resolve(mod))
    out.discard(None)
    out.discard(name)
    return out


@functools.lru_cache(maxsize=1)
def graph() -> dict[str, set[str]]:
    known = modules()
    return {m: imports_of(m, f, known) for m, f in known.items()}


def upward_imports(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for m, deps in sorted(g.items()):
        lm = layer_of(m)
        for d in sorted(deps):
            ld = layer_of(d)
            if lm is not None and ld is not None and ld > lm:
                bad.append(f"{m} ({LAYER_NAMES[lm]}) imports {d} ({LAYER_NAMES[ld]})")
    return bad


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


# -------------------------------------------------------------------------------------


def test_every_module_is_placed_in_a_layer():
    unplaced = sorted(m for m in modules() if layer_of(m) is None)
    assert not unplaced, f"add these modules to the layer map of {__file__}: {unplaced}"


def test_imports_flow_one_way():
    bad = upward_imports(graph())
    assert not bad, "upward imports (layers: " + " < ".join(LAYER_NAMES) + "):\n" + "\n".join(bad)


def test_no_import_cycles():
    found = cycles(graph())
    assert not found, "import cycles between modules:\n" + "\n".join(" <-> ".join(c) for c in found)


# -- the checker itself ---------------------------------------------------------------


def test_checker_sees_function_local_and_relative_imports(tmp_path):
    pkg = tmp_path / "optctl"
    (pkg / "sim").mkdir(parents=True)
    (pkg / "laws").mkdir()
    (pkg / "sim" / "__init__.py").write_text("")
    (pkg / "sim" / "loop.py").write_text("def f():\n    from optctl.laws import pid\n    from ..laws.pid import g\n")
    (pkg / "laws" / "__init__.py").write_text("")
    (pkg / "laws" / "pid.py").write_text("import optctl.sim.loop\n")
    known = {"optctl.sim": pkg / "sim/__init__.py", "optctl.sim.loop": pkg / "sim/loop.py",
             "optctl.laws": pkg / "laws/__init__.py", "optctl.laws.pid": pkg / "laws/pid.py"}
    g = {m: imports_of(m, f, known) for m, f in known.items()}
    assert g["optctl.sim.loop"] == {"optctl.laws.pid"}
    assert upward_imports(g) == ["optctl.sim.loop (sim) imports optctl.laws.pid (laws/mpc/allocation)"]
    assert cycles(g) == [["optctl.laws.pid", "optctl.sim.loop"]]


@pytest.mark.parametrize("module, layer", [
    ("optctl.codegen.build", 0), ("optctl.codegen.targets", 4), ("optctl.codegen.alloc_law", 3),
    ("optctl.sim.fused", 2), ("optctl.experiments._seed001_common", 5), ("optctl.bench.alloc", 6),
    ("optctl.allocation.backends", 3), ("optctl.models.alloc_geometry", 1),
])
def test_layer_map(module, layer):
    assert layer_of(module) == layer
