r"""Discretised first-order filters as CasADi (or numpy) expressions.

The compliant laws of seed 002 use a first-order **high-pass** filter for the dynamic
force / pressure feedback (002, eqs. (2) and (12)),

.. math::

    H_{hp}(s) = \frac{T s}{T s + 1},

and sensor chains use the matching **low-pass** filter :math:`H_{lp}(s) = 1/(T s + 1)`.
Both are discretised at sample period :math:`\Delta t` into the one-state form

.. math::

    H(z) = \frac{b_0 + b_1 z^{-1}}{1 - a z^{-1}}, \qquad
    y_k = b_0 u_k + s_k, \qquad s_{k+1} = b_1 u_k + a\, y_k ,

(transposed direct form II: one state per channel, so a law carries the filter in its
explicit state vector). Two discretisations are provided:

``"tustin"`` (bilinear, :math:`s \leftarrow \frac{2}{\Delta t}\frac{z-1}{z+1}`), with
:math:`\alpha = 2T/\Delta t`:

.. math::

    a = \frac{\alpha-1}{\alpha+1},\quad
    \text{LP: } b_0=b_1=\frac{1}{\alpha+1},\quad
    \text{HP: } b_0=-b_1=\frac{\alpha}{\alpha+1}.

Stable for every :math:`T>0`; exact DC gain; frequency axis warped
(:math:`\omega_c = \frac{2}{\Delta t}\tan\frac{\omega_d \Delta t}{2}`).

``"matched"`` (pole–zero matching, Franklin–Powell–Workman §6.3.3): the pole maps
exactly, :math:`a = e^{-\Delta t/T}`; the zero at :math:`s=0` of the high-pass maps to
:math:`z=1`, the zero at :math:`s=\infty` of the low-pass maps to :math:`z=-1`; the
gain is matched where the continuous filter has unit gain (DC for LP, Nyquist for HP):

.. math::

    \text{LP: } b_0=b_1=\frac{1-a}{2},\qquad
    \text{HP: } b_0=-b_1=\frac{1+a}{2}.

For the high-pass the two methods differ only in the pole. Both methods use the
current input (no extra sample delay). ``T`` may be a float or a CasADi symbol (a
retunable law parameter); vectors of ``T`` act channel-wise (elementwise products).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError

__all__ = [
    "FilterCoeffs",
    "first_order_coeffs",
    "highpass_coeffs",
    "lowpass_coeffs",
    "filter_step",
    "filter_init",
    "filter_function",
    "freq_response",
    "METHODS",
]

METHODS = ("tustin", "matched")


def _is_sym(x: Any) -> bool:
    return isinstance(x, (ca.SX, ca.MX, ca.DM))


def _exp(x: Any) -> Any:
    if _is_sym(x):
        return ca.exp(x)
    if isinstance(x, np.ndarray):
        return np.exp(x)
    return math.exp(x)


@dataclass(frozen=True)
class FilterCoeffs:
    """Coefficients of :math:`H(z) = (b_0 + b_1 z^{-1}) / (1 - a z^{-1})`.

    Each field is a float, a numpy array or a CasADi expression (channel-wise).
    """

    a: Any
    b0: Any
    b1: Any


def first_order_coeffs(kind: str, T: Any, dt_s: float, method: str = "tustin") -> FilterCoeffs:
    r"""Discrete coefficients of a first-order ``"lowpass"`` or ``"highpass"`` filter.

    Parameters
    ----------
    kind : {"lowpass", "highpass"}
    T : float, ndarray or casadi expression
        Time constant [s] (> 0).
    dt_s : float
        Sample period [s].
    method : {"tustin", "matched"}

    Raises
    ------
    ConfigError
        Unknown kind/method, non-positive numeric ``T`` or ``dt_s``.
    """
    if kind not in ("lowpass", "highpass"):
        raise ConfigError(f"filter kind must be 'lowpass' or 'highpass', got {kind!r}")
    if method not in METHODS:
        raise ConfigError(f"filter method must be one of {METHODS}, got {method!r}")
    if not (isinstance(dt_s, (int, float)) and dt_s > 0):
        raise ConfigError(f"filter sample period dt_s must be > 0, got {dt_s!r}")
    if not _is_sym(T):
        Ta = np.asarray(T, dtype=float)
        if not np.all(np.isfinite(Ta)) or np.any(Ta <= 0):
            raise ConfigError(f"filter time constant T must be finite and > 0 s, got {T!r}")
        if Ta.ndim:
            T = Ta
    if method == "tustin":
        alpha = 2.0 * T / dt_s
        a = (alpha - 1.0) / (alpha + 1.0)
        if kind == "lowpass":
            b0 = 1.0 / (alpha + 1.0)
            return FilterCoeffs(a, b0, b0)
        g = alpha / (alpha + 1.0)
        return FilterCoeffs(a, g, -g)
    a = _exp(-dt_s / T)
    if kind == "lowpass":
        b0 = (1.0 - a) / 2.0
        return FilterCoeffs(a, b0, b0)
    g = (1.0 + a) / 2.0
    return FilterCoeffs(a, g, -g)


def highpass_coeffs(T: Any, dt_s: float, method: str = "tustin") -> FilterCoeffs:
    r"""Coefficients of :math:`T s/(T s+1)`; see :func:`first_order_coeffs`."""
    return first_order_coeffs("highpass", T, dt_s, method)


def lowpass_coeffs(T: Any, dt_s: float, method: str = "tustin") -> FilterCoeffs:
    r"""Coefficients of :math:`1/(T s+1)`; see :func:`first_order_coeffs`."""
    return first_order_coeffs("lowpass", T, dt_s, method)


def filter_step(c: FilterCoeffs, s: Any, u: Any) -> tuple[Any, Any]:
    r"""One sample of the filter: :math:`y = b_0 u + s`, :math:`s^+ = b_1 u + a y`.

    Works on floats, numpy arrays and CasADi expressions (elementwise).

    Returns
    -------
    y, s_next
    """
    y = c.b0 * u + s
    s_next = c.b1 * u + c.a * y
    return y, s_next


def filter_init(c: FilterCoeffs, u0: Any) -> Any:
    r"""State that makes the filter start in steady state for a constant input ``u0``.

    Steady state :math:`y^\ast = H(1) u_0` and :math:`s^\ast = y^\ast - b_0 u_0`
    (zero output for a high-pass, :math:`y^\ast=u_0` for a low-pass). Used to start a
    high-pass on a non-zero load pressure without an initial kick.
    """
    dc = (c.b0 + c.b1) / (1.0 - c.a)
    return dc * u0 - c.b0 * u0


def filter_function(kind: str, method: str, dt_s: float, n: int = 1, name: str | None = None) -> ca.Function:
    r"""A ``casadi.Function`` ``(s[n], u[n], T[n]) -> (y[n], s_next[n])``.

    Built once per call; ``T`` stays a runtime input so time constants are retunable.
    """
    s = ca.SX.sym("s", n)
    u = ca.SX.sym("u", n)
    T = ca.SX.sym("T", n)
    c = first_order_coeffs(kind, T, dt_s, method)
    y, sn = filter_step(c, s, u)
    return ca.Function(name or f"{kind}_{method}", [s, u, T], [y, sn], ["s", "u", "T"], ["y", "s_next"])


def freq_response(c: FilterCoeffs, omega_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    r"""Complex response :math:`H(e^{j\omega \Delta t})` of numeric coefficients."""
    zi = np.exp(-1j * np.asarray(omega_rad_s) * dt_s)
    return (float(c.b0) + float(c.b1) * zi) / (1.0 - float(c.a) * zi)
