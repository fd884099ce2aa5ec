"""The edge of a stable set of gains, by doubling and bisection.

Every m.s. threshold of the package is the upper end ``k_c`` of an interval of
stable gains ``(lo, k_c)`` with a monotone verdict (stable below ``k_c``,
unstable above): the dense engine's ``k_c``, and the thresholds of the
open-problem models (delay, link failures, leader, discrete time).
"""

from __future__ import annotations

import math
from collections.abc import Callable

__all__ = ["stability_edge"]


def stability_edge(
    stable: Callable[[float], bool],
    lo: float,
    hi: float,
    *,
    rtol: float,
    limit: float = math.inf,
) -> float:
    """Upper end ``k_c`` of the stable gains, to relative tolerance ``rtol``.

    Doubles ``hi`` while ``stable(hi)`` (``lo`` follows), returning ``inf`` once
    ``hi > limit``; then bisects ``[lo, hi]`` until ``hi - lo <= rtol * hi`` and
    returns the midpoint.

    Parameters
    ----------
    stable : callable
        ``stable(k)`` is the verdict at gain ``k``, ``True`` on ``(lo, k_c)`` and
        ``False`` above ``k_c``.
    lo : float
        A stable gain, or the left end ``0`` of the stable interval.
    hi : float
        The first gain to try above ``lo``.
    rtol : float
        Relative width of the final bracket.
    limit : float, default inf
        The largest ``hi`` the doubling may reach before ``k_c`` counts as infinite.
    """
    while stable(hi):
        lo, hi = hi, 2.0 * hi
        if hi > limit:
            return math.inf
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return 0.5 * (lo + hi)
