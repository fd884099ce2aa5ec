"""Fused reset and step of one episode (``GainTuning-v0`` on ``backend="numba"``).

A step of :class:`~consensus_env.envs.episode_batch.EpisodeBatch` makes some forty
numpy calls on arrays of one to twenty numbers (the normals, the integrator
call, the disagreement, the features, the reward, clipping, the info).  For
one episode each call costs more than its arithmetic, so a single
``gym.make`` env paid about thirty times CartPole's step.  This module does
the same step with one draw of the normals, one compiled call
(:func:`~consensus_env.sim.backends.numba_kernel.episode_kernel`: the interval and every
sum the bookkeeping needs) and one ``np.log``; the rest is arithmetic on
Python floats.

It is the same computation, bit for bit: the compiled sums follow numpy's
summation order, the elementwise arithmetic is IEEE double in both (Python
floats and numpy's float64 loops round alike), and the logarithms and the
divergence penalty still go through numpy (its SIMD ``log`` can differ from
the C library's by an ulp).  The generator draws the same normals in the same
order, so common random numbers hold as on the general path (the number of
draws never depends on the action).  ``tests/envs/test_single_step.py``
checks observations, rewards, infos and episode ends against the general
path on several scenarios and action sequences.

The path covers what the compiled kernel covers: scalar intensities, the
``scalar`` and ``gain`` action modes, either observation, float64, a fixed
graph and none of the open-problem mechanisms (link failures, delay, leader,
channel factors).  :func:`unsupported` names what rules it out; the env then
takes the general path.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from consensus_env.constants import FEATURE_LOG_CLIP, TINY
from consensus_env.envs import episode_batch
from consensus_env.envs.episode_batch import EpisodeBatch
from consensus_env.envs.rewards import REWARD_BOUND
from consensus_env.sim.backends import numba_kernel

__all__ = ["SingleEpisodeStep", "unsupported"]

_CLIP = float(FEATURE_LOG_CLIP)


def unsupported(engine: EpisodeBatch, *, per_agent: bool = False) -> str | None:
    """Why ``engine`` cannot take the fused path, or ``None`` when it can.

    ``per_agent``: the caller maps per-agent actions to gains itself (the
    PettingZoo env's gain mode), so the scenario's own action mode and
    observation do not matter.
    """
    sc = engine.scenario
    if engine.num_envs != 1:
        return "more than one episode"
    if not engine.sde_of(0).ops.compiled_interval_kernel:
        return f"backend {engine.sde_of(0).backend!r} (the fused step is compiled with numba)"
    if engine.dtype != np.float64:
        return f"dtype {engine.dtype}"
    if sc.resample_graph:
        return "a graph redrawn every episode"
    if engine._open is not None:
        return "open-problem mechanisms (link failures, delay, leader, channel factors)"
    if per_agent:
        return None
    if sc.action_mode not in ("scalar", "gain"):
        return f"action_mode {sc.action_mode!r}"
    if sc.observation not in ("features", "measurements"):
        return f"observation {sc.observation!r}"
    return None


def _clip(v: float, lo: float, hi: float) -> float:
    """``np.clip`` of a float (NaN stays NaN)."""
    return min(max(v, lo), hi)


def _at_least(v: float, floor: float) -> float:
    """``np.maximum(v, floor)`` of a float (NaN stays NaN)."""
    return floor if floor > v else v


def _finite(r: float) -> float:
    """``np.nan_to_num`` with the reward's bounds."""
    if r != r:
        return -REWARD_BOUND
    if r == math.inf:
        return REWARD_BOUND
    if r == -math.inf:
        return -REWARD_BOUND
    return r


class SingleEpisodeStep:
    """Reset and step of a one-episode :class:`EpisodeBatch`, fused.

    Reads and writes the engine's arrays (state, measurements, features,
    ``delta_sq``, ``steps``, ...) exactly as :meth:`EpisodeBatch.reset` and
    :meth:`EpisodeBatch.step` do, so that the engine stays the one source of
    truth and the two paths can be mixed.  Action checking, gain mapping,
    reward and info follow :mod:`consensus_env.envs.gain_tuning` and
    :mod:`consensus_env.envs.rewards`.

    Parameters
    ----------
    engine : EpisodeBatch
        One episode on the numba back end (see :func:`unsupported`).
    per_agent : bool, default False
        Per-agent gains whatever the scenario's action mode: :meth:`step`
        takes the ``(1, N)`` clipped actions (the PettingZoo env's gain mode).
    """

    def __getstate__(self) -> dict[str, Any]:
        """The attributes less the compiled kernel (a numba dispatcher, rebuilt on load).

        A dispatcher pickled into a fresh process (``AsyncVectorEnv``,
        ``SubprocVecEnv``) would compile against module globals that
        :func:`~consensus_env.sim.backends.numba_kernel.load_episode` has not set there yet.
        """
        state = dict(self.__dict__)
        state.pop("_kernel", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore the attributes and load the compiled kernel in this process."""
        self.__dict__.update(state)
        self._kernel = numba_kernel.load_episode()

    def __init__(self, engine: EpisodeBatch, *, per_agent: bool = False) -> None:
        why = unsupported(engine, per_agent=per_agent)
        if why is not None:
            raise ValueError(f"the fused single-episode step does not cover {why}")
        self.engine = eng = engine
        self.scenario = sc = engine.scenario
        sde, net = engine.sde_of(0), engine.network
        noise = sde.noise
        self._kernel = numba_kernel.load_episode()
        self._index = np.ascontiguousarray(
            np.stack(
                [net.senders, net.receivers, noise.brownian_index, net.reverse_channels()]
            ).astype(np.int64)
        )
        self._channel = np.ascontiguousarray(
            np.stack([net.weights, noise.sigma]).astype(np.float64)
        )
        # h, D, blow-up bound, noise scale (set per episode)
        self._par = np.array(
            [float(sc.control_interval) / sc.substeps, sc.control_interval, sde.blowup, 1.0]
        )
        self._normals = np.empty((sc.substeps, 1, sde.num_brownian))
        self._gain = np.empty((1, eng.num_agents))
        self._zero_gain = np.zeros((1, eng.num_agents))
        self._avg = np.empty(eng.state_dim)
        self._out = np.empty(6)
        self._meas_shape = eng.measurements.shape
        self.scalar = sc.action_mode == "scalar" and not per_agent
        self._dim = 1 if self.scalar else eng.num_agents
        self._linear = sc.gain_mapping == "linear"
        self._lo, self._hi = (float(v) for v in sc.gain_range)
        self._features = sc.observation == "features"
        self._theta_sq = sc.divergence_threshold**2
        self._log_reward = sc.reward == "log"
        self._sigma = float(sc.sigma)

    # ------------------------------------------------------------- kernel
    def _interval(self, rng: np.random.Generator, gain: np.ndarray) -> tuple[np.ndarray, list]:
        """One interval from ``engine.state`` (not modified): new state and the stats."""
        eng = self.engine
        eng.rngs[0] = rng
        self._par[3] = eng.noise_scale[0]
        rng.standard_normal(out=self._normals, dtype=np.float64)
        x = eng.state.copy()
        meas = np.empty(self._meas_shape)
        self._kernel(
            x,
            self._normals,
            self._index,
            self._channel,
            gain,
            meas,
            self._avg,
            eng.avg0[0],
            self._par,
            self._out,
        )
        eng.measurements = meas
        return x, self._out.tolist()

    # -------------------------------------------------------------- reset
    def reset(self, rng: np.random.Generator) -> None:
        """:meth:`EpisodeBatch.reset` of episode 0 with generator ``rng``."""
        eng, sc = self.engine, self.scenario
        eng.rngs[0] = rng
        sig = sc.sample_sigma(rng)
        eng.sigma[0] = sc.sigma if sig is None else sig
        scale = 1.0 if sig is None or sc.sigma == 0 else sig / sc.sigma
        eng.noise_scale[0] = scale
        eng.state[0] = sc.sample_initial_state(rng)
        # Sensing interval: zero gain; the state does not move, so the kernel's
        # average and disagreement are those of the initial state.
        _, (d0, _, q, num, den, _) = self._interval(rng, self._zero_gain)
        eng.avg0[0] = self._avg
        eng.delta0_sq[0] = _at_least(d0, TINY)
        eng.delta_sq[0] = d0
        eng.drift_sq[0] = 0.0
        eng.steps[0] = 0
        eng.diverged[0] = False
        q0 = _at_least(q, TINY)
        eng.q0[0] = q0
        eng.q_last[0] = q0
        eng.log_ratio[0] = 0.0
        eng.log_change[0] = 0.0
        (log_nsr,) = np.log(np.array([_at_least(num, TINY) / _at_least(den, TINY)])).tolist()
        eng.log_nsr[0] = _clip(log_nsr, -_CLIP, _CLIP)

    # --------------------------------------------------------------- step
    def step(self, actions: Any, rng: np.random.Generator) -> tuple[Any, float, bool, bool]:
        """:meth:`EpisodeBatch.step` for clipped actions, drawing from ``rng``.

        Parameters
        ----------
        actions : float or ndarray, shape (1, N)
            The clipped action: a float in the ``scalar`` mode, else the
            ``(1, N)`` array of :func:`~consensus_env.envs.gain_tuning.check_actions`.
        rng : Generator
            The episode's generator (the env's ``np_random``).

        Returns
        -------
        gain, reward, terminated, truncated
            ``gain`` is the applied gain (a float, or the ``(1, N)`` array).
        """
        eng, sc = self.engine, self.scenario
        gain, effort = self._gains(actions)
        prev = float(eng.delta_sq[0])
        x, (delta_sq, drift_sq, q, num, den, blown_up) = self._interval(rng, self._gain)
        d0 = float(eng.delta0_sq[0])
        blown = blown_up != 0.0 or not delta_sq <= self._theta_sq * d0
        eng.state = x
        eng.delta_sq[0] = delta_sq
        eng.drift_sq[0] = drift_sq
        eng.diverged[0] = blown
        eng.steps[0] += 1
        steps = int(eng.steps[0])
        q = _at_least(q, TINY)
        logs = [q / float(eng.q0[0]), _at_least(num, TINY) / _at_least(den, TINY)]
        if self._log_reward and not blown:
            logs.append(_at_least(delta_sq, TINY) / _at_least(prev, TINY))
        logs = np.log(np.array(logs)).tolist()
        new_ratio = _clip(logs[0], -_CLIP, _CLIP)
        eng.log_change[0] = _clip(new_ratio - float(eng.log_ratio[0]), -_CLIP, _CLIP)
        eng.log_ratio[0] = new_ratio
        eng.q_last[0] = q
        eng.log_nsr[0] = _clip(logs[1], -_CLIP, _CLIP)
        if effort is None and (sc.effort_weight or blown):
            effort = float(
                (np.asarray(gain, dtype=np.float64).reshape(1, -1) ** 2).mean(axis=1)[0]
            )
        if blown:
            reward = float(
                episode_batch.divergence_penalty(  # the engine's own (one penalty for both paths)
                    sc,
                    eng.steps,
                    value=np.array([delta_sq]),
                    reference=eng.delta0_sq,
                    previous=np.array([prev]),
                    blown_up=np.array([blown_up != 0.0]),
                    effort=np.array([effort]),
                    drift_sq=np.array([drift_sq]),
                )[0]
            )
        else:
            r = -0.5 * logs[2] if self._log_reward else -delta_sq / d0
            if sc.drift_weight:
                r = r - sc.drift_weight * drift_sq / d0
            if sc.effort_weight:
                r = r - sc.effort_weight * effort
            if sc.reward_clip is not None:
                r = _clip(r, -sc.reward_clip, sc.reward_clip)
            reward = float(_finite(r))  # a float even when the clip bound is an int
        truncated = steps >= eng.max_steps and not blown
        return gain, reward, blown, truncated

    def _gains(self, actions: Any) -> tuple[Any, float | None]:
        """The applied gain of clipped ``actions`` (into ``_gain``) and, for a
        common gain, its effort ``k^2`` (``None``: computed where used)."""
        if self.scalar:
            u = (actions + 1.0) / 2.0
            if self._linear:
                k = self._lo + u * (self._hi - self._lo)
            else:
                k = float(self.scenario.gain_from_action(np.array([actions]))[0])
            self._gain.fill(k)
            return k, k * k
        if self._linear:  # Scenario.gain_from_action of clipped actions, its operations
            gain = self._lo + (actions + 1.0) / 2.0 * (self._hi - self._lo)
        else:
            gain = self.scenario.gain_from_action(actions)
        self._gain[...] = gain
        return gain, None

    # -------------------------------------------------------- observation
    def observation(self, actions: Any) -> np.ndarray | None:
        """The features observation of the last step (``None`` for ``measurements``)."""
        if not self._features:
            return None
        eng = self.engine
        base = [
            float(eng.log_ratio[0]),
            float(eng.log_change[0]),
            int(eng.steps[0]) / eng.max_steps,
            float(eng.log_nsr[0]),
        ]
        if self.scalar:
            base.append(actions)
        else:
            base.extend(np.asarray(actions, dtype=np.float64).reshape(-1).tolist())
        return np.array(base, dtype=np.float32)

    def info(self, gain: Any) -> dict[str, Any]:
        """:func:`~consensus_env.envs.gain_tuning.info_row` of the episode, from floats."""
        eng = self.engine
        return {
            "gain": gain if self.scalar else np.array(gain, dtype=np.float64)[0],
            "delta_sq": float(eng.delta_sq[0]),
            "drift_sq": float(eng.drift_sq[0]),
            "sigma": float(eng.sigma[0]),
            "diverged": bool(eng.diverged[0]),
            "time": int(eng.steps[0]) * self.scenario.control_interval,
        }
