"""Interleaved timing of anchor ratios on a shared machine.

A ratio ``t_A / t_B`` measured as two separate blocks moves with the machine's
load between the blocks.  Here both sides are timed in the same process,
alternately (A B A B ...), over ``rounds`` rounds; each round gives one ratio
and the result is the median ratio with its spread (the range of the per-round
ratios, and the interquartile range).  A ratio whose median moved from a
previous run's by more than the larger of the two spreads is *flagged*: it
changed beyond what the load explains, and is not to be committed as a
number without a look.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["flag_moved", "interleaved_ratio", "load_average", "per_call"]


def load_average() -> list[float]:
    """1, 5 and 15 minute load averages (empty where the platform has none)."""
    try:
        return [float(v) for v in os.getloadavg()]
    except OSError:  # pragma: no cover - not on Linux
        return []


def per_call(fn: Callable[[], Any], number: int) -> float:
    """Seconds per call of ``fn`` over ``number`` back-to-back calls."""
    t0 = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - t0) / number


def interleaved_ratio(
    a: Callable[[], Any],
    b: Callable[[], Any],
    *,
    number_a: int,
    number_b: int,
    rounds: int = 7,
    warmup: bool = True,
) -> dict[str, Any]:
    """Median over ``rounds`` of ``t_a / t_b``, each round timing ``a`` then ``b``.

    Parameters
    ----------
    a, b : callable
        The two sides (no arguments).
    number_a, number_b : int
        Calls per round of each side (per-call time is the round's mean).
    rounds : int
        At least 5.

    Returns
    -------
    dict
        ``ratio`` (median), ``ratio_min``, ``ratio_max``, ``ratio_iqr``
        (``[q25, q75]``), ``spread`` (``ratio_max - ratio_min``), ``a_s`` and
        ``b_s`` (median seconds per call), ``rounds``, ``load_average``.
    """
    if rounds < 5:
        raise ValueError(f"rounds must be >= 5, found {rounds}")
    if warmup:
        a()
        b()
    ta, tb = [], []
    for _ in range(rounds):
        ta.append(per_call(a, number_a))
        tb.append(per_call(b, number_b))
    ratios = np.asarray(ta) / np.asarray(tb)
    q25, q75 = np.percentile(ratios, [25, 75])
    return {
        "ratio": float(np.median(ratios)),
        "ratio_min": float(ratios.min()),
        "ratio_max": float(ratios.max()),
        "ratio_iqr": [float(q25), float(q75)],
        "spread": float(ratios.max() - ratios.min()),
        "a_s": float(np.median(ta)),
        "b_s": float(np.median(tb)),
        "rounds": int(rounds),
        "load_average": load_average(),
    }


def flag_moved(new: dict[str, Any], old: dict[str, Any] | None) -> bool:
    """True if ``new["ratio"]`` moved from ``old["ratio"]`` by more than the spread
    of either run (``None`` or a record without a ratio: nothing to compare, False)."""
    if not old or "ratio" not in old or "spread" not in old:
        return False
    limit = max(float(new["spread"]), float(old["spread"]))
    return abs(float(new["ratio"]) - float(old["ratio"])) > limit
