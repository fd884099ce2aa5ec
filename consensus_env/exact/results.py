"""The results of the exact engine: the m.s. verdict, Euler-Maruyama moments, gain optima."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["EMMoments", "GainOptimum", "MSStability"]


class MSStability:
    """Exact mean-square verdict from the spectral abscissa of the ``P`` generator.

    Attributes
    ----------
    stable : bool
        ``E||delta(t)||^2 -> 0`` for every ``delta(0)`` (abscissa < 0).
    abscissa : float
        ``alpha = max Re spec(L_P)``; ``E||delta(t)||^2 ~ e^{alpha t}``.  It may
        be computed on first access (:meth:`MomentEngine.stability` settles the
        verdict without an eigendecomposition where it can).
    rate : float
        ``-alpha``, the exact m.s. exponential decay rate of ``E||delta||^2``.
    """

    __slots__ = ("_abscissa", "_compute", "stable")

    def __init__(
        self,
        stable: bool,
        abscissa: float | None = None,
        rate: float | None = None,
        *,
        compute: Callable[[], float] | None = None,
    ) -> None:
        if abscissa is None and compute is None:
            raise TypeError("MSStability needs an abscissa or a function computing it")
        if abscissa is not None and rate is not None and rate != -abscissa:
            raise ValueError(f"rate must be -abscissa, found rate={rate}, abscissa={abscissa}")
        object.__setattr__(self, "stable", bool(stable))
        object.__setattr__(self, "_abscissa", None if abscissa is None else float(abscissa))
        object.__setattr__(self, "_compute", compute)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("MSStability is immutable")

    @property
    def abscissa(self) -> float:
        if self._abscissa is None:
            object.__setattr__(self, "_abscissa", float(self._compute()))
            object.__setattr__(self, "_compute", None)
        return self._abscissa

    @property
    def rate(self) -> float:
        return -self.abscissa

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MSStability):
            return NotImplemented
        return (self.stable, self.abscissa) == (other.stable, other.abscissa)

    def __hash__(self) -> int:
        return hash((self.stable, self.abscissa))

    def __reduce__(self) -> tuple:
        return (MSStability, (self.stable, self.abscissa))  # pickles the computed value

    def __repr__(self) -> str:
        return f"MSStability(stable={self.stable}, abscissa={self.abscissa!r}, rate={self.rate!r})"


@dataclass(frozen=True)
class EMMoments:
    """Exact moments of the Euler-Maruyama chain (recursion (EM)).

    Attributes
    ----------
    times : ndarray, shape (steps + 1,)
        ``k h``.
    msd : ndarray, shape (steps + 1,)
        ``E||delta_k||^2``.
    drift_ms : ndarray, shape (steps + 1,)
        ``E||avg x_k - avg x_0||^2``.
    """

    times: np.ndarray
    msd: np.ndarray
    drift_ms: np.ndarray


@dataclass(frozen=True)
class GainOptimum:
    """Result of a gain optimiser.

    Attributes
    ----------
    gain : float or ndarray
        The optimal constant gain ``k``, schedule ``(S,)`` or per-agent gains ``(N,)``.
    value : float
        Objective at the optimum (a decay rate is reported as the rate, to be
        maximised; costs are to be minimised).
    objective : str
        What was optimised.
    success : bool
        Optimiser success flag.
    """

    gain: Any
    value: float
    objective: str
    success: bool
