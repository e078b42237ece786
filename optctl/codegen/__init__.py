"""C code generation, cached compilation and loading of CasADi functions."""

from __future__ import annotations

from optctl.codegen.build import CompiledFunction, compile_function, find_compiler

__all__ = [
    "CompiledFunction",
    "compile_function",
    "find_compiler",
    "generate_package",
    "generate",
    "list_targets",
    "CController",
]


def __getattr__(name: str):
    # the package generator and SIL pull in the target registry (every law module):
    # load them only when asked for, so `optctl.codegen.build` stays cheap
    if name in ("generate_package", "generate", "list_targets"):
        from optctl.codegen import package

        return getattr(package, name)
    if name == "CController":
        from optctl.codegen.sil import CController

        return CController
    raise AttributeError(name)
