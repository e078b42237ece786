r"""What a campaign varies: ``--vary`` specifications and the per-sample draws.

A specification names one rig parameter (``section.key``, as in a rig file) and a
distribution of its value, relative to the nominal rig or absolute::

    fluid.beta_e_Pa=*0.5..1.2        nominal x U(0.5, 1.2)
    body.m_payload_kg=+0..300        nominal + U(0, 300) [kg]
    valve.Q_rated_m3_s=*0.85..1.15   nominal x U(0.85, 1.15)
    fluid.beta_e_Pa=5e8..9e8         U(5e8, 9e8) [Pa] (absolute value)
    body.m_payload_kg=+normal(0,50)  nominal + N(0, 50^2)
    fluid.beta_e_Pa=*loguniform(0.5,2)  nominal x exp(U(ln 0.5, ln 2))

Modes: ``*`` multiplies the nominal value, ``+`` adds to it, none replaces it.
Distributions: ``A..B`` or ``uniform(A,B)``, ``normal(MEAN,SD)``, ``loguniform(A,B)``
(``0 < A < B``). A list-valued key (``body.I_payload_kgm2``) takes the ``*`` or ``+``
mode only; every element gets the same draw.

**Reproducibility.** Sample ``i`` of a campaign with seed ``s`` draws from
``numpy.random.default_rng(numpy.random.SeedSequence([s, i]))``: first the sample's
noise seed (an integer in ``[0, 2**32)``), then one standard variate per
specification in the order given. Nothing else enters, so a sample is the same
whichever worker runs it, in whichever order, with however many workers.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from optctl.exceptions import ConfigError

__all__ = ["VarySpec", "parse_vary", "check_against_rig", "DEFAULT_VARY_6DOF", "default_vary", "draw_sample",
           "SEED_LIMIT"]

SEED_LIMIT = 2**32

#: The default uncertainty set of the 6-leg hydraulic-platform experiments: the bulk
#: modulus (air content, temperature), the payload and the valves' rated flow (unit
#: spread), the ranges a lab quotes for one rig across a day's use.
DEFAULT_VARY_6DOF = ("fluid.beta_e_Pa=*0.5..1.2", "body.m_payload_kg=+0..300", "valve.Q_rated_m3_s=*0.85..1.15")

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_RANGE = re.compile(rf"^({_NUM})\.\.({_NUM})$")
_CALL = re.compile(rf"^(uniform|normal|loguniform)\(\s*({_NUM})\s*,\s*({_NUM})\s*\)$")


@dataclass(frozen=True)
class VarySpec:
    """One varied rig parameter.

    Attributes
    ----------
    section, key : str
        Where the parameter sits in the rig (``fluid``, ``beta_e_Pa``).
    mode : {"*", "+", "="}
        Multiply the nominal value, add to it, or replace it.
    dist : {"uniform", "normal", "loguniform"}
    a, b : float
        Bounds (uniform, log-uniform) or mean and standard deviation (normal).
    text : str
        The specification as given (canonical form).
    """

    section: str
    key: str
    mode: str
    dist: str
    a: float
    b: float
    text: str

    @property
    def name(self) -> str:
        """Column name of the sampled value: ``section.key``."""
        return f"{self.section}.{self.key}"

    def draw(self, rng: np.random.Generator) -> float:
        """The raw variate (factor, offset or value) from ``rng`` (one draw)."""
        if self.dist == "uniform":
            return float(self.a + (self.b - self.a) * rng.random())
        if self.dist == "loguniform":
            la, lb = math.log(self.a), math.log(self.b)
            return float(math.exp(la + (lb - la) * rng.random()))
        return float(self.a + self.b * rng.standard_normal())

    def apply(self, nominal: Any, v: float) -> Any:
        """The parameter's value for variate ``v`` given its nominal value."""
        if isinstance(nominal, (list, tuple)):
            if self.mode == "=":
                raise ConfigError(f"--vary {self.text}: {self.name} is a list; use *factor or +offset")
            return [float(x) * v if self.mode == "*" else float(x) + v for x in nominal]
        x = float(nominal)
        return x * v if self.mode == "*" else x + v if self.mode == "+" else v


