"""A theorem's parsed setting: the network, the bound noise and the standing assumptions.

Every theorem of :mod:`consensus_env.theory` starts with :func:`parse_setting`:
bind the noise to the network (``f_ji`` on the channels ``e = (i <- j)``) and
check, in one order, the assumptions it rests on -- the Brownian coupling
(Assumption 2.2, independent ``w_ji``, or Assumption 4.1, ``w_ji = w_ij``), the
intensity form (``f_ji(x) = Sigma_ji x``, ``sigma_ji x`` or ``sigma x``) and a
connected graph (``l_2(L) > 0``).  A failed assumption raises a
:class:`ValueError` (or a :class:`TypeError` for a nonlinear ``f`` where a linear
``Sigma`` is needed) that names the theorem and the assumption.  The verdicts are
:class:`Condition` objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from consensus_env.model.gains import common_gain_matrix, common_scalar_gain
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel, bind_noise

__all__ = [
    "ANY",
    "INDEPENDENT",
    "INDEPENDENT_CONNECTED",
    "INDEPENDENT_HOMOGENEOUS",
    "INDEPENDENT_HOMOGENEOUS_CONNECTED",
    "INDEPENDENT_LINEAR",
    "INDEPENDENT_SCALAR",
    "LINEAR",
    "SYMMETRIC_HOMOGENEOUS",
    "SYMMETRIC_SCALAR",
    "Assumptions",
    "Condition",
    "Setting",
    "check_connected",
    "computed_spectrum",
    "dense_spectrum",
    "linear_intensities",
    "parse_setting",
    "sym_eigvals",
]


@dataclass(frozen=True)
class Condition:
    """Outcome of a gain condition.

    Attributes
    ----------
    name : str
        The theorem and condition.
    holds : bool
        Whether the condition is satisfied.
    margin : float
        Signed distance to the boundary (``> 0`` iff it holds), in the
        condition's natural units (an eigenvalue or a gain).
    numbers : dict
        The quantities the verdict was computed from.
    """

    name: str
    holds: bool
    margin: float
    numbers: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Assumptions:
    """A theorem's standing assumptions (checked in this order by :func:`parse_setting`).

    Attributes
    ----------
    coupling : {"independent", "symmetric"} or None
        Assumption 2.2 (independent ``w_ji``) or Assumption 4.1 (``w_ji = w_ij``).
    intensity : {"linear", "scalar", "homogeneous"} or None
        ``f_ji(x) = Sigma_ji x``; ``f_ji(x) = sigma_ji x``; ``f_ji(x) = sigma x``.
    connected : bool
        The graph is connected (``l_2(L) > 0``).
    """

    coupling: str | None = None
    intensity: str | None = None
    connected: bool = False


ANY = Assumptions()
LINEAR = Assumptions(intensity="linear")
INDEPENDENT = Assumptions(coupling="independent")
INDEPENDENT_CONNECTED = Assumptions(coupling="independent", connected=True)
INDEPENDENT_LINEAR = Assumptions("independent", "linear", connected=True)
INDEPENDENT_SCALAR = Assumptions("independent", "scalar", connected=True)
INDEPENDENT_HOMOGENEOUS = Assumptions("independent", "homogeneous")
INDEPENDENT_HOMOGENEOUS_CONNECTED = Assumptions("independent", "homogeneous", connected=True)
SYMMETRIC_SCALAR = Assumptions("symmetric", "scalar")
SYMMETRIC_HOMOGENEOUS = Assumptions("symmetric", "homogeneous", connected=True)


@dataclass(frozen=True)
class Setting:
    """One theorem's parsed setting: the network, the bound noise and its intensities.

    Attributes
    ----------
    network : Network
    bound : BoundNoise
    state_dim : int
    theorem : str
        Named in every error message.
    intensities : ndarray, float or None
        ``Sigma_ji`` (E, n, n) for ``"linear"``, ``sigma_ji`` (E,) for
        ``"scalar"``, ``sigma`` for ``"homogeneous"``, else ``None``.
    """

    network: Network
    bound: BoundNoise
    state_dim: int
    theorem: str
    intensities: Any = None

    @property
    def num_agents(self) -> int:
        """``N``."""
        return self.network.num_agents

    def gain_matrix(self, gain: Any) -> np.ndarray:
        """The common gain ``K`` (n, n) (:func:`~consensus_env.model.gains.common_gain_matrix`)."""
        return common_gain_matrix(gain, self.state_dim)

    def scalar_gain(self, gain: Any) -> float:
        """``k`` of a gain ``K = k I_n``, else a ``ValueError`` naming the theorem."""
        return common_scalar_gain(gain, self.state_dim, self.theorem)


def parse_setting(
    network: Network,
    noise: NoiseModel | BoundNoise,
    state_dim: int,
    theorem: str,
    assumptions: Assumptions = ANY,
) -> Setting:
    """Bind ``noise`` and check a theorem's standing ``assumptions``, in one order.

    Raises
    ------
    ValueError
        An assumption fails (coupling first, then the intensity, then the graph).
    TypeError
        A nonlinear ``f`` where ``"linear"`` is assumed, or bad argument types.
    """
    coupling, intensity, connected = (
        assumptions.coupling,
        assumptions.intensity,
        assumptions.connected,
    )
    bound = bind_noise(network, noise, state_dim)
    if coupling is not None:
        _coupling(bound, coupling, theorem)
    values: Any = None
    if intensity == "linear":
        values = linear_intensities(bound, theorem)
    elif intensity == "scalar":
        values = _scalar_sigma(bound, theorem)
    elif intensity == "homogeneous":
        values = _homogeneous_sigma(bound, theorem)
    elif intensity is not None:
        raise ValueError(f"unknown intensity assumption {intensity!r}")
    if connected:
        check_connected(network, theorem)
    return Setting(network, bound, state_dim, theorem, values)


def computed_spectrum(network: Network) -> Any:
    """``network.spectrum()``, refusing one whose sparse eigensolver gave up
    (``computed=False``: ``l_2``/``l_N`` are ``nan``), so no result is silently ``nan``."""
    spec = network.spectrum()
    if not spec.computed:
        raise ValueError(
            f"the Laplacian spectrum of {network.name} (N = {network.num_agents}) was not "
            "computed (the sparse eigensolver did not converge within its cap); this result "
            "needs l_2 and l_N"
        )
    return spec


def check_connected(network: Network, theorem: str) -> None:
    if not network.is_connected or computed_spectrum(network).lambda2 <= 1e-12:
        raise ValueError(f"{theorem} assumes a connected graph (l_2(L) > 0); the graph is not")


def _coupling(bound: BoundNoise, required: str, theorem: str) -> None:
    if bound.coupling != required:
        assumption = (
            "Assumption 2.2 (independent w_ji)"
            if required == "independent"
            else ("Assumption 4.1 (symmetric w_ji = w_ij)")
        )
        raise ValueError(
            f"{theorem} assumes {assumption}; the noise has coupling={bound.coupling!r}"
        )


def linear_intensities(bound: BoundNoise, theorem: str) -> np.ndarray:
    if not bound.is_linear:
        raise TypeError(
            f"{theorem} needs linear noise f_ji(x) = Sigma_ji x; found a nonlinear function"
        )
    return bound.linear_matrices()


def _scalar_sigma(bound: BoundNoise, theorem: str) -> np.ndarray:
    if bound.kind != "scalar":
        raise ValueError(
            f"{theorem} assumes scalar intensities f_ji(x) = sigma_ji x; found {bound.kind} noise"
        )
    return bound.sigma


def _homogeneous_sigma(bound: BoundNoise, theorem: str) -> float:
    sig = _scalar_sigma(bound, theorem)
    if not np.all(sig == sig[0]):
        raise ValueError(f"{theorem} assumes homogeneous noise f_ji(x) = sigma x; sigma_ji vary")
    if sig[0] <= 0:
        raise ValueError(f"{theorem} assumes sigma > 0, found {sig[0]}")
    return float(sig[0])


def dense_spectrum(network: Network) -> tuple[np.ndarray, np.ndarray]:
    sp_ = network.spectrum()
    if sp_.phi is None:
        raise ValueError("the theory toolkit needs the dense spectrum (N <= DENSE_SPECTRUM_LIMIT)")
    return sp_.eigenvalues[1:], sp_.phi


def sym_eigvals(m: np.ndarray) -> np.ndarray:
    return np.linalg.eigvalsh(0.5 * (m + m.T))
