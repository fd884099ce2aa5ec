"""The judge: a claim's prediction against a measurement becomes a verdict.

:func:`judge` is the one verdict function -- ``holds``, ``holds but loose``
(with the ratio) or ``fails`` -- and :class:`Check` one judged claim on one
case (a row of the report).  No verdict is written by hand.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["LOOSE_RATIO", "RELATIONS", "Z_FAIL", "Adder", "Check", "CheckList", "judge"]

#: What a check recipe is handed to record a claim: :meth:`CheckList.add`.
Adder = Callable[..., None]

#: Relations a check can assert between measured and predicted values.
RELATIONS = ("upper", "lower", "equal", "bool")
#: A holding bound is "loose" when its ratio exceeds this.
LOOSE_RATIO = 1.25
#: Monte Carlo deviations beyond this many standard errors count as failures.
Z_FAIL = 3.0


def _ratio(big: float, small: float) -> float:
    """Looseness of ``small <= big`` as a ratio >= 1 when it holds (sign-aware)."""
    if big == small:
        return 1.0
    if big > 0 and small > 0:
        return big / small
    if big < 0 and small < 0:
        return small / big
    return math.inf


def judge(
    relation: str,
    predicted: float,
    measured: float,
    se: float = 0.0,
    *,
    rtol: float = 1e-6,
    atol: float = 1e-12,
    z: float = Z_FAIL,
    loose: float = LOOSE_RATIO,
) -> tuple[str, float]:
    """The one verdict function.

    Parameters
    ----------
    relation : {"upper", "lower", "equal", "bool"}
        ``"upper"``: the claim is ``measured <= predicted`` (``predicted`` an
        upper bound); ``"lower"``: ``measured >= predicted``; ``"equal"``:
        ``measured == predicted``; ``"bool"``: the truth values agree.
    predicted, measured : float
        The claim's value and the measurement.
    se : float
        Standard error of ``measured`` (0 for exact computations).
    rtol, atol : float
        Numerical tolerance of exact comparisons.
    z : float
        A violation counts only beyond ``z`` standard errors.
    loose : float
        A holding bound with ratio above this is "holds but loose".

    Returns
    -------
    verdict : {"holds", "holds but loose", "fails"}
    ratio : float
        ``predicted / measured`` for an upper bound (sign-aware, >= 1 when
        holding exactly), ``measured / predicted`` for a lower bound and for
        equality; ``1`` or ``0`` for ``"bool"``.
    """
    if relation not in RELATIONS:
        raise ValueError(f"relation must be one of {RELATIONS}, found {relation!r}")
    if relation == "bool":
        ok = bool(predicted) == bool(measured)
        return ("holds" if ok else "fails"), float(ok)
    p, m = float(predicted), float(measured)
    if math.isnan(p) or math.isnan(m):
        return "fails", math.nan
    scale = max(abs(p), abs(m)) if math.isfinite(max(abs(p), abs(m))) else 0.0
    tol = z * float(se) + rtol * scale + atol
    if relation == "upper":
        ok = m <= p + tol
        ratio = _ratio(p, m)
    elif relation == "lower":
        ok = m >= p - tol
        ratio = _ratio(m, p)
    else:
        ok = abs(m - p) <= tol or (m == p)
        ratio = m / p if p != 0 else (1.0 if m == 0 else math.inf)
        return ("holds" if ok else "fails"), ratio
    if not ok:
        return "fails", ratio
    return ("holds but loose" if ratio > loose else "holds"), ratio


@dataclass
class Check:
    """One verified claim on one case (a row of the report)."""

    claim: str
    reference: str
    case: str
    relation: str
    predicted: float
    measured: float
    se: float
    method: str
    verdict: str = ""
    ratio: float = math.nan
    note: str = ""

    def __post_init__(self) -> None:
        self.verdict, self.ratio = judge(self.relation, self.predicted, self.measured, self.se)

    @property
    def verdict_text(self) -> str:
        """Verdict with the ratio for a loose bound."""
        if self.verdict == "holds but loose":
            return f"holds but loose (ratio {self.ratio:.3g})"
        return self.verdict


class CheckList(list):
    """The checks of a run, in the order they were made; :meth:`add` judges one more."""

    def add(
        self,
        claim: str,
        ref: str,
        case: str,
        relation: str,
        predicted: Any,
        measured: Any,
        se: float,
        method: str,
        note: str = "",
        rtol: float = 1e-6,
    ) -> None:
        """Judge ``measured`` against ``predicted`` (with ``se`` and ``rtol``) and keep it."""
        if relation == "bool":
            predicted, measured = bool(predicted), bool(measured)
        c = Check(
            claim,
            ref,
            case,
            relation,
            float(predicted),
            float(measured),
            float(se),
            method,
            note=note,
        )
        if rtol != 1e-6:
            c.verdict, c.ratio = judge(relation, c.predicted, c.measured, c.se, rtol=rtol)
        self.append(c)
