"""Noise intensity models ``f_ji`` and the Brownian coupling of the channels.

Agent ``i`` measures neighbour ``j`` as ``y_ji = x_j + f_ji(x_j - x_i) xi_ji``
(paper, eq. (2)), one scalar Brownian motion ``w_ji`` per channel.  Every model
satisfies Assumption 2.1, ``||f_ji(x)|| <= sigma_bar ||x||``:

* :class:`HomogeneousNoise` -- ``f_ji(x) = sigma x`` (Corollary 4.1).
* :class:`ChannelNoise` -- ``f_ji(x) = sigma_ji x`` (Theorem 4.2).
* :class:`MatrixNoise` -- ``f_ji(x) = Sigma_ji x`` (Theorem 4.1).
* :class:`FunctionNoise` -- a vectorised callable with a declared ``sigma_bar``
  (Theorems 3.1-3.2).
* :func:`log_quantizer` (Remark 2.1) and :func:`gaussian_fading` (Remark 2.2).

``coupling="independent"`` draws one Brownian motion per directed channel
(Assumption 2.2), ``"symmetric"`` one per undirected link (Assumption 4.1).
:meth:`NoiseModel.bind` resolves a model on a network into a
:class:`~consensus_env.model.bound_noise.BoundNoise`; :func:`bind_noise` binds or
checks either.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import Any, Literal

import numpy as np

from consensus_env.model.bound_noise import BoundNoise
from consensus_env.model.network import Network

__all__ = [
    "COUPLINGS",
    "ChannelNoise",
    "Coupling",
    "FunctionNoise",
    "HomogeneousNoise",
    "MatrixNoise",
    "NoiseModel",
    "bind_noise",
    "gaussian_fading",
    "log_quantizer",
]

Coupling = Literal["independent", "symmetric"]
COUPLINGS: tuple[str, ...] = ("independent", "symmetric")


def _check_coupling(coupling: Any) -> str:
    if coupling not in COUPLINGS:
        raise ValueError(f"coupling must be one of {COUPLINGS}, found {coupling!r}")
    return str(coupling)


def _check_sigma_values(name: str, values: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} must be finite, found NaN or inf")
    if np.any(values < 0):
        raise ValueError(f"{name} must be >= 0, found {float(values.min())}")
    return values


class NoiseModel(ABC):
    """Abstract noise intensity model; see the module docstring."""

    coupling: str

    @abstractmethod
    def bind(self, network: Network, state_dim: int = 1) -> BoundNoise:
        """Resolve the model on ``network`` for states in ``R^state_dim``."""

    def _brownian(self, network: Network) -> tuple[np.ndarray, int]:
        if self.coupling == "independent":
            return np.arange(network.num_channels, dtype=np.int64), network.num_channels
        return network.channel_link, network.num_links

    def _bound(
        self,
        network: Network,
        state_dim: int,
        *,
        kind: str,
        sigma: np.ndarray | None = None,
        matrices: np.ndarray | None = None,
        function: Callable[[np.ndarray], np.ndarray] | None = None,
        sigma_bar: float,
    ) -> BoundNoise:
        index, count = self._brownian(network)
        return BoundNoise(
            kind=kind,
            coupling=self.coupling,
            state_dim=state_dim,
            num_channels=network.num_channels,
            sigma=sigma,
            matrices=matrices,
            function=function,
            sigma_bar=float(sigma_bar),
            brownian_index=index,
            num_brownian=count,
        )


def _check_state_dim(state_dim: Any) -> int:
    if isinstance(state_dim, bool) or not isinstance(state_dim, int | np.integer):
        raise TypeError(f"state_dim must be an integer, found {state_dim!r}")
    if state_dim < 1:
        raise ValueError(f"state_dim must be >= 1, found {state_dim}")
    return int(state_dim)


class HomogeneousNoise(NoiseModel):
    """Homogeneous linear intensity ``f_ji(x) = sigma x`` (Corollary 4.1).

    Parameters
    ----------
    sigma : float
        Noise coefficient ``sigma >= 0``.
    coupling : {"independent", "symmetric"}
        Brownian coupling.
    """

    def __init__(self, sigma: float, coupling: Coupling = "independent") -> None:
        try:
            s = float(sigma)
        except (TypeError, ValueError):
            raise TypeError(f"sigma must be a real number, found {sigma!r}") from None
        _check_sigma_values("sigma", np.array([s]))
        self.sigma = s
        self.coupling = _check_coupling(coupling)

    def bind(self, network: Network, state_dim: int = 1) -> BoundNoise:
        n = _check_state_dim(state_dim)
        sig = np.full(network.num_channels, self.sigma)
        return self._bound(network, n, kind="scalar", sigma=sig, sigma_bar=self.sigma)

    def __repr__(self) -> str:
        return f"HomogeneousNoise(sigma={self.sigma:g}, coupling={self.coupling!r})"


def _per_channel(
    name: str, values: Any, network: Network, item_shape: tuple[int, ...]
) -> np.ndarray:
    """Per-channel values from a scalar/item, an (E, ...) array, an (N, N, ...)
    array indexed ``[receiver, sender]`` or a ``{(receiver, sender): value}`` dict."""
    e, n_agents = network.num_channels, network.num_agents
    if isinstance(values, Mapping):
        out = np.full((e, *item_shape), np.nan)
        for key, val in values.items():
            try:
                i, j = (int(v) for v in key)
            except (TypeError, ValueError):
                raise ValueError(
                    f"{name} dict keys must be (receiver, sender) pairs, found {key!r}"
                ) from None
            try:
                idx = network.channel_index(i, j)
            except (KeyError, IndexError):
                raise ValueError(
                    f"{name} given for ({i}, {j}), which is not a channel of the network"
                ) from None
            arr = np.asarray(val, dtype=np.float64)
            if arr.shape != item_shape:
                raise ValueError(f"{name}[{key}] must have shape {item_shape}, found {arr.shape}")
            out[idx] = arr
        missing = np.flatnonzero(np.isnan(out.reshape(e, -1)).any(axis=1))
        if missing.size:
            r, s = network.receivers[missing[0]], network.senders[missing[0]]
            raise ValueError(
                f"{name} dict misses {missing.size} channel(s), e.g. (receiver, sender) = "
                f"({r}, {s}); give every channel"
            )
        return out
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape == item_shape:
        return np.broadcast_to(arr, (e, *item_shape)).copy()
    if arr.shape == (e, *item_shape):
        return arr.copy()
    if arr.shape == (n_agents, n_agents, *item_shape):
        mask = np.ones((n_agents, n_agents), dtype=bool)
        mask[network.receivers, network.senders] = False
        extra = arr[mask].reshape(-1)
        if np.any(extra != 0):
            raise ValueError(
                f"{name} is nonzero for pairs that are not channels of the network; "
                f"a (N, N, ...) array is indexed [receiver, sender] and must be zero off the graph"
            )
        return arr[network.receivers, network.senders].copy()
    raise ValueError(
        f"{name} must have shape {item_shape} (shared), ({e}, *{item_shape}) "
        f"(per channel, network order) or ({n_agents}, {n_agents}, *{item_shape}) "
        f"(indexed [receiver, sender]); found {arr.shape}"
    )


class ChannelNoise(NoiseModel):
    """Per-channel scalar intensity ``f_ji(x) = sigma_ji x`` (Theorem 4.2).

    Parameters
    ----------
    sigma : float, array_like or dict
        ``sigma_ji >= 0``: a scalar; an array of shape (E,) in the network's
        channel order; an (N, N) array indexed ``[i, j]`` = agent ``i``
        measuring ``j`` (zero off the graph); or ``{(i, j): sigma_ji}``.
    coupling : {"independent", "symmetric"}
        Brownian coupling.
    """

    def __init__(self, sigma: Any, coupling: Coupling = "independent") -> None:
        self.sigma = sigma
        self.coupling = _check_coupling(coupling)
        if not isinstance(sigma, Mapping):
            _check_sigma_values("sigma", np.asarray(sigma, dtype=np.float64))

    def bind(self, network: Network, state_dim: int = 1) -> BoundNoise:
        n = _check_state_dim(state_dim)
        sig = _check_sigma_values("sigma", _per_channel("sigma", self.sigma, network, ()))
        return self._bound(network, n, kind="scalar", sigma=sig, sigma_bar=float(sig.max()))

    def __repr__(self) -> str:
        return f"ChannelNoise(sigma=..., coupling={self.coupling!r})"


class MatrixNoise(NoiseModel):
    """Per-channel matrix intensity ``f_ji(x) = Sigma_ji x`` (Theorem 4.1).

    Non-diagonal ``Sigma_ji`` couple the state components (remark after
    Theorem 4.1).  ``sigma_bar`` is ``max_ji ||Sigma_ji||_2``.

    Parameters
    ----------
    matrices : array_like or dict
        One ``(n, n)`` matrix for all channels; ``(E, n, n)`` in channel
        order; ``(N, N, n, n)`` indexed ``[i, j]``; or ``{(i, j): Sigma_ji}``.
    coupling : {"independent", "symmetric"}
        Brownian coupling.
    """

    def __init__(self, matrices: Any, coupling: Coupling = "independent") -> None:
        self.matrices = matrices
        self.coupling = _check_coupling(coupling)

    def bind(self, network: Network, state_dim: int = 1) -> BoundNoise:
        n = _check_state_dim(state_dim)
        mats = _per_channel("Sigma", self.matrices, network, (n, n))
        if not np.all(np.isfinite(mats)):
            raise ValueError("Sigma matrices must be finite, found NaN or inf")
        sigma_bar = float(np.linalg.norm(mats, ord=2, axis=(1, 2)).max())
        return self._bound(network, n, kind="matrix", matrices=mats, sigma_bar=sigma_bar)

    def __repr__(self) -> str:
        return f"MatrixNoise(coupling={self.coupling!r})"


def _read_only_input(
    function: Callable[[np.ndarray], np.ndarray],
) -> Callable[[np.ndarray], np.ndarray]:
    """``function`` called on a read-only view of its argument."""

    def call(rel: np.ndarray) -> np.ndarray:
        view = rel.view()
        view.flags.writeable = False
        return function(view)

    call.__name__ = getattr(function, "__name__", "f")
    call.__wrapped__ = function  # type: ignore[attr-defined]
    return call


class FunctionNoise(NoiseModel):
    """General intensity ``f_ji`` given as a vectorised callable (Assumption 2.1).

    Parameters
    ----------
    function : callable
        ``function(rel) -> f`` where ``rel`` has shape ``(..., E, n)`` (the
        relative states ``x_j - x_i`` of every channel, network order) and the
        result has the same shape.  It must satisfy ``||f_ji(x)|| <=
        sigma_bar ||x||``.
    sigma_bar : float
        The declared growth bound ``sigma_bar >= 0``.
    coupling : {"independent", "symmetric"}
        Brownian coupling.

    Notes
    -----
    :meth:`bind` calls the function once on random probes and rejects a
    result of the wrong shape, a non-finite result, or one that violates the
    declared bound.  The function always receives a *read-only* view of the
    relative states: one that writes into its input (``out=rel``) raises
    NumPy's ``ValueError`` instead of corrupting the drift.
    """

    def __init__(
        self,
        function: Callable[[np.ndarray], np.ndarray],
        sigma_bar: float,
        coupling: Coupling = "independent",
    ) -> None:
        if not callable(function):
            raise TypeError(f"function must be callable, found {type(function).__name__}")
        sb = float(sigma_bar)
        _check_sigma_values("sigma_bar", np.array([sb]))
        self.function = function
        self.sigma_bar = sb
        self.coupling = _check_coupling(coupling)

    def bind(self, network: Network, state_dim: int = 1) -> BoundNoise:
        n = _check_state_dim(state_dim)
        probe = np.random.default_rng(0).standard_normal((3, network.num_channels, n))
        function = _read_only_input(self.function)
        out = np.asarray(function(probe))
        if out.shape != probe.shape:
            raise ValueError(
                f"the intensity function must return the shape of its input "
                f"(batch, E, n) = {probe.shape}, found {out.shape}"
            )
        if not np.all(np.isfinite(out)):
            raise ValueError("the intensity function returned NaN or inf on a finite input")
        ratio = np.linalg.norm(out, axis=-1) / np.linalg.norm(probe, axis=-1)
        if ratio.max() > self.sigma_bar * (1 + 1e-9) + 1e-12:
            raise ValueError(
                f"the intensity function violates its declared bound ||f(x)|| <= "
                f"sigma_bar ||x|| (Assumption 2.1): ratio {ratio.max():.4g} > "
                f"sigma_bar = {self.sigma_bar:g}"
            )
        return self._bound(
            network, n, kind="function", function=function, sigma_bar=self.sigma_bar
        )

    def __repr__(self) -> str:
        name = getattr(self.function, "__name__", "f")
        return f"FunctionNoise({name}, sigma_bar={self.sigma_bar:g}, coupling={self.coupling!r})"


def log_quantizer(rho: float, coupling: Coupling = "independent") -> HomogeneousNoise:
    """Logarithmic quantiser of Remark 2.1 as relative-state-dependent noise.

    A logarithmic quantiser with density ``rho in (0, 1)`` (levels
    ``{+-rho^k u0}``) satisfies ``q(v) = v (1 + Delta)`` with
    ``|Delta| <= delta = (1 - rho) / (1 + rho)`` (sector bound).  In the
    stochastic framework of the paper ``Delta`` is white noise, so the
    quantised relative measurement is ``z_ji = (x_j - x_i)(1 + delta xi_ji)``:
    homogeneous noise with ``sigma = delta``.

    Parameters
    ----------
    rho : float
        Quantiser density, ``0 < rho < 1`` (larger is finer).
    coupling : {"independent", "symmetric"}
        Brownian coupling.
    """
    r = float(rho)
    if not 0.0 < r < 1.0:
        raise ValueError(f"quantiser density rho must lie in (0, 1), found {rho!r}")
    return HomogeneousNoise((1.0 - r) / (1.0 + r), coupling=coupling)


def gaussian_fading(
    network: Network, mean: Any, std: Any, coupling: Coupling = "independent"
) -> tuple[Network, ChannelNoise]:
    """Gaussian fading channels of Remark 2.2.

    A fading channel measures ``z_ji = xi_ji (x_j - x_i)`` with
    ``xi_ji ~ N(mu_ji, s_ji^2)``, i.e. ``mu_ji (x_j - x_i) + Delta_ji (x_j - x_i)``
    with zero-mean ``Delta_ji``.  Merging ``mu_ji`` into the adjacency weight
    gives the model of the paper on the weighted graph ``a_ij mu_ji`` with
    per-channel intensity ``sigma_ji = s_ji / mu_ji``.

    Parameters
    ----------
    network : Network
        The 0-1 communication graph.
    mean : float or array_like
        Channel gain means ``mu_ji > 0`` (any per-channel format of
        :class:`ChannelNoise`); must be symmetric so that the weighted graph
        stays undirected.
    std : float or array_like
        Standard deviations ``s_ji >= 0``.
    coupling : {"independent", "symmetric"}
        Brownian coupling.

    Returns
    -------
    network : Network
        The reweighted network.
    noise : ChannelNoise
        ``sigma_ji = s_ji / mu_ji``.
    """
    mu = _per_channel("mean", mean, network, ())
    s = _check_sigma_values("std", _per_channel("std", std, network, ()))
    if not np.all(np.isfinite(mu)) or np.any(mu <= 0):
        raise ValueError("fading means mu_ji must be finite and > 0")
    n = network.num_agents
    weighted = np.zeros((n, n))
    weighted[network.receivers, network.senders] = network.weights * mu
    net = Network.from_adjacency(weighted, name=f"{network.name} (fading)")
    return net, ChannelNoise(s / mu, coupling=coupling)


def bind_noise(network: Network, noise: NoiseModel | BoundNoise, state_dim: int) -> BoundNoise:
    """The noise of ``network`` in ``R^state_dim``: bind a model, or check a bound one.

    Raises
    ------
    TypeError
        ``network`` is not a :class:`~consensus_env.model.network.Network`, or
        ``noise`` is neither a :class:`NoiseModel` nor a :class:`BoundNoise`.
    ValueError
        A :class:`BoundNoise` bound for another network or ``state_dim``.
    """
    if not isinstance(network, Network):
        raise TypeError(f"network must be a Network, found {type(network).__name__}")
    if isinstance(noise, NoiseModel):
        return noise.bind(network, state_dim)
    if isinstance(noise, BoundNoise):
        if noise.state_dim != state_dim or noise.num_channels != network.num_channels:
            raise ValueError("noise was bound for another network or state_dim")
        return noise
    raise TypeError(f"noise must be a NoiseModel or BoundNoise, found {type(noise).__name__}")
