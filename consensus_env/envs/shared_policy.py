"""Parameter-sharing training of ``NoisyConsensus-v0`` with stable-baselines3.

:class:`SharedPolicyVecEnv` is an SB3 :class:`~stable_baselines3.common.vec_env.VecEnv`
whose rows are every agent of ``num_envs`` parallel episodes: row
``b * N + i`` is agent ``i`` of episode ``b``.  All episodes live in one
:class:`~consensus_env.envs.agent_batch.AgentBatch` (one
:class:`~consensus_env.envs.episode_batch.EpisodeBatch`, one integrator call per step,
no per-episode Python loop), so one PPO policy trains on all agents at once
-- parameter sharing without SuperSuit.  :class:`SharedPolicyAdapter` plays a
trained model back in the ParallelEnv.

From the shell, ``consensus-env train --env consensus_env/NoisyConsensus-v0``
trains on this VecEnv (checkpoints, exact resume, evaluation callback) and
``consensus-env evaluate --policies model:<path>`` plays a model back.  In
Python::

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor
    from consensus_env.envs.shared_policy import SharedPolicyVecEnv, SharedPolicyAdapter, play
    from consensus_env import parallel_env

    venv = VecMonitor(SharedPolicyVecEnv("hetero_ring10", 16, seed=0))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=1024).learn(200_000)
    results = play(parallel_env(scenario="hetero_ring10"), SharedPolicyAdapter(model), seed=1000)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from consensus_env.constants import NOISY_CONSENSUS_MEASUREMENT_CLIP
from consensus_env.envs.agent_batch import agent_batch_for
from consensus_env.envs.observations import (
    global_state,
)
from consensus_env.envs.reset_options import check_reset_options, warned_keys
from consensus_env.envs.sb3 import float32_rewards
from consensus_env.scenario.spec import Scenario

__all__ = ["SharedPolicyAdapter", "SharedPolicyVecEnv", "play"]


class SharedPolicyVecEnv(VecEnv):
    """Every agent of ``num_envs`` NoisyConsensus-v0 episodes as one SB3 row.

    Parameters
    ----------
    scenario : str, Path, Scenario or mapping
        As for :class:`~consensus_env.envs.parallel.NoisyConsensusParallelEnv`.
    num_envs : int
        Parallel episodes ``B``; the VecEnv has ``B * N`` rows.  (Scenario
        first, then ``num_envs``: the order of
        :class:`~consensus_env.envs.sb3.ConsensusVecEnv` too.)
    seed : int, optional
        Episode ``b`` is seeded ``seed + b`` at the first reset -- the same
        stream as ``NoisyConsensusParallelEnv.reset(seed=seed + b)``.  Later
        episodes (autoreset) continue each episode's generator, as repeated
        ``reset()`` calls of the ParallelEnv do.
    action_mode, reward_scope, measurement_clip, **overrides
        As for the ParallelEnv.  ``overrides`` may also hold the ParallelEnv's
        observation options (``share_reciprocal``, ``link_stats``,
        ``stats_decay``, ``agent_id``, ``degree_feature``, ``state_mode``):
        every row then carries the same optional entries.
    backend, device :
        Array back end of the integrator (``"numpy"``, ``"torch"`` or ``"numba"``)
        and its device; see :class:`~consensus_env.sim.dynamics.ConsensusSDE`.

    Notes
    -----
    ``observation_space``/``action_space`` are one agent's spaces (identical
    for all agents, thanks to the padding).  All agents of an episode end
    together; their rows then carry ``terminal_observation``,
    ``TimeLimit.truncated`` and ``diverged`` in their info, and the episode is
    reset in the same step (SB3's autoreset).  Wrap with ``VecMonitor`` for
    episode statistics.  ``seed(s)`` seeds episode ``b`` with ``s + b``.
    """

    def __init__(
        self,
        scenario: str | Path | Scenario | Mapping[str, Any] = "hetero_ring10",
        num_envs: int = 16,
        *,
        seed: int | None = None,
        action_mode: str | None = None,
        reward_scope: str = "team",
        measurement_clip: float = NOISY_CONSENSUS_MEASUREMENT_CLIP,
        backend: str = "numpy",
        device: Any = None,
        **overrides: Any,
    ) -> None:
        self.batch = agent_batch_for(
            scenario,
            num_envs,
            seed=seed,
            action_mode=action_mode,
            reward_scope=reward_scope,
            measurement_clip=measurement_clip,
            backend=backend,
            device=device,
            **overrides,
        )
        self.scenario = sc = self.batch.scenario
        self.render_mode = None
        self.observation_options = self.batch.observation_options
        self.num_parallel = num_envs
        self.num_agents = sc.num_agents
        low, high = self.batch.observation_bounds()
        obs_space = spaces.Box(low, high, dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.batch.action_dim,), dtype=np.float32)
        super().__init__(num_envs * sc.num_agents, obs_space, act_space)
        self._env_seeds: list[int | None] = [
            None if seed is None else seed + b for b in range(num_envs)
        ]
        self._rngs: list[np.random.Generator] | None = None
        self._actions: np.ndarray | None = None

    # ---------------------------------------------------------------- api
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed episode ``b`` with ``seed + b`` at the next :meth:`reset`."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._env_seeds = [seed + b for b in range(self.num_parallel)]
        return [s for s in self._env_seeds for _ in range(self.num_agents)]

    def reset(self) -> np.ndarray:
        """Reset every episode; returns observations of shape (B * N, obs_dim).

        Takes no reset options: options set with ``set_options`` are ignored
        with a ``UserWarning`` naming them (once per key).
        """
        for opts in self._options:
            check_reset_options("SharedPolicyVecEnv", opts, warned=warned_keys(self))
        rngs = []
        for b, s in enumerate(self._env_seeds):
            if s is not None or self._rngs is None:
                rngs.append(seeding.np_random(s)[0])
            else:
                rngs.append(self._rngs[b])
        self._rngs = rngs
        self._env_seeds = [None] * self.num_parallel
        self.batch.reset(np.arange(self.num_parallel), rngs)
        self._reset_seeds()
        self._reset_options()
        return self.batch.observe().reshape(self.num_envs, -1)

    def step_async(self, actions: np.ndarray) -> None:
        """Store actions of shape (B * N, action_dim) for :meth:`step_wait`."""
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Advance every episode one control interval (one integrator call)."""
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        ab = self.batch
        b, n_agents = self.num_parallel, self.num_agents
        actions = self._actions.reshape(b, n_agents, ab.action_dim)
        self._actions = None
        out, rew = ab.step(actions)
        obs = ab.observe()
        done_env = out.terminated | out.truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done_env.any():
            done_idx = np.flatnonzero(done_env)
            for e in done_idx.tolist():
                truncated = bool(out.truncated[e] and not out.terminated[e])
                drift = float(np.sqrt(out.drift_sq[e]))
                for i in range(n_agents):
                    infos[e * n_agents + i] = {
                        "terminal_observation": obs[e, i].copy(),
                        "TimeLimit.truncated": truncated,
                        "diverged": bool(out.terminated[e]),
                        "drift": drift,
                    }
            ab.reset(done_idx, [self._rngs[e] for e in done_idx.tolist()])
            obs[done_idx] = ab.observe(done_idx)
        dones = np.repeat(done_env, n_agents)
        # Finite float32 within REWARD_BOUND (see consensus_env.envs.sb3).
        rewards, clipped = float32_rewards(rew.reshape(-1))
        self.reward_clip_count = getattr(self, "reward_clip_count", 0) + int(clipped.sum())
        for i in np.flatnonzero(clipped).tolist():
            infos[i]["reward_clipped"] = True
        for info in infos:
            info["reward_clip_count"] = self.reward_clip_count
        return obs.reshape(self.num_envs, -1), rewards, dones, infos

    def close(self) -> None:
        """Nothing to release."""

    def global_states(self) -> np.ndarray:
        """The ParallelEnv's ``state()`` of every episode, shape (B, state_dim)."""
        return global_state(self.batch, self.observation_options.state_mode)

    # ---------------------------------------- attribute plumbing (one engine)
    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``getattr(self, attr_name)`` once per requested row (all rows share one engine)."""
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the shared engine wrapper (affects every row)."""
        setattr(self, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the shared wrapper once; its result is repeated per row."""
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """No row is a wrapped Gymnasium env."""
        return [False for _ in self._indices(indices)]


class SharedPolicyAdapter:
    """Play a shared SB3 policy in the ParallelEnv: one ``predict`` for all live agents.

    Parameters
    ----------
    model : object with ``predict(obs, deterministic=...)``
        A trained SB3 model (e.g. ``PPO``) on :class:`SharedPolicyVecEnv`.
    deterministic : bool
        Use the policy's mean action.
    """

    def __init__(self, model: Any, deterministic: bool = True) -> None:
        if not hasattr(model, "predict"):
            raise TypeError(f"model must have a predict method, found {type(model).__name__}")
        self.model = model
        self.deterministic = deterministic

    def __call__(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Actions for every agent in ``observations``."""
        if not observations:
            return {}
        agents = list(observations)
        obs = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
        act, _ = self.model.predict(obs, deterministic=self.deterministic)
        act = np.asarray(act, dtype=np.float32).reshape(len(agents), -1)
        return {a: act[k] for k, a in enumerate(agents)}


def play(
    env: ParallelEnv,
    policy: Any,
    episodes: int = 1,
    seed: int | None = None,
) -> list[dict[str, Any]]:
    """Run ``policy`` (observations dict -> actions dict) in a ParallelEnv.

    Episode ``e`` is reset with ``seed + e`` (or unseeded).  Returns one
    summary per episode: ``return`` (sum over steps of the mean agent
    reward), ``length``, ``diverged``, ``final_disagreement_sq``,
    ``final_drift`` and ``mean_gain`` (per agent, list).
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, found {episodes!r}")
    results = []
    for ep in range(episodes):
        obs, infos = env.reset(seed=None if seed is None else seed + ep)
        total, length, gains, last = 0.0, 0, [], {}
        while env.agents:
            obs, rew, _term, _trunc, infos = env.step(policy(obs))
            total += float(np.mean(list(rew.values())))
            length += 1
            gains.append([infos[a].get("gain", 0.0) for a in env.possible_agents if a in infos])
            last = next(iter(infos.values()))
        results.append(
            {
                "return": total,
                "length": length,
                "diverged": bool(last.get("diverged", False)),
                "final_disagreement_sq": float(last.get("disagreement_sq", np.nan)),
                "final_drift": float(last.get("drift", np.nan)),
                "mean_gain": np.mean(gains, axis=0).tolist() if gains else [],
            }
        )
    return results
