"""Per-agent view of a batch of episodes: what every agent observes, does and earns.

:class:`AgentBatch` maps a batched :class:`~consensus_env.envs.episode_batch.EpisodeBatch`
to per-agent observations, actions and rewards.  It is the whole of
``NoisyConsensus-v0`` except the PettingZoo API:
:class:`~consensus_env.envs.parallel.NoisyConsensusParallelEnv` is this view
with one episode, :class:`~consensus_env.envs.shared_policy.SharedPolicyVecEnv`
the same view with many (one row per agent, for parameter-sharing PPO), and
the evaluation harness runs policies on it directly.  It needs neither
PettingZoo nor stable-baselines3.  The ParallelEnv's class docstring is the
specification of every observation entry, action and reward.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from consensus_env.constants import (
    FEATURE_LOG_CLIP,
    NOISY_CONSENSUS_ACTION_MODES,
    NOISY_CONSENSUS_MEASUREMENT_CLIP,
    NOISY_CONSENSUS_REWARD_SCOPES,
    TINY,
)
from consensus_env.envs.episode_batch import EpisodeBatch, StepOutcome
from consensus_env.envs.observations import (
    OBSERVATION_OPTION_NAMES,
    LinkFeatures,
    ObservationOptions,
)
from consensus_env.envs.rewards import step_reward
from consensus_env.envs.single_step import SingleEpisodeStep, unsupported
from consensus_env.scenario.spec import Scenario, resolve_scenario

__all__ = ["AgentBatch", "agent_batch_for", "nominal_scale"]


def nominal_scale(sc: Scenario) -> float:
    """RMS of a relative state ``x_j - x_i`` at the start, from the scenario alone.

    ``normal``: ``sqrt(2) init_scale``; ``uniform``: ``sqrt(2/3) init_scale``;
    ``fixed``: the RMS of ``x_j - x_i`` over the links of ``init_state`` (1 if
    that is 0).  Every agent knows it (it is part of the task), and it is not
    random -- unlike an agent's own sensing-interval measurement, which for
    an agent with one neighbour is ``r (1 + sigma Z / sqrt(D))`` and can be
    arbitrarily close to 0.
    """
    if sc.init == "normal":
        return float(np.sqrt(2.0) * sc.init_scale)
    if sc.init == "uniform":
        return float(np.sqrt(2.0 / 3.0) * sc.init_scale)
    net = sc.build_network(np.random.default_rng(0))
    x = np.asarray(sc.init_state, dtype=np.float64)
    rel = x[net.senders] - x[net.receivers]
    rms = float(np.sqrt((rel**2).sum(axis=-1).mean())) if rel.size else 0.0
    return rms if rms > 0 else 1.0


def _max_degree(sc: Scenario, engine: EpisodeBatch) -> int:
    """Padding width: the largest number of neighbours any episode can give an agent."""
    if not sc.resample_graph:
        return max(1, int(engine.network.neighbor_counts.max()))
    if sc.graph == "random_regular":
        return int(sc.graph_params["degree"])
    return sc.num_agents - 1  # watts_strogatz: degrees vary between draws


class AgentBatch:
    """Per-agent view of ``num_envs`` episodes: observations, actions, rewards.

    Parameters
    ----------
    scenario : Scenario
        The task.
    num_envs : int
        Parallel episodes (one :class:`EpisodeBatch`, one integrator call per step).
    action_mode : {"gain", "control"}
        Agents choose their gain ``k_i`` or their control input ``u_i``.
    reward_scope : {"team", "local"}
        Shared team reward or each agent's own measured-disagreement reward.
    measurement_clip : float
        Bound ``c`` on the normalised measurements.
    observation : ObservationOptions or mapping, optional
        Optional extra features (:mod:`consensus_env.envs.observations`),
        appended after the default entries; default: none (the v0 observation).
    backend, device :
        Array back end of the integrator (``"numpy"``, ``"torch"`` or ``"numba"``)
        and its device; see :class:`~consensus_env.sim.dynamics.ConsensusSDE`.
        One episode in the gain mode on ``"numba"`` takes the fused interval of
        :class:`~consensus_env.envs.single_step.SingleEpisodeStep` (the numba
        general path's numbers bit for bit, without its per-call cost).

    Notes
    -----
    Arrays are laid out ``(num_envs, N, ...)``; agent ``i`` of episode ``b`` is
    row ``b * N + i`` when flattened.  See
    :class:`~consensus_env.envs.parallel.NoisyConsensusParallelEnv`
    for the meaning of every observation entry.
    """

    def __init__(
        self,
        scenario: Scenario,
        num_envs: int = 1,
        *,
        action_mode: str = "gain",
        reward_scope: str = "team",
        measurement_clip: float = NOISY_CONSENSUS_MEASUREMENT_CLIP,
        observation: ObservationOptions | dict | None = None,
        backend: str = "numpy",
        device: Any = None,
    ) -> None:
        self.observation_options = ObservationOptions.from_any(observation)
        if action_mode not in NOISY_CONSENSUS_ACTION_MODES:
            raise ValueError(
                f"action_mode must be one of {NOISY_CONSENSUS_ACTION_MODES}, found {action_mode!r}"
            )
        if reward_scope not in NOISY_CONSENSUS_REWARD_SCOPES:
            raise ValueError(
                f"reward_scope must be one of {NOISY_CONSENSUS_REWARD_SCOPES}, "
                f"found {reward_scope!r}"
            )
        if (
            isinstance(measurement_clip, bool)
            or not isinstance(measurement_clip, int | float)
            or not np.isfinite(measurement_clip)
            or measurement_clip <= 0
        ):
            raise ValueError(
                f"measurement_clip must be a finite number > 0, found {measurement_clip!r}"
            )
        self.scenario = sc = scenario
        self.engine = eng = EpisodeBatch(sc, num_envs, backend=backend, device=device)
        self.num_envs = b = num_envs
        self.num_agents = n_agents = sc.num_agents
        self.state_dim = n = sc.state_dim
        self.action_mode = action_mode
        self.reward_scope = reward_scope
        self.measurement_clip = float(measurement_clip)
        self.max_degree = d = _max_degree(sc, eng)
        self.action_dim = 1 if action_mode == "gain" else n
        e = eng.network.num_channels
        # table[b, i, s]: channel of agent i's s-th neighbour in episode b (E = zero pad).
        self._table = np.full((b, n_agents, d), e, dtype=np.int64)
        self._fill_tables(np.arange(b))
        self._shared_table = not sc.resample_graph
        #: Measurement normaliser s (nominal relative-state RMS, see nominal_scale).
        self.nominal_scale = s_nom = nominal_scale(sc)
        self.scale = np.full((b, n_agents), s_nom)
        self.q0 = np.full((b, n_agents), s_nom**2)
        self.q = np.ones((b, n_agents))
        self._q_prev = np.ones((b, n_agents))
        self._reset_action = float(sc.action_from_gain(0.0)) if action_mode == "gain" else 0.0
        self.last_action = np.full((b, n_agents, self.action_dim), self._reset_action)
        self.gains = np.zeros((b, n_agents))
        self.controls = np.zeros((b, n_agents, n))
        self._gathered = np.zeros((b, n_agents, d, n))
        self.obs_dim = d * n + d + 1 + self.action_dim + 1
        opts = self.observation_options
        self.link_features = None if opts.is_default else LinkFeatures(self, opts)
        self.obs_dim += opts.extra_dim(d, n_agents)
        self._fixed: tuple[np.ndarray, ...] | None = None  # (mask, degree, max(degree, 1))
        if self._shared_table:  # fixed graph: built once, read-only
            fixed = (self.mask, self.degree, np.maximum(self.degree, 1))
            for arr in fixed:
                arr.flags.writeable = False
            self._fixed = fixed
        self._fast = None
        if action_mode == "gain" and unsupported(eng, per_agent=True) is None:
            self._fast = SingleEpisodeStep(eng, per_agent=True)

    # ---------------------------------------------------------- structure
    def _fill_tables(self, envs: np.ndarray) -> None:
        e = self.engine.network.num_channels
        for b in envs.tolist():
            net = self.engine.network_of(b)
            off = net.channel_offsets
            deg = np.diff(off)
            if deg.max(initial=0) > self.max_degree:
                raise ValueError(
                    f"episode graph has degree {int(deg.max())} > padding {self.max_degree}"
                )
            tab = np.full((self.num_agents, self.max_degree), e, dtype=np.int64)
            slot = np.arange(net.num_channels) - off[net.receivers]
            tab[net.receivers, slot] = np.arange(net.num_channels)
            self._table[b] = tab

    @property
    def mask(self) -> np.ndarray:
        """``1`` where a padded slot holds a real neighbour, shape (B, N, d)."""
        if getattr(self, "_fixed", None) is not None:
            return self._fixed[0]
        return (self._table < self.engine.network.num_channels).astype(np.float64)

    @property
    def degree(self) -> np.ndarray:
        """Number of neighbours of each agent, shape (B, N)."""
        if getattr(self, "_fixed", None) is not None:
            return self._fixed[1]
        return (self._table < self.engine.network.num_channels).sum(axis=-1)

    def neighbours(self, env: int = 0) -> np.ndarray:
        """Sender of each padded slot (``-1`` for padding), shape (N, d)."""
        net = self.engine.network_of(env)
        tab = self._table[env]
        snd = np.append(net.senders, -1)
        return snd[tab]

    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite ``(low, high)`` of one agent's observation (float32)."""
        d, n, c = self.max_degree, self.state_dim, self.measurement_clip
        low = np.concatenate(
            [
                np.full(d * n, -c),
                np.zeros(d),
                [-FEATURE_LOG_CLIP],
                -np.ones(self.action_dim),
                [0.0],
            ]
        )
        high = np.concatenate(
            [np.full(d * n, c), np.ones(d), [FEATURE_LOG_CLIP], np.ones(self.action_dim), [1.0]]
        )
        if self.link_features is not None:
            lo_x, hi_x = self.link_features.bounds()
            low, high = np.concatenate([low, lo_x]), np.concatenate([high, hi_x])
        return low.astype(np.float32), high.astype(np.float32)

    # -------------------------------------------------------- measurements
    def _gather(self, envs: np.ndarray | None = None) -> np.ndarray:
        """Own measurements padded per agent, shape (len(envs), N, d, n)."""
        meas = self.engine.measurements if envs is None else self.engine.measurements[envs]
        b, e, n = meas.shape
        pad = np.zeros((b, e + 1, n), dtype=meas.dtype)  # (B, E + 1, n): last row the pad
        pad[:, :e] = meas
        if self._shared_table:
            return pad[:, self._table[0]]
        tab = self._table if envs is None else self._table[envs]
        return pad[np.arange(pad.shape[0])[:, None, None], tab]

    @staticmethod
    def _own_q(gathered: np.ndarray, channels: np.ndarray) -> np.ndarray:
        """Measured disagreement of each agent: mean over its channels of ``||m_e||^2``
        (``channels``: its number of neighbours, at least 1)."""
        return (gathered**2).sum(axis=(-2, -1)) / channels

    # --------------------------------------------------------------- reset
    def reset(self, envs: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Start new episodes ``envs`` (one generator each) and their sensing interval."""
        envs = np.asarray(envs, dtype=np.int64).reshape(-1)
        if self._fast is not None and envs.tolist() == [0] and len(rngs) == 1:
            self._fast.reset(rngs[0])
        else:
            self.engine.reset(envs, rngs)
        if not self._shared_table:
            self._fill_tables(envs)
        g = self._gather(envs)
        q = self._own_q(g, np.maximum(self.degree[envs], 1))
        self._gathered[envs] = g
        if self.link_features is not None:
            self.link_features.reset(envs, g)
        self.q[envs] = q
        self._q_prev[envs] = np.maximum(q, TINY)
        self.last_action[envs] = self._reset_action
        self.gains[envs] = 0.0
        self.controls[envs] = 0.0

    # ---------------------------------------------------------------- step
    def control_scale(self) -> np.ndarray:
        """``c_i = k_max deg_i s``: the input of action ``+-1`` in control mode, (B, N)."""
        return self.scenario.gain_range[1] * self.degree * self.scale

    def step(self, actions: np.ndarray) -> tuple[StepOutcome, np.ndarray]:
        """Apply actions of shape (B, N, action_dim) in ``[-1, 1]``; return the
        engine's outcome and per-agent rewards (B, N)."""
        a = np.asarray(actions, dtype=np.float64)
        shape = (self.num_envs, self.num_agents, self.action_dim)
        if a.shape != shape:
            a = a.reshape(shape) if a.size == np.prod(shape) else a
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape}, found {np.shape(actions)}")
        if not np.isfinite(a).all():
            raise ValueError("actions must be finite, found NaN or inf")
        a = np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip, in two ufunc calls
        sc = self.scenario
        if self._fast is not None:
            k, out = self._fast_engine_step(a[..., 0])
            own_effort = k**2
        elif self.action_mode == "gain":
            k = sc.gain_from_action(a[..., 0])
            self.gains = k
            own_effort = k**2
            out = self.engine.step(gain=k)
        else:
            u = a * self.control_scale()[:, :, None]
            self.controls = u
            own_effort = (a**2).sum(axis=-1)
            out = self.engine.step(
                gain=np.zeros(self.num_envs), drive=u, effort=own_effort.mean(axis=1)
            )
        self.last_action = a
        g = self._gather()
        self._gathered = g
        if self.link_features is not None:
            self.link_features.step(g)
        q = self._own_q(g, np.maximum(self.degree, 1) if self._fixed is None else self._fixed[2])
        self.q = q
        if self.reward_scope == "team" and self.num_envs == 1:
            rew = np.full((1, self.num_agents), out.reward[0])
        elif self.reward_scope == "team":
            rew = np.repeat(out.reward[:, None], self.num_agents, axis=1)
        else:
            rew = self._local_reward(q, own_effort, out)
        self._q_prev = np.maximum(q, TINY)
        return out, rew

    def _fast_engine_step(self, a: np.ndarray) -> tuple[np.ndarray, StepOutcome]:
        """:meth:`EpisodeBatch.step` with per-agent gains through the fused interval."""
        eng = self.engine
        k, reward, term, trunc = self._fast.step(a, eng.rngs[0])
        self.gains = k
        out = StepOutcome(
            measurements=eng.measurements,
            reward=np.array([reward]),
            delta_sq=eng.delta_sq.copy(),
            drift_sq=eng.drift_sq.copy(),
            terminated=np.array([term]),
            truncated=np.array([trunc]),
        )
        return k, out

    def _local_reward(self, q: np.ndarray, own_effort: np.ndarray, out: StepOutcome) -> np.ndarray:
        """Each agent's reward from its own measured disagreement ``q_i``, (B, N)."""
        r = step_reward(
            self.scenario,
            np.maximum(q, TINY),
            reference=self.q0,
            previous=self._q_prev,
            effort=own_effort,
        )
        # A diverged interval has no measurements: every agent gets the team reward.
        return np.where(out.terminated[:, None], out.reward[:, None], r)

    # --------------------------------------------------------- observation
    def observe(self, envs: np.ndarray | None = None) -> np.ndarray:
        """Observations, shape (len(envs), N, obs_dim), float32.

        Assembled in float64 and rounded once (the entries are those of the
        class docstring of the ParallelEnv, in its order).
        """
        sel = slice(None) if envs is None else np.asarray(envs, dtype=np.int64)
        g = self._gathered[sel]
        b, n_agents = g.shape[0], self.num_agents
        c, d, a_dim = self.measurement_clip, self.max_degree, self.action_dim
        dn = d * self.state_dim
        buf = np.empty((b, n_agents, dn + d + a_dim + 2))
        meas = g / self.scale[sel][:, :, None, None]
        buf[..., :dn] = _clip(meas, -c, c).reshape(b, n_agents, dn)
        buf[..., dn : dn + d] = self.mask[sel]
        log_q = np.log(np.maximum(self.q[sel], TINY) / self.q0[sel])
        buf[..., dn + d] = _clip(log_q, -FEATURE_LOG_CLIP, FEATURE_LOG_CLIP)
        buf[..., dn + d + 1 : dn + d + 1 + a_dim] = self.last_action[sel]
        buf[..., -1] = (self.engine.steps[sel] / self.engine.max_steps)[:, None]
        if self.link_features is not None:
            buf = np.concatenate([buf, self.link_features.features(sel)], axis=-1)
        return buf.astype(np.float32)


def _clip(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``np.clip(x, lo, hi)`` (``minimum(maximum(x, lo), hi)``) in place, two ufunc calls."""
    np.maximum(x, lo, out=x)
    return np.minimum(x, hi, out=x)


def agent_batch_for(
    scenario: Any,
    num_envs: int,
    *,
    seed: int | None,
    action_mode: str | None = None,
    reward_scope: str = "team",
    measurement_clip: float = NOISY_CONSENSUS_MEASUREMENT_CLIP,
    backend: str = "numpy",
    device: Any = None,
    **overrides: Any,
) -> AgentBatch:
    """The :class:`AgentBatch` of a batched multi-agent env, from its public arguments.

    The shared-policy SB3 VecEnv and the TorchRL env take the same arguments:
    a scenario spec (preset, file, mapping or :class:`Scenario`) with field
    overrides and the ParallelEnv's observation options mixed into
    ``overrides``, ``num_envs`` and a base ``seed``.  This checks ``num_envs``
    and ``seed``, splits the observation options from the scenario overrides,
    resolves the scenario and defaults ``action_mode`` to ``"control"`` for a
    control scenario and ``"gain"`` otherwise.

    Raises
    ------
    ValueError, TypeError
        Bad ``num_envs`` or ``seed``, or anything :func:`resolve_scenario`
        or :class:`AgentBatch` refuses.
    """
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, found {num_envs!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise TypeError(f"seed must be an int or None, found {seed!r}")
    options = ObservationOptions.from_any(
        {k: overrides.pop(k) for k in OBSERVATION_OPTION_NAMES if k in overrides}
    )
    sc = resolve_scenario(scenario, **overrides)
    if action_mode is None:
        action_mode = "control" if sc.action_mode == "control" else "gain"
    return AgentBatch(
        sc,
        num_envs,
        action_mode=action_mode,
        reward_scope=reward_scope,
        measurement_clip=measurement_clip,
        observation=options,
        backend=backend,
        device=device,
    )
