"""A noise model bound to a network: per-channel arrays in the network's channel order.

:meth:`consensus_env.model.noise.NoiseModel.bind` returns a :class:`BoundNoise`
in one of the forms of :data:`BOUND_FORMS`: ``"scalar"`` (``f_ji(x) = sigma_ji x``),
``"matrix"`` (``f_ji(x) = Sigma_ji x``) or ``"function"`` (a general ``f_ji``,
Assumption 2.1).  A form says whether ``f_ji`` is linear, how to evaluate it and
its matrices ``Sigma_ji``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

__all__ = ["BOUND_FORMS", "BoundNoise"]


@dataclass(frozen=True, eq=False)
class BoundNoise:
    """A noise model resolved on a network: per-channel arrays, channel order.

    Attributes
    ----------
    kind : {"scalar", "matrix", "function"}
        ``"scalar"``: ``f_ji(x) = sigma[e] x``; ``"matrix"``:
        ``f_ji(x) = matrices[e] @ x``; ``"function"``: ``function(rel)``.
    coupling : {"independent", "symmetric"}
        Brownian coupling.
    state_dim : int
        ``n``.
    sigma : ndarray, shape (E,) or None
        Scalar intensities (``kind == "scalar"``).
    matrices : ndarray, shape (E, n, n) or None
        Intensity matrices (``kind == "matrix"``).
    function : callable or None
        ``rel (..., E, n) -> (..., E, n)`` (``kind == "function"``).
    sigma_bar : float
        Growth bound of Assumption 2.1 (for linear models the largest
        ``||Sigma_ji||_2``).
    brownian_index : ndarray of int64, shape (E,)
        Brownian motion driving each channel.
    num_brownian : int
        Number of Brownian motions (``E`` or ``M``).
    """

    kind: str
    coupling: str
    state_dim: int
    num_channels: int
    sigma: np.ndarray | None
    matrices: np.ndarray | None
    function: Callable[[np.ndarray], np.ndarray] | None
    sigma_bar: float
    brownian_index: np.ndarray
    num_brownian: int

    @property
    def is_linear(self) -> bool:
        """Whether ``f_ji`` is linear (scalar or matrix)."""
        return BOUND_FORMS[self.kind].linear

    @property
    def is_homogeneous(self) -> bool:
        """Whether ``f_ji(x) = sigma x`` with one ``sigma`` for every channel."""
        return self.kind == "scalar" and bool(np.all(self.sigma == self.sigma[0]))

    @property
    def sigma_min(self) -> float:
        """``underline sigma = min_ji sigma_ji`` (Theorem 4.2); scalar models only."""
        if self.kind != "scalar":
            raise TypeError(
                f"sigma_min is defined for scalar intensities sigma_ji (Theorem 4.2), "
                f"found a {self.kind} noise model"
            )
        return float(self.sigma.min())

    def linear_matrices(self) -> np.ndarray:
        """``Sigma_ji`` of every channel, shape (E, n, n).

        Raises
        ------
        TypeError
            For a nonlinear (function) model, which has no matrix.
        """
        return BOUND_FORMS[self.kind].matrices(self)

    def apply(self, rel: np.ndarray) -> np.ndarray:
        """Evaluate ``f_ji(rel)`` for every channel; ``rel`` has shape (..., E, n)."""
        return BOUND_FORMS[self.kind].apply(self, rel)


class _BoundForm(ABC):
    """How a :class:`BoundNoise` of one ``kind`` evaluates ``f_ji`` and its matrices."""

    linear: ClassVar[bool] = True

    @abstractmethod
    def apply(self, bound: BoundNoise, rel: np.ndarray) -> np.ndarray:
        """``f_ji(rel)`` for every channel; ``rel`` has shape (..., E, n)."""

    @abstractmethod
    def matrices(self, bound: BoundNoise) -> np.ndarray:
        """``Sigma_ji`` of every channel, shape (E, n, n)."""


class _ScalarForm(_BoundForm):
    """``f_ji(x) = sigma[e] x``."""

    def apply(self, bound: BoundNoise, rel: np.ndarray) -> np.ndarray:
        return rel * bound.sigma[:, None].astype(rel.dtype, copy=False)

    def matrices(self, bound: BoundNoise) -> np.ndarray:
        return bound.sigma[:, None, None] * np.eye(bound.state_dim)


class _MatrixForm(_BoundForm):
    """``f_ji(x) = matrices[e] @ x``."""

    def apply(self, bound: BoundNoise, rel: np.ndarray) -> np.ndarray:
        mats = bound.matrices.astype(rel.dtype, copy=False)
        return np.einsum("eab,...eb->...ea", mats, rel)

    def matrices(self, bound: BoundNoise) -> np.ndarray:
        return bound.matrices


class _FunctionForm(_BoundForm):
    """``f_ji(x) = function(rel)`` (nonlinear: no matrix)."""

    linear = False

    def apply(self, bound: BoundNoise, rel: np.ndarray) -> np.ndarray:
        return bound.function(rel)

    def matrices(self, bound: BoundNoise) -> np.ndarray:
        raise TypeError(
            "this result needs linear noise f_ji(x) = Sigma_ji x (Section IV); "
            "found a general nonlinear intensity function"
        )


#: The forms a :class:`BoundNoise` takes, by its ``kind``.
BOUND_FORMS: dict[str, _BoundForm] = {
    "scalar": _ScalarForm(),
    "matrix": _MatrixForm(),
    "function": _FunctionForm(),
}
