"""C code generation, cached compilation and loading of CasADi functions."""

from __future__ import annotations

from optctl.codegen.build import CompiledFunction, compile_function, find_compiler

__all__ = ["CompiledFunction", "compile_function", "find_compiler"]
