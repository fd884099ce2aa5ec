"""Statistics for heavy-tailed episode returns.

Mean-square returns of this model are heavy-tailed: for two agents the
disagreement is a geometric Brownian motion whose fourth moment is infinite
from ``k > 2/(3 sigma^2)``, so a sample mean can be dominated by a handful of
episodes and its normal (CLT) interval can be too narrow.  This module gives
what a verdict on such returns needs beside the normal interval
(:func:`training.evaluate.mean_ci`):

* :func:`bootstrap_ci` -- a bootstrap interval for the mean
  (``scipy.stats.bootstrap``, BCa by default); with two samples it is the
  *paired* bootstrap of the mean difference (episodes resampled jointly, so
  common random numbers are kept).
* :func:`lower_quantile`, :func:`cvar` -- the lower quantiles and the
  conditional value at risk of the return (the bad tail: returns are
  rewards, higher is better).
* :func:`exceed_fraction` -- the fraction of episodes whose disagreement ever
  rose above its start.
* :func:`tail_summary` -- all of them for one sample, as a flat dict.

Conventions
-----------
Returns ``R`` are rewards.  The cost is ``C = -R``.  The ``p``-quantile of
the cost is ``-q_{1-p}(R)``, so the 90 % and 99 % cost quantiles are the
10 % and 1 % return quantiles, reported as ``return_q10`` and
``return_q01``.  ``CVaR_alpha`` of the return is minus the CVaR of the cost
(Rockafellar and Uryasev),

    CVaR_alpha(C) = min_c { c + E[(C - c)_+] / (1 - alpha) },

which for an empirical sample of size ``n`` is the mean of its worst
``n (1 - alpha)`` costs, the boundary sample counted with the fractional
weight that makes the total weight exactly ``n (1 - alpha)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import stats

__all__ = [
    "bootstrap_ci",
    "cvar",
    "exceed_fraction",
    "lower_quantile",
    "tail_summary",
]

#: Resamples of :func:`bootstrap_ci` (BCa; enough for a 95 % interval's ends).
N_RESAMPLES = 4000


def _sample(x: Any, name: str = "x") -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64).reshape(-1)
    if arr.size == 0:
        raise ValueError(f"{name} must hold at least one value, found an empty array")
    return arr


def bootstrap_ci(
    x: Any,
    y: Any | None = None,
    *,
    confidence: float = 0.95,
    n_resamples: int = N_RESAMPLES,
    method: str = "BCa",
    seed: int = 0,
) -> tuple[float, float]:
    """Bootstrap confidence interval of ``mean(x)`` or, paired, of ``mean(x - y)``.

    Parameters
    ----------
    x : array_like, shape (E,)
        Per-episode values.
    y : array_like, shape (E,), optional
        Values of another policy on the *same* episodes: the interval is for
        the mean paired difference, episodes resampled jointly
        (``scipy.stats.bootstrap(..., paired=True)``).
    confidence : float
        Confidence level in (0, 1).
    n_resamples : int
        Bootstrap resamples.
    method : {"BCa", "percentile", "basic"}
        ``scipy.stats.bootstrap``'s method.
    seed : int
        Seed of the resampling generator (the interval is reproducible).

    Returns
    -------
    (low, high) : tuple of float
        NaN for fewer than 2 values; ``(v, v)`` when every value is ``v``.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), found {confidence!r}")
    a = _sample(x, "x")
    if y is not None:
        b = _sample(y, "y")
        if b.shape != a.shape:
            raise ValueError(
                f"paired samples must have the same length, found {a.size} and {b.size}"
            )
    if a.size < 2:
        return float("nan"), float("nan")
    d = a if y is None else a - b
    if np.all(d == d[0]):
        return float(d[0]), float(d[0])
    rng = np.random.default_rng(seed)
    if y is None:
        res = stats.bootstrap(
            (a,),
            np.mean,
            confidence_level=confidence,
            n_resamples=n_resamples,
            method=method,
            random_state=rng,
        )
    else:

        def mean_diff(u: np.ndarray, v: np.ndarray, axis: int = -1) -> np.ndarray:
            return np.mean(u - v, axis=axis)

        res = stats.bootstrap(
            (a, b),
            mean_diff,
            paired=True,
            confidence_level=confidence,
            n_resamples=n_resamples,
            method=method,
            random_state=rng,
        )
    ci = res.confidence_interval
    return float(ci.low), float(ci.high)


def lower_quantile(x: Any, p: float) -> float:
    """The ``p``-quantile of ``x`` (``numpy.quantile``, linear interpolation)."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be in [0, 1], found {p!r}")
    return float(np.quantile(_sample(x), p))


def cvar(returns: Any, alpha: float = 0.95) -> float:
    """``CVaR_alpha`` of the return: the mean of the worst ``1 - alpha`` fraction.

    Minus the Rockafellar-Uryasev CVaR of the cost ``-R`` on the empirical
    distribution (see the module docstring): the ``m = n (1 - alpha)`` lowest
    returns, the last one weighted by the fractional part of ``m``.
    """
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"alpha must be in [0, 1), found {alpha!r}")
    r = np.sort(_sample(returns, "returns"))
    m = r.size * (1.0 - alpha)
    whole = int(np.floor(m + 1e-12))
    frac = m - whole
    total = r[:whole].sum() + (frac * r[whole] if frac > 1e-12 and whole < r.size else 0.0)
    return float(total / m)


def exceed_fraction(rel_disagreement: Any) -> float:
    """Fraction of episodes whose ``||delta(t)||^2 / ||delta(0)||^2`` ever exceeds 1.

    Parameters
    ----------
    rel_disagreement : array_like, shape (E, T + 1)
        Per-episode disagreement relative to its start at the control times.
    """
    d = np.asarray(rel_disagreement, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] == 0:
        raise ValueError(f"rel_disagreement must have shape (E, T + 1), found {d.shape}")
    return float((d[:, 1:] > 1.0).any(axis=1).mean())


def tail_summary(returns: Any, *, alpha: float = 0.95) -> dict[str, float]:
    """Median, 10 % and 1 % quantiles, ``CVaR_alpha``, worst return of a sample.

    The 10 % / 1 % return quantiles are the 90 % / 99 % quantiles of the cost
    (module docstring).
    """
    r = _sample(returns, "returns")
    return {
        "return_median": float(np.median(r)),
        "return_q10": lower_quantile(r, 0.10),
        "return_q01": lower_quantile(r, 0.01),
        "return_cvar95" if alpha == 0.95 else f"return_cvar{round(100 * alpha)}": cvar(r, alpha),
        "return_min": float(r.min()),
    }
