"""Two agents (``N = 2``, ``K = k I_n``): the last remark of section IV and its exact form.

The paper's formulas (a.s. iff ``2k + (k^2/2)(s12^2 + s21^2) > 0``, m.s. iff
``4k - k^2 (s12^2 + s21^2) > 0``) and the exact geometric-Brownian-motion results
of ``r = x1 - x2`` derived in :func:`two_agent_exact`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from consensus_env.theory.setting import (
    Condition,
)

__all__ = [
    "TwoAgent",
    "two_agent",
    "two_agent_exact",
]


@dataclass(frozen=True)
class TwoAgent:
    """Two-agent quantities (``N = 2``, ``K = k I_n``).

    Attributes
    ----------
    as_condition : Condition
        Paper: a.s. consensus iff ``2k + (k^2/2)(s12^2 + s21^2) > 0``.
    ms_condition : Condition
        Paper: m.s. consensus iff ``4k - k^2 (s12^2 + s21^2) > 0``.
    steady_state_error : float
        Paper: ``k (s12^2 + s21^2) ||x1(0) - x2(0)||^2 / (4 [4 - k (s12^2 + s21^2)])``.
    lyapunov_exponent : float or None
        Exact ``lim log||delta||/t`` (:func:`two_agent_exact` only).
    ms_exponent : float or None
        Exact ``E||delta(t)||^2 = ||delta(0)||^2 e^{ms_exponent t}`` (exact only).
    """

    as_condition: Condition
    ms_condition: Condition
    steady_state_error: float
    lyapunov_exponent: float | None = None
    ms_exponent: float | None = None


def two_agent(sigma12: float, sigma21: float, gain: float, diff0_sq: float = 1.0) -> TwoAgent:
    """Formulas of the last remark of section IV (``N = 2``, independent channels).

    ``sigma21`` is agent 1's intensity measuring agent 2 (``f_21``),
    ``sigma12`` agent 2's measuring agent 1; ``diff0_sq = ||x1(0) - x2(0)||^2``.
    """
    if sigma12 <= 0 or sigma21 <= 0:
        raise ValueError("the two-agent remark assumes sigma12, sigma21 > 0")
    k = float(gain)
    s2 = sigma12**2 + sigma21**2
    a = 2 * k + 0.5 * k**2 * s2
    m = 4 * k - k**2 * s2
    ss = k * s2 * diff0_sq / (4 * (4 - k * s2)) if m > 0 else np.inf
    return TwoAgent(
        Condition("two agents (paper): 2k + k^2 s^2/2 > 0 iff a.s.", a > 0, a),
        Condition("two agents (paper): 4k - k^2 s^2 > 0 iff m.s.", m > 0, m),
        float(ss),
    )


def two_agent_exact(
    sigma12: float,
    sigma21: float,
    gain: float,
    coupling: str = "independent",
    diff0_sq: float = 1.0,
) -> TwoAgent:
    """Exact two-agent results, derived here (not in the paper).

    ``r = x1 - x2`` obeys ``dr = -2k r dt - k r (sigma21 dw_21 + sigma12 dw_12)``.
    Independent: ``dr = -2k r dt - k s r dB`` with ``s^2 = sigma12^2 + sigma21^2``;
    symmetric (``w_12 = w_21``): ``s = sigma12 + sigma21``.  So ``r`` is a
    geometric Brownian motion: Lyapunov exponent ``-2k - k^2 s^2 / 2``,
    ``E||r(t)||^2 = ||r(0)||^2 exp((-4k + k^2 s^2) t)`` (``||delta||^2 = ||r||^2/2``),
    and the average moves by ``(k/2) r (sigma12 dw_12 - sigma21 dw_21)``
    (symmetric: ``(k/2)(sigma12 - sigma21) r dw``), so
    ``E||x* - avg x(0)||^2 = (k^2 c^2 / 4) ||r(0)||^2 / (4k - k^2 s^2)`` with
    ``c^2 = sigma12^2 + sigma21^2`` (independent) or ``(sigma12 - sigma21)^2``.
    """
    k = float(gain)
    if coupling == "independent":
        s2 = sigma12**2 + sigma21**2
        c2 = s2
    elif coupling == "symmetric":
        s2 = (sigma12 + sigma21) ** 2
        c2 = (sigma12 - sigma21) ** 2
    else:
        raise ValueError(f"coupling must be 'independent' or 'symmetric', found {coupling!r}")
    lyap = -2 * k - 0.5 * k**2 * s2
    ms = -4 * k + k**2 * s2
    ss = 0.25 * k**2 * c2 * diff0_sq / (-ms) if ms < 0 else np.inf
    return TwoAgent(
        Condition("two agents (exact): 2k + k^2 s^2/2 > 0 iff a.s.", lyap < 0, -lyap),
        Condition("two agents (exact): 4k - k^2 s^2 > 0 iff m.s.", ms < 0, -ms),
        float(ss),
        lyapunov_exponent=lyap,
        ms_exponent=ms,
    )
