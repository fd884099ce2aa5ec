"""Named noise kinds: the plain fields of a :class:`NoiseSpec` turned into a noise model.

A :class:`NoiseKind` builds a :class:`~consensus_env.model.noise_models.NoiseModel`
from the fields (a scenario's ``noise``, ``sigma``, ``sigma_links``,
``sigma_matrix``, ``quantizer_rho``, ``sigma_range``) and states its growth bound
``sigma_bar`` of Assumption 2.1 (``||f_ji(x)|| <= sigma_bar ||x||``).  The kinds
registered here: ``"homogeneous"`` (``f_ji(x) = sigma x``, Corollary 4.1),
``"channel"`` (``sigma_ji x``, Theorem 4.2), ``"matrix"`` (``Sigma x``,
Theorem 4.1) and ``"log_quantizer"`` (Remark 2.1).  A new kind is one
:class:`NoiseKind` subclass and one :func:`register_noise_kind`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from consensus_env.model.network import Network
from consensus_env.model.noise_models import (
    ChannelNoise,
    HomogeneousNoise,
    MatrixNoise,
    NoiseModel,
    log_quantizer,
)

__all__ = [
    "NOISE_KINDS",
    "ChannelKind",
    "HomogeneousKind",
    "LogQuantizerKind",
    "MatrixKind",
    "NoiseFields",
    "NoiseKind",
    "NoiseSpec",
    "NoiseSpecError",
    "register_noise_kind",
]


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
