"""Adaptive baselines: they know the model but not ``sigma``; they estimate it online.

Each policy estimates the noise intensities from the interval-averaged
measurements (:class:`NoiseEstimator`) and plugs the estimate into the
theory:

* :class:`AdaptiveKStar` -- the paper's ``k* = N / (2 (N-1) sigma^2)`` at the
  running estimate: one pooled ``sigma`` for the whole network (``scope=
  "central"``), or, per agent, at the estimate from the agent's own links
  (``scope="local"``).
* :class:`AdaptiveExact` -- the gains that maximise the exact expected
  return (moment engine, recursion (EM) of
  :class:`~consensus_env.exact.dense.MomentEngine`) *at the estimated*
  ``sigma_ji``: a common gain read from a table of the exact optimum over
  ``sigma`` (central env), or the exact-optimal per-agent gains recomputed at
  ``refresh_steps`` as the estimates settle (per-agent env).

What the policies read
----------------------
:attr:`agents.base.StepContext.measurements`: the interval-averaged
measurements ``m_ji = (1/D) int (y_ji - x_i) dt`` of every channel over the
last control interval (at step 0: the sensing interval).  They never read
the true state or the true ``sigma``.  A link's estimate uses both of its
measurements, ``m_ji`` and ``m_ij``: a per-agent policy that uses it models a
one-message-per-link exchange (each neighbour sends its own measurement of
the link once per interval), as ``share_reciprocal=True`` of
``NoisyConsensus-v0`` does; ``scope="central"`` and :class:`AdaptiveExact`
in the per-agent env are centralised planners that read every channel.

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
from scipy import optimize

from agents.base import GainPolicy, StepContext
from consensus_env.exact.dense import MomentEngine
from consensus_env.model.network import Network
from consensus_env.model.noise import ChannelNoise
from consensus_env.scenario.spec import Scenario

__all__ = [
    "AdaptiveExact",
    "AdaptiveKStar",
    "EstimateFeedback",
    "ExactAgentReturn",
    "NoiseEstimator",
    "estimator_moments",
]

_TINY = 1e-300


def _check_scenario(sc: Scenario) -> Network:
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


def _measurements(ctx: StepContext, name: str) -> np.ndarray:
    if ctx.measurements is None:
        raise ValueError(
            f"{name} needs StepContext.measurements (the interval-averaged measurements of every "
            "channel); the evaluation runners supply them"
        )
    return ctx.measurements


class _Adaptive(GainPolicy):
    """Shared plumbing: one estimator over the batch, updated once per step."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        multi_agent: bool,
        name: str,
        confidence_z: float,
        max_rise: float | None = 1.5,
        weighting: str = "none",
    ) -> None:
        super().__init__(scenario, multi_agent=multi_agent, name=name)
        if max_rise is not None and not (isinstance(max_rise, int | float) and max_rise > 1):
            raise ValueError(f"max_rise must be a number > 1 or None, found {max_rise!r}")
        self.max_rise = None if max_rise is None else float(max_rise)
        if not (isinstance(confidence_z, int | float) and np.isfinite(confidence_z)) or (
            confidence_z < 0
        ):
            raise ValueError(f"confidence_z must be a finite number >= 0, found {confidence_z!r}")
        self.confidence_z = float(confidence_z)
        self.network = _check_scenario(scenario)
        self.estimator = NoiseEstimator(
            self.network, scenario.control_interval, weighting=weighting
        )
        self._last_step: np.ndarray | None = None
        self._applied: np.ndarray | None = None
        n = scenario.num_agents
        self._kstar_factor = n / (2.0 * (n - 1))

    def reset(self, num_envs: int) -> None:
        self.estimator.reset(num_envs)
        self._last_step = None
        self._applied = None

    def _observe(self, ctx: StepContext) -> None:
        meas = _measurements(ctx, self.name)
        b = meas.shape[0]
        if self.estimator.batch != b:
            self.estimator.reset(b)
        if self._last_step is not None and self._last_step.shape[0] == b:
            fresh = ctx.step != self._last_step
        else:
            fresh = np.ones(b, dtype=bool)
        if self._applied is None or self._applied.shape[0] != b:
            self._applied = np.zeros((b, self.scenario.num_agents))
        # Step 0 reports the sensing interval, run with zero gain.
        applied = np.where((np.asarray(ctx.step) == 0)[:, None], 0.0, self._applied)
        self.estimator.update(meas, applied, fresh)
        self._last_step = np.asarray(ctx.step).copy()

    def _limit(self, k: np.ndarray, ctx: StepContext) -> np.ndarray:
        """Gains may fall at once but rise by at most ``max_rise`` per step."""
        if self.max_rise is None or self._applied is None:
            return k
        b = ctx.step.shape[0]
        prev = self._applied if self.multi_agent else self._applied[:, :1]
        k = np.asarray(k, dtype=np.float64).reshape(b, -1)
        lo = self.scenario.gain_range[0]
        cap = np.maximum(prev, lo) * self.max_rise
        fresh = (np.asarray(ctx.step) == 0)[:, None]
        out = np.where(fresh, k, np.minimum(k, cap))
        return out if self.multi_agent else out[:, 0]

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        action = super().act(obs, ctx)
        # The gains the env applies: the action mapped back (clipping included).
        k = self.scenario.gain_from_action(np.asarray(action, dtype=np.float64))
        b = ctx.step.shape[0]
        self._applied = np.broadcast_to(k.reshape(b, -1), (b, self.scenario.num_agents)).copy()
        return action

    def _clip(self, k: np.ndarray) -> np.ndarray:
        lo, hi = self.scenario.gain_range
        return np.clip(k, lo, hi)


