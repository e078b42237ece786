r"""The one step protocol shared by every law and estimator.

Every controller and estimator in optctl is a discrete-time map with explicit state,

.. math::

    (u_k,\; x_{k+1},\; \mathrm{info}_k) = \mathrm{step}(x_k,\; y_k,\; r_k,\; p),

where :math:`x` is everything the law remembers (integrators, observer states,
filters, the previous command), :math:`y` what a real controller measures, :math:`r`
the reference sample and :math:`p` the retunable parameters (gains, model constants).
Nothing is hidden in Python attributes, so the same object runs in the simulator, is
differentiated for MPC, is emitted as C and can be reset or replayed.

Multi-rate laws (a 100 Hz outer loop over a 500 Hz inner loop) are *one* step at the
fast rate with a sample counter in the state; the slow part updates its held output
when the counter wraps. The runner therefore only ever sees one rate per law.

Status codes follow the generated-C convention: ``0`` ok, positive = degraded but the
command is valid (saturated, held, max iterations, fallback), negative = error (the
command is a safe hold value).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import OrderedDict
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Sequence

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError, OptctlError

__all__ = ["Status", "StepInfo", "Controller", "CasadiLaw", "worst_status"]


class Status(IntEnum):
    """Step status; positive = degraded but output valid, negative = error."""

    OK = 0
    SATURATED = 1
    HELD = 2
    MAX_ITER = 3
    FALLBACK = 4
    E_NONFINITE = -1
    E_NOT_INIT = -2
    E_SOLVER = -3
    E_ARG = -4  # bad argument (generated C: NULL pointer, unknown parameter id)


def worst_status(a: int, b: int) -> int:
    """Combine two statuses: any error wins, then the larger degradation code."""
    if a < 0 or b < 0:
        return min(a, b)
    return max(a, b)


@dataclass(frozen=True)
class StepInfo:
    """What a step reports besides its command.

    Attributes
    ----------
    status : int
        A :class:`Status` value.
    diag : numpy.ndarray
        Diagnostics, named by the controller's ``diag_names`` (estimates, errors,
        iteration counts, ...).
    """

    status: int
    diag: np.ndarray = field(default_factory=lambda: np.zeros(0))


class Controller(ABC):
    """A discrete-time law or estimator with explicit state.

    Subclasses set the dimension and name attributes and implement the three
    methods. ``nx`` state, ``ny`` measurement, ``nr`` reference, ``nu`` command and
    ``np_`` parameter dimensions.
    """

    name: str
    dt_s: float  # [s] sample period
    nx: int
    ny: int
    nr: int
    nu: int
    np_: int
    y_names: Sequence[str] = ()
    r_names: Sequence[str] = ()
    u_names: Sequence[str] = ()
    diag_names: Sequence[str] = ()
    p_names: Sequence[str] = ()  # parameter names (generated C: parameter ids)
    x_names: Sequence[str] = ()  # state names
    #: How the law runs: ``True`` when its step *is* one ``casadi.Function``
    #: (``self.function``) that the simulator may fuse with the plant into one compiled
    #: loop (:mod:`optctl.sim.fused`); ``False`` when :meth:`step` must be called
    #: (Python composites, external solvers such as embedded OSQP). The simulator never
    #: replaces a law's step by anything else.
    fusable: bool = False

    @abstractmethod
    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        """State to start from, optionally initialised from a first measurement."""

    @abstractmethod
    def default_params(self) -> np.ndarray:
        """Parameter vector the law was designed with."""

    @abstractmethod
    def step(
        self,
        state: np.ndarray,
        y: np.ndarray,
        ref: np.ndarray,
        params: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, StepInfo]:
        """One control period: ``(u, new_state, info)``; never mutates its inputs."""


class CasadiLaw(Controller):
    r"""A law whose step is one ``casadi.Function``.

    The function has the signature ``(x, y, r, p) -> (u, x_next, status, diag)``
    with named inputs and outputs; ``status`` is a scalar holding a :class:`Status`
    value. The same function object is simulated, differentiated and code-generated.

    Parameters
    ----------
    name : str
        Controller name (used in metrics and generated C prefixes).
    function : casadi.Function
        The step map.
    dt_s : float
        Sample period [s].
    x0 : array_like
        Default initial state.
    p0 : array_like
        Default parameters.
    init : callable, optional
        ``init(y0) -> x0`` building the initial state from a first measurement.

    Notes
    -----
    ``fusable`` is ``True`` here: the step is ``function``. A subclass that overrides
    :meth:`step` (e.g. to run an external QP solver between two CasADi graphs) is
    declared not fusable automatically unless it sets ``fusable`` itself, so the
    simulator can never run ``function`` in place of the subclass's own step.
    """

    fusable = True

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "step" in cls.__dict__ and "fusable" not in cls.__dict__:
            cls.fusable = False

    def __init__(
        self,
        name: str,
        function: ca.Function,
        dt_s: float,
        x0: np.ndarray,
        p0: np.ndarray,
        *,
        init=None,
        y_names: Sequence[str] = (),
        r_names: Sequence[str] = (),
        u_names: Sequence[str] = (),
        diag_names: Sequence[str] = (),
        p_names: Sequence[str] = (),
        x_names: Sequence[str] = (),
    ) -> None:
        if function.n_in() != 4 or function.n_out() != 4:
            raise ConfigError(
                f"law {name!r}: step function must map (x, y, r, p) -> (u, x_next, status, diag); "
                f"got {function.n_in()} inputs and {function.n_out()} outputs"
            )
        if not dt_s > 0:
            raise ConfigError(f"law {name!r}: dt_s must be > 0, got {dt_s}")
        self.name = name
        self.function = function
        self.dt_s = float(dt_s)
        self.nx = function.size1_in(0)
        self.ny = function.size1_in(1)
        self.nr = function.size1_in(2)
        self.np_ = function.size1_in(3)
        self.nu = function.size1_out(0)
        self._x0 = np.asarray(x0, dtype=float).reshape(self.nx)
        self._p0 = np.asarray(p0, dtype=float).reshape(self.np_)
        self._init = init
        self.y_names = tuple(y_names)
        self.r_names = tuple(r_names)
        self.u_names = tuple(u_names)
        self.diag_names = tuple(diag_names)
        self._p_names = tuple(p_names)  # () = none given: see the p_names property
        self.x_names = tuple(x_names) or tuple(f"x{i}" for i in range(self.nx))
        for label, names, size in (("p_names", self.p_names, self.np_), ("x_names", self.x_names, self.nx)):
            if len(names) != size:
                raise ConfigError(f"law {name!r}: {label} has {len(names)} names for {size} entries")
        self._call = function  # replaced by a compiled callable in compiled()

    @property
    def p_names(self) -> tuple[str, ...]:
        """Parameter names: as given to the constructor (or assigned), else the builder's
        ``param_names`` (the law factories of :mod:`optctl.laws` attach them after
        construction), else ``p0, p1, ...``. The generated C names its parameter ids
        after these (``<PREFIX>_P_<NAME>``)."""
        given = self.__dict__.get("_p_names", ())
        if given:
            return given
        builder = tuple(getattr(self, "param_names", None) or ())
        if len(builder) == self.np_:
            return builder
        return tuple(f"p{i}" for i in range(self.np_))

    @p_names.setter
    def p_names(self, names: Sequence[str]) -> None:
        self._p_names = tuple(names)

    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        if self._init is not None and y0 is not None:
            return np.asarray(self._init(np.asarray(y0, dtype=float)), dtype=float).reshape(self.nx)
        return self._x0.copy()

    def default_params(self) -> np.ndarray:
        return self._p0.copy()

    #: Hold values remembered per produced state (see :meth:`step`): at most this many.
    HOLD_MEMORY = 256

    def step(self, state, y, ref, params=None):
        """One period of ``function`` under the generated-C wrapper's bad-input policy.

        The policy is the one of every generated C package (``<prefix>.h``, "BAD-INPUT
        POLICY"), so the Python law and its C agree step by step:

        * any NaN/Inf in ``y``, ``ref``, ``params`` or ``state``: the function is not
          run, the state is returned unchanged, ``u`` is the *hold value*, ``diag`` is
          zero and ``info.status`` is ``Status.E_NONFINITE``;
        * a non-finite result (``u``, ``x_next``, ``status`` or ``diag``; e.g. overflow
          from a huge but finite measurement) or a status outside ``[-127, 127]``: the
          same hold, ``Status.E_NONFINITE``;
        * the function failing (a compiled core returning non-zero, a CasADi
          evaluation error): the same hold, ``Status.E_SOLVER``;
        * otherwise the law's own outputs, whatever status it reports (its own
          negative statuses included: its command is the law's safe value).

        The state is therefore never made non-finite, and the law recovers by itself
        at the first step whose inputs give a finite result again (from the last
        valid state).  The hold value is the command of the last valid step, i.e. the
        ``u`` returned together with ``state`` when this law produced it; zeros for a
        state the law did not produce (:meth:`initial_state`, as the C's hold value
        after ``init``/``reset``).  The step stays a function of its arguments: that
        command is looked up by the *content* of ``state`` (the last
        :attr:`HOLD_MEMORY` produced states are remembered, never by ``id``), so
        replaying the same states gives the same holds.

        Raises
        ------
        ConfigError
            If an argument has the wrong size (a caller bug, not bad data).
        """
        p = self._p0 if params is None else params
        x = np.asarray(state, dtype=float).reshape(-1)
        yv = np.asarray(y, dtype=float).reshape(-1)
        rv = np.asarray(ref, dtype=float).reshape(-1)
        pv = np.asarray(p, dtype=float).reshape(-1)
        if x.size != self.nx or yv.size != self.ny or rv.size != self.nr or pv.size != self.np_:
            raise ConfigError(
                f"law {self.name!r}: state, y, ref, params must have {self.nx}, {self.ny}, {self.nr}, "
                f"{self.np_} entries, got {x.size}, {yv.size}, {rv.size}, {pv.size}"
            )
        if not np.isfinite(np.concatenate((x, yv, rv, pv))).all():
            return self._hold(x, Status.E_NONFINITE)
        try:
            u, xn, st, dg = self._call(x, yv, rv, pv)
        except (RuntimeError, OptctlError):  # a failing solver is data, never a crash
            return self._hold(x, Status.E_SOLVER)
        u = np.asarray(u, dtype=float).reshape(-1)
        xn = np.asarray(xn, dtype=float).reshape(-1)
        st = float(np.asarray(st, dtype=float).reshape(-1)[0])
        dg = np.asarray(dg, dtype=float).reshape(-1)
        if not (math.isfinite(st) and -127.0 <= st <= 127.0 and np.isfinite(np.concatenate((u, xn, dg))).all()):
            return self._hold(x, Status.E_NONFINITE)
        self._remember(xn, u)
        return u, xn, StepInfo(int(st), dg)

    def _hold_memory(self) -> "OrderedDict[bytes, np.ndarray]":
        mem = self.__dict__.get("_u_hold_by_state")
        if mem is None:
            mem = self.__dict__["_u_hold_by_state"] = OrderedDict()
        return mem

    def _remember(self, x_next: np.ndarray, u: np.ndarray) -> None:
        """Record ``u`` as the hold value of the produced state ``x_next`` (by content)."""
        mem = self._hold_memory()
        key = np.ascontiguousarray(x_next).tobytes()
        mem[key] = u.copy()
        mem.move_to_end(key)
        while len(mem) > self.HOLD_MEMORY:
            mem.popitem(last=False)

    def _hold(self, x: np.ndarray, status: Status):
        """The held step: state unchanged, the last valid command, zero diagnostics."""
        mem = self._hold_memory()
        key = np.ascontiguousarray(x).tobytes()
        u = mem.get(key)
        u = np.zeros(self.nu) if u is None else u.copy()
        return u, x.copy(), StepInfo(int(status), np.zeros(self.function.size1_out(3)))

    def with_params(self, **values: float) -> "CasadiLaw":
        """The same law with some of its default parameters replaced, by name.

        Parameters
        ----------
        **values : float
            ``name=value`` for names of :attr:`p_names` (the names the saved gains
            and the generated C use), e.g. ``law.with_params(kp_per_s=40.0)``.

        Returns
        -------
        CasadiLaw
            A new law of the same class: same function, state and names, with
            :meth:`default_params` changed at those entries; ``self`` is unchanged.

        Raises
        ------
        ConfigError
            For a name that is not a parameter of this law (the message lists the
            known names), an ambiguous (repeated) name or a non-finite value.
        """
        names = tuple(self.p_names)
        p = self._p0.copy()
        for key, value in values.items():
            hits = [i for i, n in enumerate(names) if n == key]
            if not hits:
                raise ConfigError(f"law {self.name!r}: no parameter {key!r}; its parameters: {', '.join(names) or 'none'}")
            if len(hits) > 1:
                raise ConfigError(f"law {self.name!r}: parameter name {key!r} is repeated in p_names; set it by index")
            v = float(value)
            if not np.isfinite(v):
                raise ConfigError(f"law {self.name!r}: parameter {key} = {value!r} must be finite")
            p[hits[0]] = v
        law = type(self).__new__(type(self))
        law.__dict__.update(self.__dict__)
        law.__dict__.pop("_u_hold_by_state", None)  # per-law memory of held commands
        law._p0 = p
        return law

    def compiled(self) -> "CasadiLaw":
        """The same law with its step running as compiled C (cached build)."""
        from optctl.codegen.build import compile_function

        law = CasadiLaw.__new__(CasadiLaw)
        law.__dict__.update(self.__dict__)
        fast = compile_function(self.function)
        law._call = fast
        return law
