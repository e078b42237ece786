"""Every public module's package ``__init__`` exports its public names, lazily.

For ``optctl.laws``, ``.mpc``, ``.sim``, ``.codegen``, ``.estimators``, ``.models`` and
``.allocation``: every name in the package's ``__all__`` is importable from the
package and is the object of the submodule that defines it; every name in the
``__all__`` of each public submodule is in the package's ``__all__`` (apart from the
listed exceptions, with the reason); importing a lazy package does not import its
submodules.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {
    "optctl.laws": ROOT / "optctl" / "laws",
    "optctl.mpc": ROOT / "optctl" / "mpc",
    "optctl.sim": ROOT / "optctl" / "sim",
    "optctl.codegen": ROOT / "optctl" / "codegen",
    "optctl.estimators": ROOT / "estimators",
    "optctl.models": ROOT / "models",
    "optctl.allocation": ROOT / "optctl" / "allocation",
}
#: (package, submodule) whose names are deliberately not re-exported
NOT_EXPORTED = {
    # C template text read by the generators; both define MAKEFILE
    ("optctl.codegen", "templates"), ("optctl.codegen", "mpc_osqp_templates"),
}


def _module_all(path: Path) -> list[str]:
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__" for t in node.targets):
            return list(ast.literal_eval(node.value))
    return []


@pytest.mark.parametrize("pkg", sorted(PACKAGES))
def test_every_public_submodule_name_is_exported(pkg):
    mod = importlib.import_module(pkg)
    exported = set(mod.__all__)
    missing = []
    for f in sorted(PACKAGES[pkg].glob("*.py")):
        if f.stem == "__init__" or f.stem.startswith("_") or (pkg, f.stem) in NOT_EXPORTED:
            continue
        submodules = {g.stem for g in PACKAGES[pkg].glob("*.py")}
        for name in _module_all(f):
            if name not in exported and name not in submodules:  # a name equal to a submodule stays the module
                missing.append(f"{f.stem}.{name}")
    assert not missing, f"{pkg}.__all__ lacks {missing}"
    assert len(mod.__all__) == len(exported), f"{pkg}.__all__ repeats a name"


@pytest.mark.parametrize("pkg", sorted(PACKAGES))
def test_every_name_in_all_is_importable(pkg):
    mod = importlib.import_module(pkg)
    for name in mod.__all__:
        obj = getattr(mod, name)  # raises AttributeError for a dangling name
        ns: dict = {}
        exec(f"from {pkg} import {name} as _x", ns)
        assert ns["_x"] is obj
        assert name in dir(mod)
    with pytest.raises(AttributeError):
        getattr(mod, "no_such_name_here")


def test_lazy_packages_import_no_submodule():
    code = (
        "import sys, optctl.laws, optctl.mpc, optctl.estimators, optctl.models\n"
        "heavy = [m for m in sys.modules if m.startswith(('optctl.laws.', 'optctl.mpc.', 'optctl.estimators.',"
        " 'optctl.models.'))]\n"
        "print(heavy)\n"
        "from optctl.laws import compose\n"
        "assert callable(compose) and 'optctl.laws.composition' in sys.modules\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd="/")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
