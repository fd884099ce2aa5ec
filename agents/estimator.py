"""The online noise estimator of the adaptive policies (it knows the model, not ``sigma``).

:class:`NoiseEstimator` estimates the noise intensities from the
interval-averaged measurements ``m_ji = (1/D) int (y_ji - x_i) dt`` of every
channel over a control interval (:attr:`agents.base.StepContext.measurements`).

The estimator
-------------
Take a link ``{i, j}`` with scalar noise ``f_ji(x) = sigma_ji x``,
independent Brownian motions ``w_ji``, ``w_ij`` (Assumption 2.2) and the
relative state ``r = x_j - x_i``.  Over an interval of length ``D``,

    m_ji = (1/D) int r dt + (1/D) int sigma_ji r dw_ji,
    m_ij = -(1/D) int r dt - (1/D) int sigma_ij r dw_ij.

The sum ``s = m_ji + m_ij`` holds noise only; the difference
``d = m_ji - m_ij`` holds twice the signal.  If ``r`` does not move over the
interval (zero gain, the sensing interval) and ``sigma_ji = sigma_ij =
sigma``, then exactly, with ``Z, U`` independent standard normals (per
component of ``r``'s direction),

    s = sigma r sqrt(2/D) Z,     d = 2 r + sigma r sqrt(2/D) U,

so ``E||s||^2 = 2 sigma^2 ||r||^2 / D`` and ``E||d||^2 - E||s||^2 = 4 ||r||^2``.
The statistic is the ratio of the sums over the past intervals ``t``,

    sigma_hat^2 = 2 D sum_t ||s_t||^2 / max(sum_t (||d_t||^2 - ||s_t||^2), tiny),

(``(||d||^2 - ||s||^2) / 4 = -<m_ji, m_ij>``): numerator and denominator are
unbiased for ``sigma^2 sum_t ||r_t||^2`` and ``sum_t ||r_t||^2``, so the
ratio is consistent as intervals accumulate (a ratio estimator: bias
``O(1/T)``).  The state decays, so plain sums are dominated by the first
intervals; the option ``weighting="previous_scale"`` divides each interval's
terms by the pooled mean ``||m||^2`` of the *previous* interval (a weight
known before the interval's noise is drawn, so both sums stay unbiased up to
the common weight), which gives every interval about the same weight.  It did
not make the estimate tighter in our checks (the per-interval noise, not the
weighting, limits it), so the adaptive baselines use plain sums;
:class:`EstimateFeedback` was tuned with it.  With frozen
state, per interval, ``(D/2)||s||^2 / ||r||^2 = sigma^2 Z^2`` (mean
``sigma^2``, variance ``2 sigma^4``), and ``-<m_ji, m_ij> / ||r||^2 =
1 + a (Z_1 - Z_2) - a^2 Z_1 Z_2`` with ``a = sigma / sqrt(D)`` (mean 1,
variance ``2 a^2 + a^4``); :func:`estimator_moments` states these and the
tests check them on the environment's own measurements.  When the gains move
the state within an interval the identities hold with ``||r||^2`` replaced by
its interval mean (numerator) and ``||mean r||^2`` (denominator), and one
more term: the protocol feeds each channel's noise into the state, ``dx_i``
holds ``a_ij k_i sigma r dw_ji``, so the signal part of ``m_ji`` correlates
with the noise part of ``m_ij`` and of ``m_ji`` itself.  To first order in
``D``, ``E[-<m_ji, m_ij>] = ||mean r||^2 - (a_ij k_i + a_ji k_j)/2 sigma^2
mean ||r||^2``, i.e. ``E d = ||mean r||^2 - (a_ij k_i + a_ji k_j)/2 E n``.
The estimator therefore uses ``d + (a_ij k_i + a_ji k_j)/2 n`` with the gains
``k`` it applied over the interval (uncorrected, the bias of
``sigma_hat^2`` is a factor ``1/(1 - k sigma^2)``: 2 at ``k*`` on ``ring10``).
What remains is the ratio ``mean ||r||^2 / ||mean r||^2 >= 1`` of the decay
within the interval (a few per cent for ``k l_N D < 1``).  With unequal
``sigma_ji != sigma_ij`` it estimates ``(sigma_ji^2 + sigma_ij^2) / 2``.
Symmetric coupling (``w_ji = w_ij``) cancels the noise in ``s``; the
estimator then cannot work and the policies refuse such scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus_env.model.network import Network
from consensus_env.scenario.spec import Scenario

__all__ = ["EstimatorMoments", "NoiseEstimator", "estimable_network", "estimator_moments"]

_TINY = 1e-300


def estimable_network(sc: Scenario) -> Network:
    """The network of ``sc`` if the estimator applies to it (fixed graph, independent
    channels, scalar linear noise), else a ``ValueError`` naming what is not."""
    if not isinstance(sc, Scenario):
        raise TypeError(f"scenario must be a Scenario, found {type(sc).__name__}")
    if sc.resample_graph:
        raise ValueError(
            f"scenario {sc.name!r} redraws its graph each episode; the adaptive baselines need "
            "one fixed graph"
        )
    if sc.coupling != "independent":
        raise ValueError(
            "the adaptive baselines estimate sigma from m_ji + m_ij, which is pure noise only for "
            f"independent channels (Assumption 2.2); found coupling={sc.coupling!r}"
        )
    if sc.noise not in ("homogeneous", "channel"):
        raise ValueError(
            "the adaptive baselines need scalar linear noise f_ji(x) = sigma_ji x "
            f"(noise 'homogeneous' or 'channel'), found noise={sc.noise!r}"
        )
    return sc.build_network()


@dataclass(frozen=True)
class EstimatorMoments:
    """Per-interval moments of the two statistics with frozen state (module docstring).

    ``numerator = (D/2) ||s||^2 / ||r||^2`` and ``denominator = -<m_ji, m_ij> / ||r||^2``
    for a scalar state (``n = 1``).
    """

    numerator_mean: float
    numerator_var: float
    denominator_mean: float
    denominator_var: float
    covariance: float


def estimator_moments(sigma: float, control_interval: float) -> EstimatorMoments:
    """Exact per-interval moments of the estimator's two statistics (frozen state, n = 1).

    With ``a = sigma / sqrt(D)``: numerator ``sigma^2 Z^2`` has mean ``sigma^2``
    and variance ``2 sigma^4``; the denominator
    ``(1 + a Z_1)(1 - a Z_2)`` has mean 1 and variance ``2 a^2 + a^4``; their
    covariance is ``-sigma^2 a^2`` (from ``E[(Z_1+Z_2)^2 Z_1 Z_2] = 2``).
    """
    a2 = sigma**2 / control_interval
    return EstimatorMoments(
        numerator_mean=sigma**2,
        numerator_var=2.0 * sigma**4,
        denominator_mean=1.0,
        denominator_var=2.0 * a2 + a2**2,
        covariance=-(sigma**2) * a2,
    )


_REAL = (int, float, np.integer, np.floating)


def _real(value: Any) -> bool:
    """A real number (not a bool, not a string)."""
    return not isinstance(value, bool) and isinstance(value, _REAL)


def _integer(name: str, value: Any, low: int) -> int:
    """``value`` as an int ``>= low``, else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, found {value!r}")
    return int(value)