def parse_vary(text: str) -> VarySpec:
    """Parse one ``section.key=[*|+]DIST`` specification (module docstring).

    Raises
    ------
    ConfigError
        A malformed specification (the message shows the accepted forms).
    """
    forms = ("forms: section.key=*0.5..1.2 (x nominal), =+0..300 (+ nominal), =5e8..9e8 (value); "
             "DIST: A..B, uniform(A,B), normal(MEAN,SD), loguniform(A,B)")
    if not isinstance(text, str) or "=" not in text:
        raise ConfigError(f"--vary {text!r}: expected section.key=DIST; {forms}")
    lhs, _, rhs = text.partition("=")
    lhs, rhs = lhs.strip(), rhs.strip().replace(" ", "")
    section, dot, key = lhs.partition(".")
    if not dot or not section or not key or "." in key:
        raise ConfigError(f"--vary {text!r}: name the parameter as section.key (e.g. fluid.beta_e_Pa); {forms}")
    mode = "="
    if rhs[:1] in ("*", "+"):
        mode, rhs = rhs[0], rhs[1:]
    m = _RANGE.match(rhs)
    if m:
        dist, a, b = "uniform", float(m.group(1)), float(m.group(2))
    else:
        m = _CALL.match(rhs)
        if not m:
            raise ConfigError(f"--vary {text!r}: cannot read the distribution {rhs!r}; {forms}")
        dist, a, b = m.group(1), float(m.group(2)), float(m.group(3))
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ConfigError(f"--vary {text!r}: bounds must be finite numbers")
    if dist in ("uniform", "loguniform") and not a <= b:
        raise ConfigError(f"--vary {text!r}: the lower bound {a:g} is above the upper bound {b:g}")
    if dist == "loguniform" and not a > 0:
        raise ConfigError(f"--vary {text!r}: loguniform needs 0 < A <= B, got A = {a:g}")
    if dist == "normal" and not b >= 0:
        raise ConfigError(f"--vary {text!r}: the standard deviation must be >= 0, got {b:g}")
    canon = f"{section}.{key}={'' if mode == '=' else mode}" + (
        f"{a!r}..{b!r}" if dist == "uniform" else f"{dist}({a!r},{b!r})")
    return VarySpec(section, key, mode, dist, a, b, canon)


def check_against_rig(specs: Sequence[VarySpec], sections: Mapping[str, Mapping[str, Any]]) -> None:
    """Refuse specifications naming a parameter the rig does not have, or twice."""
    seen: set[str] = set()
    for s in specs:
        if s.name in seen:
            raise ConfigError(f"--vary {s.text}: {s.name} is varied twice; give each parameter once")
        seen.add(s.name)
        sec = sections.get(s.section)
        if not isinstance(sec, Mapping):
            raise ConfigError(f"--vary {s.text}: the rig has no section [{s.section}]; "
                              f"sections: {', '.join(sorted(sections))}")
        if s.key not in sec or sec[s.key] is None:
            keys = ", ".join(sorted(k for k, v in sec.items() if isinstance(v, (int, float, list))))
            raise ConfigError(f"--vary {s.text}: [{s.section}] has no value {s.key!r}; numeric keys: {keys}")
        v = sec[s.key]
        if isinstance(v, bool) or not isinstance(v, (int, float, list, tuple)):
            raise ConfigError(f"--vary {s.text}: {s.name} = {v!r} is not a number")
        s.apply(v, 1.0)  # list with "=" mode refused here


def default_vary(exp: Any) -> tuple[str, ...]:
    """The default uncertainty set of experiment ``exp``.

    ``exp.campaign_vary`` if the experiment declares one, else
    :data:`DEFAULT_VARY_6DOF` for experiments on 6-leg rigs, else nothing (only the
    noise seed varies: the experiment runs on its built-in plant only).
    """
    own = getattr(exp, "campaign_vary", None)
    if own is not None:
        return tuple(own)
    return DEFAULT_VARY_6DOF if getattr(exp, "rig_legs", None) == 6 else ()


def draw_sample(seed: int, index: int, specs: Sequence[VarySpec],
                sections: Mapping[str, Mapping[str, Any]]) -> tuple[int, dict[str, Any]]:
    """``(noise_seed, {section.key: value})`` of sample ``index`` (module docstring)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    noise_seed = int(rng.integers(0, SEED_LIMIT))
    values = {s.name: s.apply(sections[s.section][s.key], s.draw(rng)) for s in specs}
    return noise_seed, values
