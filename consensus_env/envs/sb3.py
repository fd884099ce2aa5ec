"""stable-baselines3 ``VecEnv`` over the native batched gain-tuning env.

SB3 cannot consume a Gymnasium ``VectorEnv``; :class:`ConsensusVecEnv` wraps
:class:`~consensus_env.envs.vector.GainTuningVectorEnv` (in ``SAME_STEP``
autoreset mode, which is SB3's convention) so that ::

    from stable_baselines3 import PPO
    from consensus_env.envs.sb3 import ConsensusVecEnv

    model = PPO("MlpPolicy", ConsensusVecEnv("ring10", num_envs=64))
    model.learn(100_000)

trains on all episodes advanced by one integrator call per step.

Rewards cross into torch here, as float32: :func:`float32_rewards` clips them
to ``+-FLOAT32_REWARD_BOUND`` (:mod:`consensus_env.constants`; ``NaN`` to
the lower bound) so that neither the cast nor PPO's squared value errors and
discounted sums overflow float32; every clipped reward sets
``info["reward_clipped"]`` of its sub-env and counts in
``info["reward_clip_count"]`` (clipped rewards of this adapter so far).
The bound is far beyond any reward of a non-diverging episode with the
default ``divergence_threshold`` (whose per-step ``ms`` reward is at least
``-divergence_threshold**2 = -1e12``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from consensus_env.constants import FLOAT32_REWARD_BOUND
from consensus_env.envs.vector import GainTuningVectorEnv

__all__ = ["FLOAT32_REWARD_BOUND", "ConsensusVecEnv", "float32_rewards"]


def float32_rewards(rewards: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rewards as finite float32 within ``[-FLOAT32_REWARD_BOUND, FLOAT32_REWARD_BOUND]``.

    Returns
    -------
    rewards32 : ndarray of float32
    clipped : ndarray of bool
        Which rewards were outside the bound (or ``NaN``).
    """
    r = np.asarray(rewards, dtype=np.float64)
    clipped = ~(np.abs(r) <= FLOAT32_REWARD_BOUND)
    bound = FLOAT32_REWARD_BOUND
    r = np.clip(np.nan_to_num(r, nan=-bound), -bound, bound)
    return r.astype(np.float32), clipped


#: Attributes that ``get_attr`` reports per sub-env rather than shared.
_PER_ENV_ATTRS = ("np_random", "sigma", "network")