class AdaptiveKStar(_Adaptive):
    """``k* = N / (2 (N-1) sigma_hat^2)`` at the running estimate (module docstring).

    Parameters
    ----------
    scenario : Scenario
        Fixed graph, scalar linear noise, independent channels.
    multi_agent : bool
        Per-agent env (actions ``(B, N, 1)``).
    scope : {"central", "local"}
        ``central``: one pooled estimate, one gain for all; ``local``: agent
        ``i`` uses the estimate from its own links (per-agent env only).
    confidence_z : float
        Gains at the upper confidence value ``R + z sqrt(V)`` of ``sigma^2``
        (:class:`NoiseEstimator`); 0: the point estimate.
    min_units : int
        ``local``: until an agent has seen this many link-intervals its
        estimate is undetermined (its gain the smallest allowed).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        multi_agent: bool = False,
        scope: str = "central",
        confidence_z: float = 2.0,
        min_units: int = 10,
        name: str = "",
    ) -> None:
        if scope not in ("central", "local"):
            raise ValueError(f"scope must be 'central' or 'local', found {scope!r}")
        if scope == "local" and not multi_agent:
            raise ValueError("scope='local' gives per-agent gains: it needs multi_agent=True")
        label = name or ("adaptive k* (local σ̂_i)" if scope == "local" else "adaptive k* (σ̂)")
        super().__init__(scenario, multi_agent=multi_agent, name=label, confidence_z=confidence_z)
        self.scope = scope
        self.min_units = _integer("min_units", min_units, 1)

    def gains(self, ctx: StepContext) -> np.ndarray:
        self._observe(ctx)
        est, z = self.estimator, self.confidence_z
        s2 = (
            est.agent_sigma2(z, min_units=self.min_units)
            if self.scope == "local"
            else est.pooled_sigma2(z)
        )
        return self._limit(self._clip(self._kstar_factor / np.maximum(s2, _TINY)), ctx)


class ExactAgentReturn:
    """Exact expected return of constant per-agent gains for *any* per-channel ``sigma_e^2``.

    The same quantity as :func:`agents.baselines.exact_expected_return` (the
    Euler-Maruyama moment recursion at the scenario's step, from
    ``Q_0 = E[delta(0) delta(0)^T / ||delta(0)||^2]``), assembled so that the
    noise enters as ``sum_e sigma_e^2 N_e`` with unit-intensity channel
    operators ``N_e = G_e (x) G_e`` computed once: a new estimate of the
    ``sigma_e`` costs one ``(Nn)^2``-square matrix power, not a new engine.
    The one-step map is that of
    :meth:`~consensus_env.exact.dense.MomentEngine.em_interval_operator`,
    ``vec Q -> [Phi (x) Phi + h sum_e sigma_e^2 (D G_e) (x) (D G_e)] vec Q``.

    Parameters
    ----------
    scenario : Scenario
        ``ms`` reward without clipping, normal initial states, fixed graph,
        scalar noise, independent channels, ``(N n)^2 <= 400``.
    """

    def __init__(self, scenario: Scenario) -> None:
        net = _check_scenario(scenario)
        if scenario.reward != "ms" or scenario.reward_clip is not None:
            raise ValueError(
                "exact returns need the 'ms' reward without reward_clip, found "
                f"reward={scenario.reward!r}, reward_clip={scenario.reward_clip!r}"
            )
        n_agents, n = net.num_agents, scenario.state_dim
        d_full = n_agents * n
        if d_full > 20:
            raise ValueError(
                f"ExactAgentReturn is dense in (N n)^2 = {d_full**2}; at most 400 is supported"
            )
        self.scenario = scenario
        self.network = net
        eng = MomentEngine(net, ChannelNoise(np.ones(net.num_channels)), n)
        unit = np.broadcast_to(np.eye(n), (n_agents, n, n))
        h = scenario.dt
        self.h, self.substeps, self.n, self.N = h, int(scenario.substeps), n, n_agents
        a1 = eng.drift_matrix(unit).toarray()
        g = eng.diffusion_tensor(unit)  # (E, D, D) unit gain, unit sigma
        eye = np.eye(d_full)
        self._left = h * np.kron(a1, eye)
        self._right = h * np.kron(eye, a1)
        self._aa = h * h * np.kron(a1, a1)
        self._noise = h * np.stack([np.kron(ge, ge) for ge in g])  # (E, D^2, D^2)
        w_msd, w_drift = eng.readouts()
        self.weight = w_msd + scenario.drift_weight * w_drift
        self.q0 = self._initial_moment(scenario, eng).ravel()

    @staticmethod
    def _initial_moment(sc: Scenario, eng: MomentEngine) -> np.ndarray:
        n_agents, n = sc.num_agents, sc.state_dim
        if sc.init == "normal":
            # i.i.d. isotropic normal states: E[delta delta^T / ||delta||^2] = Pi / ((N-1) n).
            proj = np.eye(n_agents) - 1.0 / n_agents
            return np.kron(proj, np.eye(n)) / ((n_agents - 1) * n)
        rng = np.random.default_rng(12345)
        samples = np.stack([sc.sample_initial_state(rng) for _ in range(4096)])
        d = samples - samples.mean(axis=1, keepdims=True)
        norms = np.sqrt((d**2).sum(axis=(1, 2)))
        return eng.initial_moment(samples / np.maximum(norms, 1e-300)[:, None, None])

    def interval_operator(self, gains: np.ndarray, sigma2: np.ndarray) -> np.ndarray:
        """One control interval of recursion (EM) at gains ``k_i`` and channel ``sigma_e^2``."""
        k = np.repeat(np.broadcast_to(np.asarray(gains, dtype=np.float64), (self.N,)), self.n)
        d_full = k.size
        r1 = np.repeat(k, d_full)
        r2 = np.tile(k, d_full)
        both = self._aa + np.tensordot(np.asarray(sigma2, dtype=np.float64), self._noise, axes=1)
        step = r1[:, None] * self._left + r2[:, None] * self._right + (r1 * r2)[:, None] * both
        step[np.diag_indices_from(step)] += 1.0
        return np.linalg.matrix_power(step, self.substeps)

    def __call__(self, gains: np.ndarray, sigma2: np.ndarray) -> float:
        """Exact expected return of constant gains ``k_i`` (shape (N,) or scalar)."""
        sc = self.scenario
        with np.errstate(over="ignore", invalid="ignore"):
            op = self.interval_operator(gains, sigma2)
            vec = self.q0
            total = 0.0
            for _ in range(sc.max_steps):
                vec = op @ vec
                total -= float(self.weight @ vec)
                if not np.isfinite(total):
                    return -np.inf
        k = np.broadcast_to(np.asarray(gains, dtype=np.float64), (self.N,))
        return total - sc.effort_weight * sc.max_steps * float(np.mean(k**2))

    def optimal_gains(
        self, sigma2: np.ndarray, start: np.ndarray, *, maxiter: int = 40
    ) -> tuple[np.ndarray, float]:
        """Per-agent gains in the scenario's range maximising the exact return at ``sigma2``
        (L-BFGS-B over ``log k`` from ``start``, minimising ``log(-return)``: the cost
        grows exponentially with the gains past the m.s. limit, and its log keeps
        the line search out of cliffs)."""
        lo, hi = self.scenario.gain_range
        lo = max(lo, 1e-6)
        neg = self._log_cost

        z0 = np.log(np.clip(np.broadcast_to(start, (self.N,)), lo, hi))
        res = optimize.minimize(
            neg,
            z0,
            args=(sigma2,),
            method="L-BFGS-B",
            bounds=[(np.log(lo), np.log(hi))] * self.N,
            options={"maxiter": maxiter},
        )
        f0 = neg(z0, sigma2)
        z = res.x if res.fun <= f0 else z0
        return np.exp(z), -_exp_cost(min(res.fun, f0))

    def optimal_common_gain(self, sigma2: np.ndarray) -> tuple[float, float]:
        """The common gain maximising the exact return at ``sigma2`` (grid, then bounded)."""
        lo, hi = self.scenario.gain_range
        lo = max(lo, 1e-6)
        zs = np.linspace(np.log(lo), np.log(hi), 25)

        def neg(z: float) -> float:
            return self._log_cost(np.array([z]), sigma2)

        vals = [neg(z) for z in zs]
        i = int(np.argmin(vals))
        a, b = zs[max(i - 1, 0)], zs[min(i + 1, zs.size - 1)]
        res = optimize.minimize_scalar(neg, bounds=(a, b), method="bounded")
        z = float(res.x) if res.fun <= vals[i] else float(zs[i])
        return float(np.exp(z)), -_exp_cost(min(res.fun, vals[i]))

    def _log_cost(self, z: np.ndarray, sigma2: np.ndarray) -> float:
        """``log(-return)`` at gains ``exp(z)`` (``1e3`` past float range)."""
        r = self(np.exp(z), sigma2)
        return float(np.log(-r)) if np.isfinite(r) and r < 0 else 1e3


def _exp_cost(log_cost: float) -> float:
    """The cost from its log; ``inf`` for the past-float-range marker ``1e3``."""
    return float(np.exp(log_cost)) if log_cost < 700 else float("inf")


class AdaptiveExact(_Adaptive):
    """Exact-optimal gains at the estimated ``sigma`` (module docstring).

    Central env: a common gain ``k(sigma_hat)`` from a table of the exact
    optimum on ``table_size`` log-spaced ``sigma`` (homogeneous model ``sigma
    x``, all channels alike), interpolated in ``log k`` over ``log sigma``,
    applied at the pooled estimate every step.  Per-agent env: the
    exact-optimal per-agent gains at the per-channel estimates, recomputed at
    each of ``refresh_steps`` (warm-started from the previous gains) and capped at
    the per-agent small-gain bound ``N / ((N-1) sigma_hat_i^2)`` at the upper
    confidence value; before the first refresh the gains are
    :class:`AdaptiveKStar`'s local ones.  Gains rise by at most ``max_rise``
    per step (both policies): a gain that jumps on a lucky low estimate is
    what makes rare episodes explode.

    The objective is the exact expected ``ms`` return over the scenario's
    horizon from an isotropic start (:class:`ExactAgentReturn`).  For a
    scenario with the ``log`` reward (not a linear functional of the
    moments) the policy uses the same scenario with the ``ms`` reward: the
    gains are m.s.-optimal, not optimal for the ``log`` criterion.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        multi_agent: bool = False,
        refresh_steps: tuple[int, ...] = (5, 20),
        table_size: int = 33,
        maxiter: int = 30,
        confidence_z: float = 2.0,
        min_units: int = 10,
        name: str = "",
    ) -> None:
        self.min_units = _integer("min_units", min_units, 1)
        super().__init__(
            scenario,
            multi_agent=multi_agent,
            name=name or "adaptive exact-optimal (σ̂)",
            confidence_z=confidence_z,
        )
        if not isinstance(refresh_steps, list | tuple) or not all(
            not isinstance(v, bool) and isinstance(v, int | np.integer) and v >= 0
            for v in refresh_steps
        ):
            raise ValueError(
                f"refresh_steps must be a tuple of integers >= 0, found {refresh_steps!r}"
            )
        self.refresh_steps = tuple(sorted({int(v) for v in refresh_steps}))
        self.maxiter = _integer("maxiter", maxiter, 1)
        table_size = _integer("table_size", table_size, 2)
        ms = scenario
        if scenario.reward != "ms":
            ms = scenario.replace(reward="ms", reward_clip=None)
        self.exact = ExactAgentReturn(ms)
        self._gains: np.ndarray | None = None
        self._refreshed = np.zeros(0, dtype=bool)
        if not multi_agent:
            lo, hi = 0.02, 20.0
            self.table_sigma = np.geomspace(lo, hi, int(table_size))
            e = self.network.num_channels
            self.table_gain = np.array(
                [self.exact.optimal_common_gain(np.full(e, s**2))[0] for s in self.table_sigma]
            )

    def reset(self, num_envs: int) -> None:
        super().reset(num_envs)
        self._gains = None

    def gains(self, ctx: StepContext) -> np.ndarray:
        self._observe(ctx)
        est = self.estimator
        if not self.multi_agent:
            s = np.sqrt(np.maximum(est.pooled_sigma2(self.confidence_z), _TINY))
            logk = np.interp(np.log(s), np.log(self.table_sigma), np.log(self.table_gain))
            return self._limit(self._clip(np.exp(logk)), ctx)
        b = ctx.step.shape[0]
        if self._gains is None or self._gains.shape[0] != b:
            self._gains = np.zeros((b, self.scenario.num_agents))
            self._refreshed = np.zeros(b, dtype=bool)
        z = self.confidence_z
        local = self._clip(
            self._kstar_factor / np.maximum(est.agent_sigma2(z, min_units=self.min_units), _TINY)
        )
        self._gains[~self._refreshed] = local[~self._refreshed]
        steps = np.asarray(ctx.step)
        due = np.isin(steps, self.refresh_steps)
        self._refreshed |= due
        if due.any():
            s2 = est.channel_sigma2(z)
            for row in np.flatnonzero(due).tolist():
                g = self.exact.optimal_gains(s2[row], self._gains[row], maxiter=self.maxiter)[0]
                # Never above the per-agent small-gain bound N/((N-1) sigma_hat_i^2) at the
                # upper confidence value: an estimate too low on a noisy link must not
                # send that agent's gain past its m.s. limit.
                self._gains[row] = self._clip(np.minimum(g, 2.0 * local[row]))
        return self._limit(self._gains.copy(), ctx)


