"""Checks of the open-problem parameters that scenarios validate before any model is built.

They need numpy alone, so that validating a scenario (every ``gym.make``) does not
load the models of this package and their scipy solvers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["check_delay"]


def check_delay(tau: Any) -> int:
    """``tau`` as a non-negative integer number of steps, else a clear error."""
    if isinstance(tau, bool) or not isinstance(tau, int | np.integer):
        if isinstance(tau, float) and tau.is_integer():
            return check_delay(int(tau))
        raise TypeError(f"delay tau must be an integer number of steps, found {tau!r}")
    if tau < 0:
        raise ValueError(f"delay tau must be >= 0 steps, found {tau}")
    return int(tau)