class ConsensusVecEnv(VecEnv):
    """SB3 ``VecEnv`` whose sub-envs are the episodes of one native vector env.

    Semantics are SB3's (as :class:`~stable_baselines3.common.vec_env.DummyVecEnv`
    of ``GainTuning-v0`` would give, but batched): ``step_wait`` returns
    ``(obs, rewards, dones, infos)`` with ``dones = terminated | truncated``;
    an ended sub-env is reset at once, its ``infos[i]`` is the info of the
    final step plus ``"terminal_observation"`` (the final observation) and
    ``"TimeLimit.truncated"`` (``truncated and not terminated``, set on every
    step), and the info of the new episode's reset goes to
    ``reset_infos[i]``.  :meth:`seed` seeds sub-env ``i`` with ``seed + i`` at
    the next :meth:`reset`, so sub-env ``i`` reproduces the single env seeded
    ``seed + i``.  Wrap in ``VecMonitor`` for episode statistics and in
    ``VecNormalize`` for normalisation (both supported).

    Attribute access follows SB3's ``VecEnv`` contract: ``indices`` selects
    the sub-envs acted on, and no other sub-env is touched.

    * :meth:`get_attr`: ``np_random``, ``sigma`` and ``network`` are per
      sub-env; an attribute set with :meth:`set_attr` on some sub-envs is
      theirs alone; anything else is the shared vector env's attribute,
      reported once per index.
    * :meth:`set_attr`: ``np_random`` (a ``numpy.random.Generator``) is set
      per sub-env; a new attribute is stored per sub-env (as ``DummyVecEnv``
      sets it on each env object); an attribute of the shared vector env
      (one engine drives every sub-env, e.g. ``scenario``) can only be set for
      all indices, and a subset is a ``ValueError`` rather than a silent
      change of every sub-env.
    * :meth:`env_method`: ``reset`` resets only the selected sub-envs
      (``seed=s`` seeds each with ``s``, as ``DummyVecEnv`` passes it to
      every selected env) and returns ``(obs, info)`` per index; ``render``
      returns the selected sub-envs' frames; ``get_wrapper_attr`` is
      :meth:`get_attr`.  Any other method acts on the shared vector env, so
      it is called once when every index is selected (a per-sub-env sequence
      result of length ``num_envs`` is split by index, anything else
      repeated) and refused for a subset.

    Parameters
    ----------
    scenario : str, Scenario, mapping or path
        As for ``GainTuning-v0``.
    num_envs : int, default 8
        Number of sub-envs (ignored when ``vector_env`` is given).
    vector_env : GainTuningVectorEnv, optional
        An existing native vector env in ``SAME_STEP`` autoreset mode.
    render_mode : {None, "rgb_array"}
        Rendering (``render()`` tiles the sub-envs' frames).
    **overrides
        :class:`~consensus_env.scenario.spec.Scenario` fields.
    """

    def __init__(
        self,
        scenario: Any = "ring10",
        num_envs: int = 8,
        *,
        vector_env: GainTuningVectorEnv | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if vector_env is None:
            vector_env = GainTuningVectorEnv(
                num_envs,
                scenario,
                render_mode=render_mode,
                autoreset_mode=AutoresetMode.SAME_STEP,
                **overrides,
            )
        elif not isinstance(vector_env, GainTuningVectorEnv):
            raise TypeError(
                f"vector_env must be a GainTuningVectorEnv, found {type(vector_env).__name__}"
            )
        elif vector_env.autoreset_mode is not AutoresetMode.SAME_STEP:
            raise ValueError(
                "vector_env must use autoreset_mode=SAME_STEP (SB3's convention), found "
                f"{vector_env.autoreset_mode}"
            )
        self.venv = vector_env
        self._actions: np.ndarray | None = None
        self._own_attrs: list[dict[str, Any]] = [{} for _ in range(vector_env.num_envs)]
        self.reward_clip_count = 0
        super().__init__(
            vector_env.num_envs,
            vector_env.single_observation_space,
            vector_env.single_action_space,
        )

    # ------------------------------------------------------------ core API
    def reset(self) -> VecEnvObs:
        seeds = self._seeds
        seed = None if all(s is None for s in seeds) else list(seeds)
        options = self._options
        if any(options):
            if any(o != options[0] for o in options):
                raise ValueError("ConsensusVecEnv needs the same reset options for every sub-env")
            opts: dict[str, Any] | None = dict(options[0])
        else:
            opts = None
        obs, info = self.venv.reset(seed=seed, options=opts)
        self.reset_infos = self._split(info)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        infos = self._split(info)
        if dones.any():
            final = self._split(info["final_info"])
            final_obs = info["final_obs"]
            for i in np.flatnonzero(dones).tolist():
                self.reset_infos[i] = infos[i]
                infos[i] = final[i]
                infos[i]["terminal_observation"] = final_obs[i]
        rewards32, clipped = float32_rewards(rewards)
        self.reward_clip_count += int(clipped.sum())
        for i in range(self.num_envs):
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["reward_clipped"] = bool(clipped[i])
            infos[i]["reward_clip_count"] = self.reward_clip_count
        return obs, rewards32, dones, infos

    def _split(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        """Gymnasium vector info -> SB3 list of per-env dicts (single-env format)."""
        return [self.venv.sub_env_info(info, i) for i in range(self.num_envs)]

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else list(frames)

    # ------------------------------------------------------ attribute access
    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int | np.integer):
            idx = [int(indices)]
        else:
            idx = [int(i) for i in indices]
        bad = [i for i in idx if not 0 <= i < self.num_envs]
        if bad:
            raise IndexError(f"indices must be in [0, {self.num_envs}), found {bad}")
        return idx

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        idx = self._indices(indices)
        venv = self.venv
        if attr_name == "np_random":
            return [venv.np_randoms[i] for i in idx]
        if attr_name == "sigma":
            return [float(venv.engine.sigma[i]) for i in idx]
        if attr_name == "network":
            return [venv.engine.network_of(i) for i in idx]
        out = []
        for i in idx:
            own = self._own_attrs[i]
            if attr_name in own:
                out.append(own[attr_name])
            else:
                # AttributeError propagates (has_attr relies on it).
                out.append(getattr(venv, attr_name))
        return out

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        idx = self._indices(indices)
        if attr_name == "np_random":
            if not isinstance(value, np.random.Generator):
                raise TypeError(
                    f"np_random must be a numpy.random.Generator, found {type(value).__name__}"
                )
            for i in idx:
                self.venv.np_randoms[i] = value
            return
        if attr_name in _PER_ENV_ATTRS:
            raise ValueError(f"{attr_name!r} is per sub-env and read-only here")
        if hasattr(self.venv, attr_name):
            if sorted(set(idx)) != list(range(self.num_envs)):
                raise ValueError(
                    f"{attr_name!r} is an attribute of the one engine all sub-envs share: "
                    f"set it for all indices (None), found indices {idx}"
                )
            setattr(self.venv, attr_name, value)
            return
        for i in idx:
            self._own_attrs[i][attr_name] = value

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        idx = self._indices(indices)
        if method_name == "reset":
            return self._reset_some(idx, *method_args, **method_kwargs)
        if method_name == "render":
            frames = self.venv.render(*method_args, **method_kwargs)
            return [None if frames is None else frames[i] for i in idx]
        if method_name == "get_wrapper_attr":
            return self.get_attr(*method_args, indices=idx, **method_kwargs)
        if sorted(set(idx)) != list(range(self.num_envs)):
            raise ValueError(
                f"{method_name!r} is a method of the one engine all sub-envs share: call it "
                f"for all indices (None), found indices {idx}; per sub-env are 'reset', "
                "'render' and 'get_wrapper_attr'"
            )
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        if isinstance(result, list | tuple) and len(result) == self.num_envs:
            return [result[i] for i in idx]
        return [result for _ in idx]

    def _reset_some(
        self, idx: list[int], *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> list[tuple[np.ndarray, dict[str, Any]]]:
        """Reset sub-envs ``idx`` only (``env_method("reset", indices=...)``)."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
            raise TypeError(f"seed must be None or an int, found {seed!r}")
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[idx] = True
        seeds: list[int | None] = [None] * self.num_envs
        for i in idx:
            seeds[i] = None if seed is None else int(seed)
        obs, info = self.venv.reset(seed=seeds, options={**(options or {}), "reset_mask": mask})
        infos = self._split(info)
        for i in idx:
            self.reset_infos[i] = infos[i]
        return [(obs[i], infos[i]) for i in idx]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        # The sub-envs are episodes of one engine, never wrapped gymnasium envs.
        return [False for _ in self._indices(indices)]