class NoiseEstimator:
    """Running per-link estimate of ``sigma_l^2`` (module docstring, *The estimator*).

    Parameters
    ----------
    network : Network
        The graph (fixed).
    control_interval : float
        ``D``.
    forgetting : float
        Factor in ``(0, 1]`` applied to the running sums before each update
        (1: plain sums over all past intervals).
    max_rel_se : float
        Largest relative standard error of an estimate that is used (with
        ``z > 0``); beyond it the estimate is ``cap`` (so the gain is the
        smallest allowed).
    weighting : {"none", "previous_scale"}
        ``none``: plain sums (intervals weighted by their ``||r_t||^2``, so the
        first intervals dominate); ``previous_scale``: each interval divided by
        the previous interval's pooled ``mean ||m||^2`` (module docstring).

    Notes
    -----
    Besides the ratio ``R = sum n_u / sum d_u`` over units ``u`` (one link in
    one interval; ``n_u = (D/2)||s||^2``, ``d_u = -<m_ji, m_ij>``), every
    estimate has the linearised variance of a ratio estimator,

        V(R) = u/(u-1) sum_u (n_u - R d_u)^2 / (sum_u d_u)^2,

    from running sums of ``n^2``, ``n d`` and ``d^2``; ``z`` of the estimate
    methods returns ``R + z sqrt(V)``, an upper confidence value (``z = 0``:
    the point estimate); where ``sqrt(V) > max_rel_se R`` the estimate is
    undetermined and ``cap`` is returned instead.  The policies use ``z = 2``
    by default: a point estimate from a few noisy intervals can fall far below
    ``sigma^2``, and a gain at such an estimate leaves the m.s.-stable range.
    A single unit has no variance estimate: it gives ``cap`` for ``z > 0``.
    """

    _FIELDS = ("n", "d", "nn", "nd", "dd", "u")

    def __init__(
        self,
        network: Network,
        control_interval: float,
        forgetting: float = 1.0,
        max_rel_se: float = 1.0,
        weighting: str = "none",
    ) -> None:
        if not isinstance(network, Network):
            raise TypeError(f"network must be a Network, found {type(network).__name__}")
        if not (_real(control_interval) and 0 < control_interval < np.inf):
            raise ValueError(
                f"control_interval must be finite and > 0, found {control_interval!r}"
            )
        if not (_real(forgetting) and 0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting must be in (0, 1], found {forgetting!r}")
        if not (_real(max_rel_se) and max_rel_se > 0):
            raise ValueError(f"max_rel_se must be > 0, found {max_rel_se!r}")
        if weighting not in ("none", "previous_scale"):
            raise ValueError(f"weighting must be 'none' or 'previous_scale', found {weighting!r}")
        self.weighting = weighting
        self.network = network
        self.control_interval = float(control_interval)
        self.forgetting = float(forgetting)
        self.max_rel_se = float(max_rel_se)
        rev = network.reverse_channels()
        # One channel per link (receiver < sender), in link order, and its reverse.
        first = np.flatnonzero(network.receivers < network.senders)
        first = first[np.argsort(network.channel_link[first])]
        self._fwd = first
        self._rev = rev[first]
        self.num_links = int(network.num_links)
        self.sums = {f: np.zeros((0, self.num_links)) for f in self._FIELDS}
        self._scale = np.ones(0)
        # Links of each agent, for local estimates: (N, L) 0/1.
        inc = np.zeros((network.num_agents, self.num_links))
        inc[network.receivers, network.channel_link] = 1.0
        self._incidence = inc

    @property
    def batch(self) -> int:
        """Episodes tracked."""
        return self.sums["n"].shape[0]

    def reset(self, batch: int) -> None:
        """Forget everything; ``batch`` episodes."""
        self.sums = {f: np.zeros((batch, self.num_links)) for f in self._FIELDS}
        self._scale = np.ones(batch)

    def statistics(self, measurements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-link ``(n, d) = ((D/2)||m_ji + m_ij||^2, -<m_ji, m_ij>)``, each (B, L)."""
        m = np.asarray(measurements, dtype=np.float64)
        if m.ndim != 3 or m.shape[1] != self.network.num_channels:
            raise ValueError(
                f"measurements must have shape (B, {self.network.num_channels}, n), "
                f"found {m.shape}"
            )
        a, b = m[:, self._fwd], m[:, self._rev]
        noise = (self.control_interval / 2.0) * ((a + b) ** 2).sum(axis=-1)
        signal = -(a * b).sum(axis=-1)
        return noise, signal

    def update(
        self,
        measurements: np.ndarray,
        gains: np.ndarray | None = None,
        mask: np.ndarray | None = None,
    ) -> None:
        """Add one interval's measurements, shape (B, E, n).

        Parameters
        ----------
        measurements : ndarray, shape (B, E, n)
        gains : ndarray, shape (B,) or (B, N), optional
            Gains applied over the interval (default 0: the sensing interval);
            they set the correction ``(a_ij k_i + a_ji k_j)/2 n`` of ``d``
            (module docstring).
        mask : ndarray of bool, shape (B,), optional
            Episodes to update (default all).
        """
        noise, signal = self.statistics(measurements)
        if gains is not None:
            k = np.asarray(gains, dtype=np.float64)
            k = np.broadcast_to(k.reshape(k.shape[0], -1), (k.shape[0], self.network.num_agents))
            w = self.network.weights
            net = self.network
            ki = k[:, net.receivers[self._fwd]] * w[self._fwd]
            kj = k[:, net.receivers[self._rev]] * w[self._rev]
            signal = signal + 0.5 * (ki + kj) * noise
        if noise.shape[0] != self.batch:
            raise ValueError(
                f"measurements hold {noise.shape[0]} episodes, the estimator {self.batch}; "
                "call reset(batch) first"
            )
        upd = np.ones(noise.shape[0], dtype=bool) if mask is None else np.asarray(mask, bool)
        good = upd & np.isfinite(noise).all(axis=1) & np.isfinite(signal).all(axis=1)
        if self.weighting == "previous_scale":
            # Equal weight for every interval: divide by the previous interval's pooled
            # measurement scale (known before this interval's noise; 1 at the first).
            w = 1.0 / np.maximum(self._scale, _TINY)
            noise, signal = noise * w[:, None], signal * w[:, None]
            m = np.asarray(measurements, dtype=np.float64)
            scale = (m**2).sum(axis=-1).mean(axis=-1)
            ok = good & np.isfinite(scale) & (scale > 0)
            self._scale = np.where(ok & upd, scale, self._scale)
        lam = self.forgetting
        new = {
            "n": noise,
            "d": signal,
            "nn": noise * noise,
            "nd": noise * signal,
            "dd": signal * signal,
            "u": np.ones_like(noise),
        }
        for f in self._FIELDS:
            self.sums[f][good] = lam * self.sums[f][good] + new[f][good]

    def _estimate(self, weights: np.ndarray | None, z: float, cap: float) -> np.ndarray:
        """Ratio estimate (+ z sqrt V) over groups of links: ``weights`` (G, L) or None (each)."""
        if weights is None:
            s = self.sums
        else:
            s = {f: v @ weights.T for f, v in self.sums.items()}
        n, d = s["n"], s["d"]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            r = n / d
            if z > 0:
                resid = s["nn"] - 2.0 * r * s["nd"] + r * r * s["dd"]
                u = s["u"]
                var = np.maximum(resid, 0.0) * u / np.maximum(u - 1.0, 0.0) / (d * d)
                se = np.sqrt(var)
                # An estimate whose standard error exceeds max_rel_se times itself is
                # undetermined: no gain should rest on it.
                r = np.where(se <= self.max_rel_se * np.abs(r), r + z * se, np.inf)
        bad = ~(d > _TINY) | ~np.isfinite(r)
        return np.clip(np.where(bad, cap, r), 0.0, cap)

    def link_sigma2(self, z: float = 0.0, cap: float = 1e6) -> np.ndarray:
        """``sigma_hat_l^2`` per link, shape (B, L) (``cap`` where no signal was seen)."""
        return self._estimate(None, z, cap)

    def pooled_sigma2(self, z: float = 0.0, cap: float = 1e6) -> np.ndarray:
        """One ``sigma_hat^2`` for the network (ratio of the sums over all links), (B,)."""
        return self._estimate(np.ones((1, self.num_links)), z, cap)[:, 0]

    def agent_sigma2(self, z: float = 0.0, cap: float = 1e6, min_units: int = 0) -> np.ndarray:
        """``sigma_hat_i^2`` from agent ``i``'s own links (ratio of their sums), (B, N).

        Where an agent has fewer than ``min_units`` link-intervals its estimate
        is ``cap`` (undetermined).
        """
        own = self._estimate(self._incidence, z, cap)
        if min_units > 0:
            units = self.sums["u"] @ self._incidence.T
            own = np.where(units < min_units, cap, own)
        return own

    def channel_sigma2(self, z: float = 0.0, cap: float = 1e6) -> np.ndarray:
        """``sigma_hat^2`` of every channel (its link's), shape (B, E)."""
        return self.link_sigma2(z, cap)[:, self.network.channel_link]
