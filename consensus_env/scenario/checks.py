"""The checks of scenario field values, each raising ``ValueError`` that names the field.

Every message reads ``scenario field 'key': expected ..., found ...``
(:func:`fail`); the schema (:mod:`consensus_env.scenario.spec`) and the
open-problem fields (:mod:`consensus_env.scenario.open_problem_fields`) check
their values through these functions.
"""

from __future__ import annotations

import math
from typing import Any, NoReturn

import numpy as np

__all__ = [
    "MAX_EPISODE_STEPS",
    "SCALE_LIMIT",
    "choice",
    "fail",
    "integer",
    "number",
    "sigma_value",
    "unique_pairs",
]


def fail(key: str, expected: str, found: Any) -> NoReturn:
    """Raise ``ValueError``: scenario field ``key`` expected ``expected``, found ``found``."""
    raise ValueError(f"scenario field {key!r}: expected {expected}, found {found!r}")


#: Largest magnitude of ``sigma``, ``1 / sigma`` and ``divergence_threshold``:
#: their squares (in ``k*``, the bounds and the divergence test) stay finite.
SCALE_LIMIT = 1e100
#: Most control intervals an episode may have.
MAX_EPISODE_STEPS = 10**9


def number(key: str, value: Any, *, low: float | None = None, strict: bool = False) -> float:
    """A finite real number (not a bool nor a numeric string), ``>= low`` (``>`` if strict)."""
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            pass
        else:
            fail(
                key,
                "a number (YAML 1.1 reads a float without a dot or without a signed exponent, "
                "such as 1e-1 or 1.0e308, as a string: write 0.1, 1.0e-1 or 1.0e+308)",
                value,
            )
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        fail(key, "a number", value)
    try:
        v = float(value)
    except OverflowError:  # an integer of hundreds of digits
        fail(key, "a finite number", f"an integer of {len(str(abs(int(value))))} digits")
    if not math.isfinite(v):
        fail(key, "a finite number", value)
    if low is not None and (v < low or (strict and v == low)):
        fail(key, f"a number {'>' if strict else '>='} {low}", value)
    return v


def unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object that refuses repeated keys (the last one would win silently)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"scenario file: key {key!r} appears twice")
        out[key] = value
    return out


def sigma_value(key: str, value: Any) -> float:
    """A noise level: 0, or in ``[1 / SCALE_LIMIT, SCALE_LIMIT]``."""
    v = number(key, value, low=0.0)
    if v and not 1.0 / SCALE_LIMIT <= v <= SCALE_LIMIT:
        fail(key, f"0 or a number in [{1 / SCALE_LIMIT:g}, {SCALE_LIMIT:g}]", value)
    return v


def integer(key: str, value: Any, low: int) -> int:
    """An integer (not a bool) ``>= low``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        fail(key, "an integer", value)
    if value < low:
        fail(key, f"an integer >= {low}", value)
    return int(value)


def choice(key: str, value: Any, choices: tuple[str, ...]) -> str:
    """One of ``choices``."""
    if value not in choices:
        fail(key, f"one of {choices}", value)
    return str(value)