class EstimateFeedback(_Adaptive):
    """A parametric feedback law on the online estimate, for policy search.

    ``k_t = exp(theta_0 - theta_1 log sigma_hat_t^2 + theta_2 t / T)`` clipped to
    the gain range, with ``sigma_hat_t^2`` the pooled point estimate
    (:class:`NoiseEstimator`, ``z = 0``, ``weighting="previous_scale"`` by
    default) and gains rising at most ``max_rise`` per step.
    ``theta = (log(N / (2 (N-1))), 1, 0)`` is :class:`AdaptiveKStar` at the
    point estimate; a policy search (``training.learners.cmaes``) tunes
    ``theta`` from simulated returns.  Closed loop: the gain depends on the
    measurements through ``sigma_hat``.
    """

    def __init__(
        self,
        scenario: Scenario,
        theta: np.ndarray,
        *,
        multi_agent: bool = False,
        weighting: str = "previous_scale",
        name: str = "feedback on σ̂",
    ) -> None:
        super().__init__(
            scenario,
            multi_agent=multi_agent,
            name=name,
            confidence_z=0.0,
            weighting=weighting,
        )
        self.theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        if self.theta.shape != (3,) or not np.all(np.isfinite(self.theta)):
            raise ValueError(f"theta must be 3 finite numbers, found {theta!r}")

    def gains(self, ctx: StepContext) -> np.ndarray:
        self._observe(ctx)
        s2 = np.maximum(self.estimator.pooled_sigma2(0.0, cap=1e6), 1e-12)
        frac = np.asarray(ctx.step, dtype=np.float64) / self.scenario.max_steps
        a, b, c = self.theta
        k = np.exp(np.clip(a - b * np.log(s2) + c * frac, -50.0, 50.0))
        return self._limit(self._clip(k), ctx)
