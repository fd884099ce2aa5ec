"""``NoisyConsensus-v0`` as a batched TorchRL environment (one agent group).

:class:`NoisyConsensusTorchRLEnv` is a :class:`torchrl.envs.EnvBase` with
``batch_size = [num_envs]`` over the package's batched per-agent engine
(:class:`~consensus_env.envs.agent_batch.AgentBatch`, the one
:class:`~consensus_env.envs.shared_policy.SharedPolicyVecEnv` uses): all
episodes advance in one integrator call per step.  TorchRL's own wrapper of
the ParallelEnv (:class:`~torchrl.envs.libs.pettingzoo.PettingZooWrapper`)
steps one episode at a time through dicts keyed by agent, which is what this
module replaces; it follows the conventions of TorchRL's wrapper of the
vectorised simulator VMAS (``torchrl/envs/libs/vmas.py``):

* one agent group (default name ``"agent"``, PettingZooWrapper's name for
  agents ``agent_0 ... agent_{N-1}``) with leading dims ``[num_envs, N]``:
  ``("agent", "observation")`` ``[B, N, obs_dim]`` and ``("agent", "action")``
  ``[B, N, action_dim]`` with the ParallelEnv's bounds (its observation
  options included), ``("agent", "reward")`` ``[B, N, 1]``;
* ``"state"`` ``[B, state_dim]``: the ParallelEnv's ``state()`` (``state_mode``
  chooses measurements or the privileged true state) for centralised critics;
* ``"done"``, ``"terminated"``, ``"truncated"`` per episode ``[B, 1]`` and the
  same broadcast to the agents under ``"agent"`` ``[B, N, 1]`` (all agents of
  an episode end together): ``terminated`` is the divergence guard,
  ``truncated`` the horizon;
* ``"team_reward"`` ``[B, 1]`` (an observation entry, 0 after reset): the
  team reward of the step whatever ``reward_scope`` the agents are paid with,
  for learning curves;
* no auto-reset inside the env: a finished episode keeps its terminal
  observation until :meth:`reset` is called with a ``"_reset"`` mask
  (``[B, 1]`` at the root, or ``[B, N, 1]`` under the group), which
  :meth:`~torchrl.envs.EnvBase.step_and_maybe_reset` and the collectors do.
  Only the masked episodes are restarted (one vectorised
  :meth:`AgentBatch.reset`).

Random numbers: episode ``b`` has its own :class:`numpy.random.Generator`.
``set_seed(s)`` (or ``seed=s``) gives episode ``b`` the generator of
``NoisyConsensusParallelEnv.reset(seed=s + b)``; later resets of that episode
continue its generator, as repeated ``reset()`` calls of the ParallelEnv do.
So episode ``b`` of this env, fed the same actions, reproduces the
ParallelEnv's trajectory seeded ``s + b`` (and row block ``b`` of
``SharedPolicyVecEnv(seed=s)``), bit for bit.  Rewards are float32, clipped to
``+-FLOAT32_REWARD_BOUND`` as in the SB3 VecEnvs.

This module imports torch, torchrl and tensordict; nothing in
``import consensus_env`` imports it.  Example::

    from torchrl.envs.utils import check_env_specs
    from consensus_env.envs.torchrl_env import NoisyConsensusTorchRLEnv

    env = NoisyConsensusTorchRLEnv("hetero_ring10", 64, seed=0, link_stats=True, agent_id=True)
    check_env_specs(env)
    td = env.rollout(50)  # batch [64, 50]; td["next", "agent", "reward"]: [64, 50, 10, 1]
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium.utils import seeding
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from consensus_env.constants import NOISY_CONSENSUS_MEASUREMENT_CLIP
from consensus_env.envs.agent_batch import agent_batch_for
from consensus_env.envs.observations import (
    global_state,
    state_bounds,
)
from consensus_env.envs.sb3 import float32_rewards
from consensus_env.scenario.spec import Scenario

__all__ = ["NoisyConsensusTorchRLEnv"]


class NoisyConsensusTorchRLEnv(EnvBase):
    """``num_envs`` NoisyConsensus-v0 episodes as one batched TorchRL env (module docstring).

    Parameters
    ----------
    scenario : str, Path, Scenario or mapping
        As for :class:`~consensus_env.envs.parallel.NoisyConsensusParallelEnv`.
    num_envs : int
        Parallel episodes ``B`` (the env's ``batch_size``).
    seed : int, optional
        Episode ``b`` is seeded ``seed + b`` (see the module docstring); without
        it the first reset draws fresh entropy.
    action_mode, reward_scope, measurement_clip, **overrides
        As for the ParallelEnv; ``overrides`` may hold its observation options
        (``share_reciprocal``, ``link_stats``, ``stats_decay``, ``agent_id``,
        ``degree_feature``, ``state_mode``) and scenario overrides.
    backend : {"numpy", "torch", "numba"}
        Array back end of the integrator (see
        :class:`~consensus_env.sim.dynamics.ConsensusSDE`); the TensorDicts are on
        the CPU.
    group : str
        Name of the agent group.

    Raises
    ------
    ValueError, TypeError
        Bad ``num_envs``, ``seed``, ``group`` or any option the ParallelEnv
        refuses.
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
        group: str = "agent",
        **overrides: Any,
    ) -> None:
        if not isinstance(group, str) or not group or group in ("state", "team_reward"):
            raise ValueError(
                f"group must be a non-empty name other than 'state'/'team_reward', found {group!r}"
            )
        self.agent_batch = agent_batch_for(
            scenario,
            num_envs,
            seed=seed,
            action_mode=action_mode,
            reward_scope=reward_scope,
            measurement_clip=measurement_clip,
            backend=backend,
            **overrides,
        )
        self.scenario = sc = self.agent_batch.scenario
        self.observation_options = self.agent_batch.observation_options
        self.group = group
        self.num_agents = sc.num_agents
        super().__init__(device="cpu", batch_size=torch.Size([num_envs]))
        self._rngs: list[np.random.Generator] | None = None
        self._live = np.zeros(num_envs, dtype=bool)
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    # --------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        ab, g = self.agent_batch, self.group
        b, n = ab.num_envs, ab.num_agents
        low, high = ab.observation_bounds()
        s_low, s_high = state_bounds(ab, self.observation_options.state_mode)
        agents = torch.Size([b, n])

        def box(lo: np.ndarray, hi: np.ndarray, shape: torch.Size) -> Bounded:
            return Bounded(
                low=torch.from_numpy(lo).expand(shape).clone(),
                high=torch.from_numpy(hi).expand(shape).clone(),
                shape=shape,
                dtype=torch.float32,
            )

        self.observation_spec = Composite(
            {
                g: Composite(
                    {"observation": box(low, high, torch.Size([b, n, low.size]))}, shape=agents
                ),
                "state": box(s_low, s_high, torch.Size([b, s_low.size])),
                "team_reward": Unbounded(shape=(b, 1), dtype=torch.float32),
            },
            shape=(b,),
        )
        a = ab.action_dim
        self.action_spec = Composite(
            {
                g: Composite(
                    {"action": Bounded(-1.0, 1.0, shape=(b, n, a), dtype=torch.float32)},
                    shape=agents,
                )
            },
            shape=(b,),
        )
        self.reward_spec = Composite(
            {g: Composite({"reward": Unbounded(shape=(b, n, 1))}, shape=agents)}, shape=(b,)
        )

        def flags(shape: tuple[int, ...]) -> dict[str, Categorical]:
            return {
                k: Categorical(2, shape=shape, dtype=torch.bool)
                for k in ("done", "terminated", "truncated")
            }

        self.done_spec = Composite(
            {**flags((b, 1)), g: Composite(flags((b, n, 1)), shape=agents)}, shape=(b,)
        )

    # ---------------------------------------------------------------- seed
    def _set_seed(self, seed: int | None) -> None:
        """Episode ``b`` gets the ParallelEnv's generator of ``reset(seed=seed + b)``."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
            raise TypeError(f"seed must be an int or None, found {seed!r}")
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._rngs = [
            seeding.np_random(int(seed) + b)[0] for b in range(self.agent_batch.num_envs)
        ]

    # --------------------------------------------------------------- reset
    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """Episodes to restart from the ``"_reset"`` entries, or None for all."""
        if tensordict is None:
            return None
        b = self.agent_batch.num_envs
        mask = tensordict.get("_reset", None)
        if mask is not None:
            return mask.reshape(b, -1).any(-1).cpu().numpy()
        mask = tensordict.get((self.group, "_reset"), None)
        if mask is not None:
            return mask.reshape(b, -1).any(-1).cpu().numpy()
        return None

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        ab = self.agent_batch
        mask = self._reset_mask(tensordict)
        if self._rngs is None:
            self._set_seed(None)
            mask = None  # the first reset starts every episode
        envs = np.arange(ab.num_envs) if mask is None else np.flatnonzero(mask)
        if envs.size:
            ab.reset(envs, [self._rngs[e] for e in envs.tolist()])
            self._live[envs] = True
        b = ab.num_envs
        return self._output(
            ab.observe(),
            team=np.zeros(b, dtype=np.float32),
            reward=None,
            terminated=np.zeros(b, dtype=bool),
            truncated=np.zeros(b, dtype=bool),
        )

    # ---------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        ab = self.agent_batch
        if not self._live.all():
            raise RuntimeError(
                "step() on an episode that has ended: reset it first "
                f"(episodes {np.flatnonzero(~self._live).tolist()}; reset with a '_reset' mask)"
            )
        action = tensordict.get((self.group, "action"))
        out, rew = ab.step(action.detach().to("cpu", torch.float64).numpy())
        reward, _ = float32_rewards(rew)
        team, _ = float32_rewards(out.reward)
        term = np.asarray(out.terminated, dtype=bool)
        trunc = np.asarray(out.truncated, dtype=bool)
        self._live &= ~(term | trunc)
        return self._output(
            ab.observe(), team=team, reward=reward, terminated=term, truncated=trunc
        )

    def _output(
        self,
        obs: np.ndarray,
        *,
        team: np.ndarray,
        reward: np.ndarray | None,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> TensorDict:
        ab, g = self.agent_batch, self.group
        b, n = ab.num_envs, ab.num_agents
        done = terminated | truncated
        per_agent = {"observation": torch.from_numpy(obs)}
        if reward is not None:
            per_agent["reward"] = torch.from_numpy(np.ascontiguousarray(reward[..., None]))
        root = {}
        for key, val in (("done", done), ("terminated", terminated), ("truncated", truncated)):
            root[key] = torch.from_numpy(val[:, None].copy())
            per_agent[key] = torch.from_numpy(np.repeat(val[:, None, None], n, axis=1))
        state = global_state(ab, self.observation_options.state_mode)
        root["state"] = torch.from_numpy(np.ascontiguousarray(state, dtype=np.float32))
        root["team_reward"] = torch.from_numpy(np.asarray(team, dtype=np.float32)[:, None])
        root[g] = TensorDict(per_agent, batch_size=(b, n))
        return TensorDict(root, batch_size=(b,))
