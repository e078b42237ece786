"""Run-time switch: which backend runs a controller inside :func:`optctl.sim.simulate`.

The simulator (layer ``sim``) must not import the C-package generator (layer
``codegen targets``, far above it). The switch therefore lives here, in a leaf
module every layer may import, and the providers *register* themselves:

- ``"casadi"`` (default): every controller runs as it declares
  (:attr:`optctl.protocol.Controller.fusable`), nothing is replaced;
- ``"c"``: every :class:`~optctl.protocol.CasadiLaw` runs as its generated embedded C
  package (software in the loop). The adapter is registered by
  :mod:`optctl.codegen.sil` when it is imported; ``optctl run --backend c``
  (:func:`optctl.runner.run_experiment`) imports it.

The selection is a :class:`contextvars.ContextVar`, so it is scoped to one run (and
one thread or task) and always restored:

.. code-block:: python

    from optctl import runtime
    import optctl.codegen.sil  # registers "c"

    with runtime.controller_backend("c"):
        trace = simulate(plant, law, ref)   # law runs as its C package
"""

from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any, Callable, Iterator

from optctl.exceptions import ConfigError

__all__ = [
    "BACKENDS",
    "CONTROLLER_BACKEND",
    "register_controller_backend",
    "controller_for_run",
    "controller_backend",
]

#: Known controller backends.
BACKENDS = ("casadi", "c")
#: The backend in force: ``"casadi"`` or ``"c"`` (module docstring). Set it with
#: :func:`controller_backend` (or ``CONTROLLER_BACKEND.set`` / ``.reset``).
CONTROLLER_BACKEND: ContextVar[str] = ContextVar("optctl_controller_backend", default="casadi")

_ADAPTERS: dict[str, Callable[[Any], Any]] = {}


def register_controller_backend(name: str, adapter: Callable[[Any], Any]) -> None:
    """Register ``adapter(controller) -> controller`` as backend ``name``.

    The adapter decides which controllers it replaces and returns every other one
    unchanged.
    """
    if name not in BACKENDS or name == "casadi":
        raise ConfigError(f"controller backend {name!r}: register one of {', '.join(BACKENDS[1:])}")
    _ADAPTERS[name] = adapter


def controller_for_run(controller: Any) -> Any:
    """``controller`` as the backend in force runs it (itself under ``"casadi"``)."""
    name = CONTROLLER_BACKEND.get()
    if name == "casadi":
        return controller
    if name not in BACKENDS:
        raise ConfigError(f"unknown controller backend {name!r}; use one of {', '.join(BACKENDS)}")
    adapter = _ADAPTERS.get(name)
    if adapter is None:
        raise ConfigError(
            f"controller backend {name!r} is selected but its provider is not loaded: "
            "import optctl.codegen.sil first (optctl run --backend c does)"
        )
    return adapter(controller)


@contextmanager
def controller_backend(name: str) -> Iterator[None]:
    """Run the block with controller backend ``name``; the previous one is restored."""
    if name not in BACKENDS:
        raise ConfigError(f"unknown controller backend {name!r}; use one of {', '.join(BACKENDS)}")
    token = CONTROLLER_BACKEND.set(name)
    try:
        yield
    finally:
        CONTROLLER_BACKEND.reset(token)
