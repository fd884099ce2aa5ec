"""Optional observation features and the global state of ``NoisyConsensus-v0``.

:class:`ObservationOptions` lists what an agent may see beyond its default
observation (its own last-interval measurements, mask, measured
disagreement, last action and time).  :class:`LinkFeatures` computes the
extra features for an :class:`~consensus_env.envs.agent_batch.AgentBatch`,
and :func:`global_state` the state a centralised critic sees.  The
specification of every entry is in the class docstring of
:class:`~consensus_env.envs.parallel.NoisyConsensusParallelEnv`.

Per padded slot ``s`` of agent ``i`` (neighbour ``j``) and interval ``t``
the link statistic is a log noise-to-signal ratio, from measurements only:

* with ``share_reciprocal`` (neighbour ``j`` sends its own measurement
  ``m_ij`` of the link once per interval -- a one-message-per-link
  communication model): ``n_t = ||m_ji + m_ij||^2`` (noise only: the
  relative states cancel) over ``g_t = ||m_ji - m_ij||^2`` (twice the signal
  plus noise);
* without it, from agent ``i``'s own channel over two intervals:
  ``n_t = ||m_ji(t) - m_ji(t-1)||^2`` (the relative state changes little from
  one interval to the next, the noise is fresh) over
  ``g_t = ||m_ji(t) + m_ji(t-1)||^2``.

``share_reciprocal`` adds ``log(n_t / g_t)`` of the last interval;
``link_stats`` adds the running ``log(sum_t n_t / sum_t g_t)`` over all past
intervals of the episode and the same ratio of exponential averages
(``stats_decay``).  Under independent channels and a frozen state the
reciprocal ratio has mean ``sigma^2 / (2D + sigma^2)`` (see
:mod:`agents.adaptive`); it grows with the link's ``sigma``, so an agent can
tell its noisy links from its quiet ones.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Protocol

import numpy as np

from consensus_env.constants import FEATURE_LOG_CLIP, TINY
from consensus_env.envs.episode_batch import EpisodeBatch


class AgentView(Protocol):
    """What the features read of an :class:`~consensus_env.envs.agent_batch.AgentBatch`.

    A structural type, so that this module does not import the batch that uses it.
    """

    engine: EpisodeBatch
    num_envs: int
    num_agents: int
    max_degree: int
    state_dim: int
    action_dim: int
    measurement_clip: float
    nominal_scale: float
    mask: np.ndarray
    scale: np.ndarray
    last_action: np.ndarray
    _gathered: np.ndarray
    _table: np.ndarray


__all__ = [
    "OBSERVATION_OPTION_NAMES",
    "STATE_MODES",
    "LinkFeatures",
    "ObservationOptions",
    "global_state",
    "state_bounds",
]

#: What ``state()`` returns: every measurement, or the true (privileged) state.
STATE_MODES = ("measurements", "privileged")


@dataclass(frozen=True)
class ObservationOptions:
    """Optional observation features of ``NoisyConsensus-v0`` (all off by default).

    Parameters
    ----------
    share_reciprocal : bool
        Per slot, the last interval's ``log(||m_ji + m_ij||^2 / ||m_ji - m_ij||^2)``
        (one message per link and interval from the neighbour).
    link_stats : bool
        Per slot, the running and the exponentially averaged log noise-to-signal
        ratio over past intervals (module docstring).
    stats_decay : float
        Factor ``lambda`` in ``(0, 1)`` of the exponential averages.
    agent_id : bool
        One-hot agent index (``N`` entries).
    degree_feature : bool
        Number of neighbours over the padding width ``d`` (1 entry).
    state_mode : {"measurements", "privileged"}
        What ``state()`` returns (module :func:`global_state`).
    """

    share_reciprocal: bool = False
    link_stats: bool = False
    stats_decay: float = 0.8
    agent_id: bool = False
    degree_feature: bool = False
    state_mode: str = "measurements"

    def __post_init__(self) -> None:
        for name in ("share_reciprocal", "link_stats", "agent_id", "degree_feature"):
            val = getattr(self, name)
            if not isinstance(val, bool | np.bool_):
                raise TypeError(f"{name} must be a bool, found {val!r}")
        lam = self.stats_decay
        if isinstance(lam, bool) or not isinstance(lam, int | float) or not 0.0 < lam < 1.0:
            raise ValueError(f"stats_decay must be a number in (0, 1), found {lam!r}")
        if self.state_mode not in STATE_MODES:
            raise ValueError(f"state_mode must be one of {STATE_MODES}, found {self.state_mode!r}")

    @classmethod
    def from_any(cls, value: ObservationOptions | Mapping[str, Any] | None) -> ObservationOptions:
        """Options from ``None`` (defaults), a mapping of fields or an instance."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            known = {f.name for f in fields(cls)}
            unknown = sorted(set(value) - known)
            if unknown:
                raise ValueError(
                    f"unknown observation options {unknown}; expected some of {sorted(known)}"
                )
            return cls(**dict(value))
        raise TypeError(
            f"observation options must be a mapping or ObservationOptions, found {value!r}"
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain fields (JSON-ready)."""
        return asdict(self)

    @property
    def is_default(self) -> bool:
        """Whether no extra feature is on (the v0 observation)."""
        return not (
            self.share_reciprocal or self.link_stats or self.agent_id or self.degree_feature
        )

    def extra_dim(self, max_degree: int, num_agents: int) -> int:
        """Entries added to one agent's observation."""
        d = max_degree
        return (
            d * int(self.share_reciprocal)
            + 2 * d * int(self.link_stats)
            + num_agents * int(self.agent_id)
            + int(self.degree_feature)
        )


class LinkFeatures:
    """Running per-slot statistics and the extra observation entries of an AgentBatch.

    Parameters
    ----------
    batch : AgentBatch
        The per-agent view it serves (its padding tables and measurements).
    options : ObservationOptions
        Which features to compute.
    """

    def __init__(self, batch: AgentView, options: ObservationOptions) -> None:
        self.batch = batch
        self.options = options
        b, n_agents, d = batch.num_envs, batch.num_agents, batch.max_degree
        self._rev = np.zeros((b, n_agents, d), dtype=np.int64)
        self.fill(np.arange(b))
        self.noise_sum = np.zeros((b, n_agents, d))
        self.signal_sum = np.zeros((b, n_agents, d))
        self.noise_ema = np.zeros((b, n_agents, d))
        self.signal_ema = np.zeros((b, n_agents, d))
        self.last_ratio = np.zeros((b, n_agents, d))
        self._prev = np.zeros((b, n_agents, d, batch.state_dim))

    def fill(self, envs: np.ndarray) -> None:
        """Reverse-channel table of episodes ``envs`` (after the batch's own tables)."""
        ab = self.batch
        e = ab.engine.network.num_channels
        for b in np.asarray(envs).tolist():
            rev = np.append(ab.engine.network_of(b).reverse_channels(), e)
            self._rev[b] = rev[ab._table[b]]

    def _reciprocal(self, envs: np.ndarray | slice) -> np.ndarray:
        """Neighbours' measurements of each slot's link, (B', N, d, n)."""
        meas = self.batch.engine.measurements[envs]
        pad = np.concatenate([meas, np.zeros_like(meas[:, :1])], axis=1)
        rev = self._rev[envs]
        return pad[np.arange(pad.shape[0])[:, None, None], rev]

    def _pair(self, envs: np.ndarray | slice, own: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(n_t, g_t)`` of the module docstring, each (B', N, d)."""
        if self.options.share_reciprocal:
            other = self._reciprocal(envs)
            return ((own + other) ** 2).sum(-1), ((own - other) ** 2).sum(-1)
        prev = self._prev[envs]
        return ((own - prev) ** 2).sum(-1), ((own + prev) ** 2).sum(-1)

    def reset(self, envs: np.ndarray, gathered: np.ndarray) -> None:
        """New episodes ``envs`` whose sensing-interval measurements are ``gathered``."""
        self.fill(envs)
        for arr in (self.noise_sum, self.signal_sum, self.noise_ema, self.signal_ema):
            arr[envs] = 0.0
        self.last_ratio[envs] = 0.0
        if self.options.share_reciprocal:
            # The sensing interval already carries both messages of every link.
            self._accumulate(envs, gathered)
        self._prev[envs] = gathered

    def step(self, gathered: np.ndarray) -> None:
        """After a step of every episode, with the new measurements ``gathered``."""
        envs = np.arange(self.batch.num_envs)
        self._accumulate(envs, gathered)
        self._prev[:] = gathered

    def _accumulate(self, envs: np.ndarray, gathered: np.ndarray) -> None:
        noise, signal = self._pair(envs, gathered)
        mask = self.batch.mask[envs]
        noise, signal = noise * mask, signal * mask
        lam = self.options.stats_decay
        self.noise_sum[envs] += noise
        self.signal_sum[envs] += signal
        self.noise_ema[envs] = lam * self.noise_ema[envs] + (1.0 - lam) * noise
        self.signal_ema[envs] = lam * self.signal_ema[envs] + (1.0 - lam) * signal
        self.last_ratio[envs] = _log_ratio(noise, signal) * mask

    def features(self, sel: np.ndarray | slice) -> np.ndarray:
        """Extra observation entries, shape (B', N, extra_dim)."""
        ab, opt = self.batch, self.options
        mask = ab.mask[sel]
        b = mask.shape[0]
        parts = []
        if opt.share_reciprocal:
            parts.append(self.last_ratio[sel])
        if opt.link_stats:
            parts.append(_log_ratio(self.noise_sum[sel], self.signal_sum[sel]) * mask)
            parts.append(_log_ratio(self.noise_ema[sel], self.signal_ema[sel]) * mask)
        if opt.agent_id:
            parts.append(np.broadcast_to(np.eye(ab.num_agents), (b, ab.num_agents, ab.num_agents)))
        if opt.degree_feature:
            parts.append((ab.degree[sel] / ab.max_degree)[:, :, None])
        if not parts:
            return np.zeros((b, ab.num_agents, 0))
        return np.concatenate(parts, axis=-1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of the extra entries."""
        ab, opt = self.batch, self.options
        d, c = ab.max_degree, FEATURE_LOG_CLIP
        low, high = [], []
        if opt.share_reciprocal:
            low.append(np.full(d, -c))
            high.append(np.full(d, c))
        if opt.link_stats:
            low.append(np.full(2 * d, -c))
            high.append(np.full(2 * d, c))
        if opt.agent_id:
            low.append(np.zeros(ab.num_agents))
            high.append(np.ones(ab.num_agents))
        if opt.degree_feature:
            low.append(np.zeros(1))
            high.append(np.ones(1))
        if not low:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(low), np.concatenate(high)


#: Keyword names of the options (ParallelEnv and SharedPolicyVecEnv arguments).
OBSERVATION_OPTION_NAMES = tuple(f.name for f in fields(ObservationOptions))


def _log_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``log(num / den)`` clipped to ``[-50, 50]``; 0 where both are 0 (padding)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.log(np.maximum(num, TINY) / np.maximum(den, TINY))
    r = np.where((num <= 0) & (den <= 0), 0.0, r)
    return np.clip(np.nan_to_num(r, nan=0.0), -FEATURE_LOG_CLIP, FEATURE_LOG_CLIP)


def state_bounds(batch: AgentView, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` of :func:`global_state` (float32)."""
    n_agents, d, n, c = batch.num_agents, batch.max_degree, batch.state_dim, batch.measurement_clip
    a = batch.action_dim
    if mode == "measurements":
        low = np.concatenate([np.full(n_agents * d * n, -c), np.zeros(n_agents * d), [0.0]])
        high = np.concatenate([np.full(n_agents * d * n, c), np.ones(n_agents * d), [1.0]])
    elif mode == "privileged":
        low = np.concatenate(
            [np.full(n_agents * n, -c), [-FEATURE_LOG_CLIP], -np.ones(n_agents * a), [0.0]]
        )
        high = np.concatenate(
            [np.full(n_agents * n, c), [FEATURE_LOG_CLIP], np.ones(n_agents * a), [1.0]]
        )
    else:
        raise ValueError(f"state mode must be one of {STATE_MODES}, found {mode!r}")
    return low.astype(np.float32), high.astype(np.float32)


def global_state(batch: AgentView, mode: str, envs: np.ndarray | None = None) -> np.ndarray:
    """The state a centralised critic sees, shape (B', state_dim), float32.

    ``"measurements"``: every agent's padded last-interval measurements over
    ``s`` (clipped to ``c``), every mask and ``t / T`` -- what the agents
    measured together, nothing privileged.  ``"privileged"``: the *true*
    disagreement vector ``(x_i - avg x) / s`` (clipped), ``log(||delta||^2 /
    ||delta(0)||^2)`` (clipped), every agent's last action and ``t / T``; it
    holds what no agent measures and is meant for critics only (centralised
    training, decentralised execution).
    """
    sel = slice(None) if envs is None else np.asarray(envs, dtype=np.int64)
    eng, c = batch.engine, batch.measurement_clip
    frac = (eng.steps[sel] / eng.max_steps)[:, None]
    if mode == "measurements":
        g = batch._gathered[sel]
        b = g.shape[0]
        meas = np.clip(g / batch.scale[sel][:, :, None, None], -c, c).reshape(b, -1)
        mask = batch.mask[sel].reshape(b, -1)
        out = np.concatenate([meas, mask, frac], axis=1)
    elif mode == "privileged":
        x = eng.state[sel]
        b = x.shape[0]
        rel = (x - x.mean(axis=1, keepdims=True)) / batch.nominal_scale
        rel = np.clip(rel, -c, c).reshape(b, -1)
        ratio = np.log(np.maximum(eng.delta_sq[sel], TINY) / eng.delta0_sq[sel])
        ratio = np.clip(ratio, -FEATURE_LOG_CLIP, FEATURE_LOG_CLIP)[:, None]
        act = batch.last_action[sel].reshape(b, -1)
        out = np.concatenate([rel, ratio, act, frac], axis=1)
    else:
        raise ValueError(f"state mode must be one of {STATE_MODES}, found {mode!r}")
    return out.astype(np.float32)
