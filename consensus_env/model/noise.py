"""Noise intensity models ``f_ji`` and the Brownian coupling of the channels.

Agent ``i`` measures neighbour ``j`` as (paper, eq. (2))::

    y_ji = x_j + f_ji(x_j - x_i) xi_ji,       int_0^t xi_ji ds = w_ji(t),

with ``f_ji: R^n -> R^n`` and one *scalar* Brownian motion ``w_ji`` per
channel, shared by the ``n`` components of ``f_ji(x_j - x_i)``.

Intensity models (all satisfy Assumption 2.1, ``||f_ji(x)|| <= sigma_bar ||x||``):

* :class:`HomogeneousNoise` -- ``f_ji(x) = sigma x`` (Corollary 4.1).
* :class:`ChannelNoise` -- ``f_ji(x) = sigma_ji x`` (Theorem 4.2).
* :class:`MatrixNoise` -- ``f_ji(x) = Sigma_ji x`` with ``Sigma_ji`` an
  ``n x n`` matrix that may couple state components (Theorem 4.1).
* :class:`FunctionNoise` -- a general vectorised callable with a declared
  growth bound ``sigma_bar`` (Assumption 2.1, Theorems 3.1-3.2).
* :func:`log_quantizer` -- Remark 2.1, logarithmic quantisation as white noise.
* :func:`gaussian_fading` -- Remark 2.2, Gaussian fading channels.

Brownian coupling (``coupling=``):

* ``"independent"`` -- one Brownian motion per directed channel (Assumption 2.2).
* ``"symmetric"`` -- one per undirected link, ``w_ji = w_ij`` (Assumption 4.1).

A model is network-agnostic; :meth:`NoiseModel.bind` resolves it against a
:class:`~consensus_env.model.network.Network` and state dimension ``n`` into a
:class:`BoundNoise` holding per-channel arrays in the network's channel order,
in one of the forms of :data:`BOUND_FORMS` (``"scalar"``, ``"matrix"``,
``"function"``).

Named noise kinds (:data:`NOISE_KINDS`) turn the plain fields of a
:class:`NoiseSpec` (a scenario's ``noise``, ``sigma``, ``sigma_links``, ...) into a
model: ``"homogeneous"``, ``"channel"``, ``"matrix"`` and ``"log_quantizer"``.
A new kind is one :class:`NoiseKind` subclass and one :func:`register_noise_kind`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Protocol

import numpy as np

from consensus_env.model.bound_noise import BOUND_FORMS, BoundNoise
from consensus_env.model.network import Network

__all__ = [
    "BOUND_FORMS",
    "COUPLINGS",
    "NOISE_KINDS",
    "BoundNoise",
    "ChannelNoise",
    "Coupling",
    "FunctionNoise",
    "HomogeneousNoise",
    "MatrixNoise",
    "NoiseFields",
    "NoiseKind",
    "NoiseModel",
    "NoiseSpec",
    "NoiseSpecError",
    "bind_noise",
    "gaussian_fading",
    "log_quantizer",
    "register_noise_kind",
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


class NoiseFields(Protocol):
    """The attributes a :class:`NoiseKind` reads: a :class:`NoiseSpec` or a scenario."""

    sigma: float
    coupling: str
    sigma_links: Sequence[Sequence[float]]
    sigma_matrix: Any
    quantizer_rho: float
    sigma_range: tuple[float, float] | None


class NoiseSpecError(ValueError):
    """A :class:`NoiseSpec` that does not fit the network it is built on."""


@dataclass(frozen=True)
class NoiseSpec:
    """The plain-data description of a noise model (a scenario's noise fields).

    Parameters
    ----------
    kind : str
        A key of :data:`NOISE_KINDS`.
    sigma : float
        Homogeneous (or default per-channel) coefficient.
    coupling : {"independent", "symmetric"}
        Brownian coupling.
    sigma_links : sequence of [i, j, sigma]
        Per-link overrides (``kind="channel"``).
    sigma_matrix : array_like, optional
        ``Sigma`` shared by every channel (``kind="matrix"``).
    quantizer_rho : float
        Quantiser density (``kind="log_quantizer"``).
    sigma_range : (float, float), optional
        Range a per-episode ``sigma`` is drawn from (kinds with ``random_sigma``).
    """

    kind: str = "homogeneous"
    sigma: float = 0.5
    coupling: str = "independent"
    sigma_links: Sequence[Sequence[float]] = ()
    sigma_matrix: Any = None
    quantizer_rho: float = 0.5
    sigma_range: tuple[float, float] | None = None

    @property
    def noise_kind(self) -> NoiseKind:
        """The registered :class:`NoiseKind` of ``kind``."""
        kind = NOISE_KINDS.get(self.kind) if isinstance(self.kind, str) else None
        if kind is None:
            raise ValueError(f"noise kind must be one of {list(NOISE_KINDS)}, found {self.kind!r}")
        return kind

    def model(self, network: Callable[[], Network]) -> NoiseModel:
        """The noise model at the nominal ``sigma`` (:meth:`NoiseKind.model`)."""
        return self.noise_kind.model(self, network)

    @property
    def sigma_bar(self) -> float:
        """Largest growth rate ``sigma_bar`` of Assumption 2.1 the spec can produce."""
        return self.noise_kind.sigma_bar(self)


class NoiseKind(ABC):
    """A named way to build a :class:`NoiseModel` from a :class:`NoiseSpec`.

    Attributes
    ----------
    name : str
        The key in :data:`NOISE_KINDS` (a scenario's ``noise`` value).
    exclusive : tuple of str
        The :class:`NoiseSpec` fields only this kind may set: a non-empty value
        under another kind is refused (``sigma_links`` outside ``"channel"``).
    per_link : bool
        Intensities tied to the links of one fixed graph (no redrawn graphs).
    random_sigma : bool
        Accepts a ``sigma`` redrawn each episode (``sigma_range``, scaling the model).
    """

    name: ClassVar[str]
    exclusive: ClassVar[tuple[str, ...]] = ()
    per_link: ClassVar[bool] = False
    random_sigma: ClassVar[bool] = False

    def problem(self, spec: NoiseFields, state_dim: int) -> tuple[str, str, Any] | None:
        """``(field, expected, found)`` for a field value this kind refuses, else ``None``."""
        return None

    @abstractmethod
    def model(self, spec: NoiseFields, network: Callable[[], Network]) -> NoiseModel:
        """The model at the nominal ``sigma``; ``network()`` builds the graph if needed.

        Raises
        ------
        NoiseSpecError
            A field that does not fit the network.
        """

    @abstractmethod
    def sigma_bar(self, spec: NoiseFields) -> float:
        """``sigma_bar`` (Assumption 2.1) of the spec, the largest over ``sigma_range``."""


class HomogeneousKind(NoiseKind):
    """``"homogeneous"``: ``f_ji(x) = sigma x`` (Corollary 4.1), ``sigma`` redrawable."""

    name = "homogeneous"
    random_sigma = True

    def model(self, spec: NoiseFields, network: Callable[[], Network]) -> NoiseModel:
        return HomogeneousNoise(spec.sigma, spec.coupling)

    def sigma_bar(self, spec: NoiseFields) -> float:
        return float(spec.sigma if spec.sigma_range is None else spec.sigma_range[1])


class ChannelKind(NoiseKind):
    """``"channel"``: ``sigma_ji = sigma`` on every link but the ``sigma_links`` (Theorem 4.2)."""

    name = "channel"
    exclusive = ("sigma_links",)
    per_link = True

    def model(self, spec: NoiseFields, network: Callable[[], Network]) -> NoiseModel:
        adj = network().adjacency(sparse=False) > 0
        n_agents = adj.shape[0]
        sig = np.zeros((n_agents, n_agents))
        sig[adj] = float(spec.sigma)
        for i, j, s in spec.sigma_links:
            i, j = int(i), int(j)
            if not (0 <= i < n_agents and 0 <= j < n_agents and adj[i, j]):
                raise NoiseSpecError(
                    f"field 'sigma_links': entry ({i}, {j}) is not a link of the graph"
                )
            sig[i, j] = sig[j, i] = float(s)
        return ChannelNoise(sig, spec.coupling)

    def sigma_bar(self, spec: NoiseFields) -> float:
        return max([float(spec.sigma)] + [float(s[2]) for s in spec.sigma_links])


class MatrixKind(NoiseKind):
    """``"matrix"``: ``f_ji(x) = Sigma x`` with one ``sigma_matrix`` (Theorem 4.1)."""

    name = "matrix"

    def problem(self, spec: NoiseFields, state_dim: int) -> tuple[str, str, Any] | None:
        m = np.asarray(spec.sigma_matrix, dtype=float) if spec.sigma_matrix else None
        if m is None or m.shape != (state_dim, state_dim):
            expected = f"a {state_dim}x{state_dim} matrix for noise='matrix'"
            return "sigma_matrix", expected, spec.sigma_matrix
        if not np.all(np.isfinite(m)):
            return "sigma_matrix", "finite entries", spec.sigma_matrix
        return None

    def model(self, spec: NoiseFields, network: Callable[[], Network]) -> NoiseModel:
        return MatrixNoise(np.asarray(spec.sigma_matrix, dtype=float), spec.coupling)

    def sigma_bar(self, spec: NoiseFields) -> float:
        return float(np.linalg.norm(np.asarray(spec.sigma_matrix, dtype=float), 2))


class LogQuantizerKind(NoiseKind):
    """``"log_quantizer"``: Remark 2.1's quantiser of density ``quantizer_rho``."""

    name = "log_quantizer"

    def model(self, spec: NoiseFields, network: Callable[[], Network]) -> NoiseModel:
        return log_quantizer(spec.quantizer_rho, spec.coupling)

    def sigma_bar(self, spec: NoiseFields) -> float:
        return (1 - spec.quantizer_rho) / (1 + spec.quantizer_rho)


#: Named noise kinds, in the order error messages list them.
NOISE_KINDS: dict[str, NoiseKind] = {}


def register_noise_kind(kind: type[NoiseKind]) -> type[NoiseKind]:
    """Add ``kind`` (a :class:`NoiseKind` subclass) to :data:`NOISE_KINDS` under its name.

    Raises
    ------
    TypeError
        ``kind`` is not a :class:`NoiseKind` subclass.
    ValueError
        Its name is already registered.
    """
    if not (isinstance(kind, type) and issubclass(kind, NoiseKind)):
        raise TypeError(f"kind must be a NoiseKind subclass, found {kind!r}")
    name = getattr(kind, "name", None)
    if not (isinstance(name, str) and name):
        raise TypeError(f"kind {kind.__name__} must set a non-empty str name, found {name!r}")
    if kind.name in NOISE_KINDS:
        raise ValueError(f"noise kind {kind.name!r} is already registered")
    NOISE_KINDS[kind.name] = kind()
    return kind


for _kind in (HomogeneousKind, ChannelKind, MatrixKind, LogQuantizerKind):
    register_noise_kind(_kind)
del _kind
