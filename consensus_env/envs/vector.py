"""Native vector twin of ``GainTuning-v0``: all sub-envs in one integrator call."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from consensus_env.envs.auto_backend import resolve_backend
from consensus_env.envs.episode_batch import EpisodeBatch
from consensus_env.envs.gain_tuning import (
    action_dim,
    batch_info,
    build_spaces,
    check_actions,
    engine_gains,
    info_row,
    make_scenario,
    observe,
    zero_gains,
)
from consensus_env.envs.reset_options import check_reset_options, warned_keys

__all__ = ["GainTuningVectorEnv"]


class GainTuningVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~consensus_env.envs.gain_tuning.GainTuningEnv`.

    Registered as the ``vector_entry_point`` of ``consensus_env/GainTuning-v0``::

        envs = gym.make_vec("consensus_env/GainTuning-v0", num_envs=256, scenario="ring10")

    Spaces, actions, observations, rewards, episode ends and info are those of
    the single env (its docstring is the specification), batched along the
    first axis.  Every :meth:`step` advances all sub-envs in one
    :class:`~consensus_env.envs.episode_batch.EpisodeBatch` step, i.e. one
    :class:`~consensus_env.sim.dynamics.ConsensusSDE` call (no per-env Python
    loop; a per-episode redrawn graph is the exception, see ``EpisodeBatch``).

    Seeding
        ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i``; a list seeds each
        sub-env; ``None`` keeps each sub-env's generator (fresh entropy the
        first time).  Each sub-env owns its generator, so sub-env ``i`` with
        seed ``s`` reproduces the single env reset with seed ``s`` bit for bit,
        across autoresets too (an autoreset, like the single env's
        ``reset()``, continues the generator).
    Autoreset
        ``autoreset_mode`` is :attr:`AutoresetMode.NEXT_STEP` (default,
        declared in ``metadata["autoreset_mode"]``): the step after an episode
        ends resets that sub-env, ignores its action and returns its first
        observation with reward 0 and ``terminated = truncated = False``.
        :attr:`AutoresetMode.SAME_STEP`: the ending step resets at once and
        returns the first observation of the next episode, with the final
        observation and info in ``info["final_obs"]`` / ``info["final_info"]``
        (masked by ``info["_final_obs"]``).  :attr:`AutoresetMode.DISABLED`:
        no autoreset; reset ended sub-envs with ``reset(options={"reset_mask":
        mask})``.
    Partial reset
        ``reset(seed=..., options={"reset_mask": mask})`` (bool array of
        shape ``(num_envs,)``) resets only the masked sub-envs, as
        :class:`gymnasium.vector.SyncVectorEnv` does.
    Info
        The single env's keys as arrays of length ``num_envs``, each with its
        ``"_key"`` mask (Gymnasium's vector info convention).
    Rendering
        ``render_mode="rgb_array"`` records every sub-env's trajectory and
        :meth:`render` returns a tuple of frames, one per sub-env.

    Parameters
    ----------
    num_envs : int
        Number of sub-envs.
    scenario : str, Scenario, mapping or path
        As for the single env.
    render_mode : {None, "rgb_array"}
        Rendering.
    autoreset_mode : AutoresetMode or str
        ``"NextStep"`` (default), ``"SameStep"`` or ``"Disabled"``.
    backend, device :
        Array back end of the integrator (``"numpy"``, ``"numba"`` or
        ``"torch"``) and its device; see :class:`~consensus_env.sim.dynamics.ConsensusSDE`.
        ``None`` (the default): the back end ``GainTuning-v0`` takes for the
        scenario (:mod:`consensus_env.envs.auto_backend`), so that sub-env ``i``
        reproduces the single env bit for bit; the attribute ``backend`` says which.
    **overrides
        :class:`~consensus_env.scenario.spec.Scenario` fields.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  (gymnasium's convention)
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        scenario: Any = "ring10",
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        *,
        backend: str | None = None,
        device: Any = None,
        **overrides: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer):
            raise ValueError(f"num_envs must be a positive integer, found {num_envs!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, found {num_envs!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, "
                f"found {autoreset_mode!r}"
            ) from None
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"found {render_mode!r}"
            )
        self.scenario = sc = make_scenario(scenario, **overrides)
        self.num_envs = b = int(num_envs)
        self.render_mode = render_mode
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self._dim = action_dim(sc)
        # No back end named: the single env's choice for this scenario, so that
        # sub-env i reproduces GainTuning-v0 bit for bit.
        backend = resolve_backend(sc, backend)[0]
        self.backend: str = backend
        self._engine = EpisodeBatch(sc, b, backend=backend, device=device)
        self.single_observation_space, self.single_action_space = build_spaces(
            sc, self._engine.network.num_channels
        )
        self.observation_space = batch_space(self.single_observation_space, b)
        self.action_space = batch_space(self.single_action_space, b)
        self.np_randoms: list[np.random.Generator | None] = [None] * b
        self._last_action = np.zeros((b, self._dim))
        self._gains = zero_gains(sc, b)
        self._autoreset = np.zeros(b, dtype=bool)
        self._dummy_rng = np.random.default_rng(0)
        self._history: list[tuple[list[float], list[np.ndarray], list[np.ndarray]]] | None = None

    @property
    def engine(self) -> EpisodeBatch:
        """The underlying :class:`EpisodeBatch` (true states: evaluation only)."""
        return self._engine

    # ---------------------------------------------------------------- reset
    def _seeds(self, seed: int | list[int | None] | None) -> list[int | None]:
        b = self.num_envs
        if seed is None:
            return [None] * b
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(b)]
        if isinstance(seed, list | tuple):
            if len(seed) != b:
                raise ValueError(
                    f"a list of seeds must have length num_envs = {b}, found {len(seed)}"
                )
            return list(seed)
        raise TypeError(f"seed must be None, an int or a list of ints, found {seed!r}")

    def _reset_envs(self, envs: np.ndarray, seeds: list[int | None]) -> None:
        """Reset sub-envs ``envs``; a ``None`` seed continues the sub-env's generator."""
        rngs = []
        for i in envs.tolist():
            s = seeds[i]
            if s is not None or self.np_randoms[i] is None:
                self.np_randoms[i], _ = seeding.np_random(s)
            rngs.append(self.np_randoms[i])
        self._engine.reset(envs, rngs)
        self._last_action[envs] = 0.0
        self._gains[envs] = 0.0
        self._autoreset[envs] = False
        if self._history is not None:
            for i in envs.tolist():
                self._history[i] = ([0.0], [self._engine.state[i].copy()], [])

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        seeds = self._seeds(seed)
        options = check_reset_options(
            "GainTuning-v0 vector env", options, ("reset_mask",), warned_keys(self)
        )
        mask = options.pop("reset_mask", None)
        if mask is None:
            envs = np.arange(self.num_envs)
        else:
            if not isinstance(mask, np.ndarray):
                raise TypeError(f"options['reset_mask'] must be a numpy array, found {type(mask)}")
            if mask.shape != (self.num_envs,):
                raise ValueError(
                    f"options['reset_mask'] must have shape ({self.num_envs},), found {mask.shape}"
                )
            if mask.dtype != np.bool_:
                raise TypeError(f"options['reset_mask'] must have dtype bool, found {mask.dtype}")
            if not mask.any():
                raise ValueError("options['reset_mask'] must contain at least one True value")
            envs = np.flatnonzero(mask)
        if self.render_mode is not None and self._history is None:
            self._history = [([], [], []) for _ in range(self.num_envs)]
        self._reset_envs(envs, seeds)
        info = batch_info(self._engine, self._gains)
        return observe(self._engine, self._last_action), self._masked(info, mask)

    def _masked(self, info: dict[str, Any], mask: np.ndarray | None) -> dict[str, Any]:
        """Gymnasium vector info: every key with its ``_key`` mask."""
        m = np.ones(self.num_envs, dtype=bool) if mask is None else mask.copy()
        out: dict[str, Any] = {}
        for key, val in info.items():
            out[key] = val
            out[f"_{key}"] = m
        return out

    # ----------------------------------------------------------------- step
    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        sc, eng, b = self.scenario, self._engine, self.num_envs
        if None in self.np_randoms:  # one C-level scan; the list only to report it
            never = [i for i, r in enumerate(self.np_randoms) if r is None]
            raise gym.error.ResetNeeded(f"call reset() before step(); sub-envs {never} never were")
        a = check_actions(actions, b, self._dim, "actions")
        pending = np.flatnonzero(self._autoreset)
        if self.autoreset_mode is AutoresetMode.DISABLED and pending.size:
            raise RuntimeError(
                f"sub-envs {pending.tolist()} have ended; with autoreset_mode=DISABLED reset "
                "them with reset(options={'reset_mask': mask}) before stepping"
            )
        kwargs, gains = engine_gains(sc, a)
        if pending.size:
            # NEXT_STEP: these sub-envs reset instead of stepping.  They ride along in the
            # batched step with zero gain and a throwaway generator (so their own stream is
            # untouched), then reset overwrites every per-episode quantity.
            real = [eng.rngs[i] for i in pending.tolist()]
            for i in pending.tolist():
                eng.rngs[i] = self._dummy_rng
            gains = gains.copy()
            for key in kwargs:
                kwargs[key] = kwargs[key].copy()
                kwargs[key][pending] = 0.0
            gains[pending] = 0.0
        out = eng.step(**kwargs)
        rewards = out.reward.astype(np.float64)
        terminated = out.terminated.copy()
        truncated = out.truncated.copy()
        self._last_action = a.copy()
        self._gains = np.array(gains, dtype=np.float64)
        if self._history is not None:
            t = eng.steps * sc.control_interval
            for i in range(b):
                times, states, gain_hist = self._history[i]
                times.append(float(t[i]))
                states.append(eng.state[i].copy())
                gain_hist.append(np.asarray(self._gains[i]).reshape(-1))
        info: dict[str, Any] = {}
        if pending.size:
            for i, rng in zip(pending.tolist(), real, strict=True):
                eng.rngs[i] = rng
            self._reset_envs(pending, [None] * b)
            rewards[pending] = 0.0
            terminated[pending] = False
            truncated[pending] = False
        done = terminated | truncated
        if self.autoreset_mode is AutoresetMode.SAME_STEP and done.any():
            ended = np.flatnonzero(done)
            final_obs = observe(eng, self._last_action)
            final = batch_info(eng, self._gains)
            self._reset_envs(ended, [None] * b)
            info["final_obs"] = final_obs
            info["_final_obs"] = done.copy()
            info["final_info"] = self._masked(final, done)
            info["_final_info"] = done.copy()
        elif self.autoreset_mode is not AutoresetMode.SAME_STEP:
            self._autoreset = done
        info.update(self._masked(batch_info(eng, self._gains), None))
        obs = observe(eng, self._last_action)
        return obs, rewards, terminated, truncated, info

    # -------------------------------------------------------------- helpers
    def sub_env_info(self, info: dict[str, Any], i: int) -> dict[str, Any]:
        """Sub-env ``i``'s entry of a vector ``info`` (the single env's info format)."""
        return info_row({k: v for k, v in info.items() if k in _INFO_KEYS}, i)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One RGB frame per sub-env (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                'Pass render_mode="rgb_array".'
            )
            return None
        if self._history is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        from consensus_env.envs.render import history_frame

        name = self.scenario.name
        return tuple(
            history_frame(self._engine.network_of(i), h, f"{name} [{i}]: t = {h[0][-1]:.2f}")
            for i, h in enumerate(self._history)
        )


_INFO_KEYS = ("gain", "delta_sq", "drift_sq", "sigma", "diverged", "time")
