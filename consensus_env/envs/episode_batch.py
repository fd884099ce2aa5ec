"""Batched episode engine shared by every environment.

:class:`EpisodeBatch` holds ``num_envs`` independent episodes of one
:class:`~consensus_env.scenario.spec.Scenario`: their states, their own
:class:`numpy.random.Generator` (one per episode, so episode ``b`` with seed
``s`` is the same whatever batch it runs in), their noise level and their
bookkeeping.  Every step advances all episodes in **one** integrator call
(:class:`~consensus_env.sim.dynamics.ConsensusSDE`); the Gymnasium env is this
engine with one episode, its vector twin the same engine with many, and the
PettingZoo env reads per-agent slices of it.  The team reward
(:mod:`consensus_env.envs.rewards`) and the compact features are computed
here.

Per episode, the RNG is used in a fixed order: at reset ``sigma`` (if
randomised), the graph (if redrawn), the initial state, then the normals of
the sensing interval; at each step the normals of the interval -- always the
same count, whatever the action (common random numbers).  The stream contract
is stated in :mod:`consensus_env.envs.episode_streams`.

Sensing interval
----------------
At reset the agents sense for one control interval with zero gain (the state
does not move) so that the first observation is a real measurement, and the
measured disagreement of that interval is the reference ``q_0`` of the
features.  No dynamics time elapses.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus_env.constants import FEATURE_LOG_CLIP, TINY
from consensus_env.envs.episode_streams import episode_normals
from consensus_env.envs.open_problem_intervals import OpenProblemIntervals
from consensus_env.envs.rewards import divergence_penalty, step_reward
from consensus_env.model.network import Network
from consensus_env.scenario.open_problem_fields import has_open_problem_fields
from consensus_env.scenario.spec import Scenario
from consensus_env.sim.dynamics import ConsensusSDE, IntervalResult

__all__ = ["EpisodeBatch", "StepOutcome"]


@dataclass(frozen=True)
class StepOutcome:
    """What one batched step produced (all arrays have leading dim ``num_envs``).

    Attributes
    ----------
    measurements : ndarray, shape (B, E, n)
        Interval-averaged measurements ``(1/D) int (y_ji - x_i) dt``.
    reward : ndarray, shape (B,)
        Team reward of the step (see :meth:`EpisodeBatch.reward`).
    delta_sq : ndarray, shape (B,)
        True ``||delta||^2`` at the end of the step.
    drift_sq : ndarray, shape (B,)
        True ``||avg x - avg x(0)||^2`` at the end of the step.
    terminated : ndarray of bool, shape (B,)
        Diverged this step.
    truncated : ndarray of bool, shape (B,)
        Reached the time limit this step (and did not diverge).
    """

    measurements: np.ndarray
    reward: np.ndarray
    delta_sq: np.ndarray
    drift_sq: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


class EpisodeBatch:
    """``num_envs`` episodes of a scenario advanced by one integrator call.

    Parameters
    ----------
    scenario : Scenario
        The task.
    num_envs : int
        Number of parallel episodes.
    dtype : numpy dtype
        Integrator precision.
    backend, device :
        Array back end of the integrator and its device (see
        :class:`~consensus_env.sim.dynamics.ConsensusSDE`).  Episode bookkeeping
        stays in numpy and the normals come from the episodes' numpy
        generators on either back end (the same streams).

    Notes
    -----
    With ``scenario.resample_graph`` every episode has its own graph and the
    step loops over episodes (one integrator call each); every other scenario
    advances all episodes together.
    """

    def __init__(
        self,
        scenario: Scenario,
        num_envs: int = 1,
        dtype: type = np.float64,
        *,
        backend: str = "numpy",
        device: Any = None,
    ) -> None:
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a Scenario, found {type(scenario).__name__}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, found {num_envs!r}")
        self.scenario = sc = scenario
        self.num_envs = b = num_envs
        self.dtype = np.dtype(dtype)
        self.backend, self.device = backend, device
        self.num_agents = n_agents = sc.num_agents
        self.state_dim = n = sc.state_dim
        self.max_steps = sc.max_steps
        template = sc.build_network(np.random.default_rng(0))
        self.network: Network = template
        self._sde = self._make_sde(template)
        self._per_env_sde: list[ConsensusSDE] | None = (
            [self._sde] * b if sc.resample_graph else None
        )
        # Link failures, a leader, delay, discrete-time channel factors (off by default).
        self._open = OpenProblemIntervals(sc, template, b) if has_open_problem_fields(sc) else None
        if (
            self._open is not None
            and self._open.p_up is not None
            and not self._sde.ops.supports_channel_weight
        ):
            raise ValueError(
                f"scenario {sc.name!r} has link_failure, which backend={backend!r} does not apply "
                "(no channel weights); use backend='numpy' or 'torch'"
            )
        e = template.num_channels
        self.rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(b)]
        self.state = np.zeros((b, n_agents, n))
        self.avg0 = np.zeros((b, n))
        self.delta0_sq = np.ones(b)
        self.q0 = np.ones(b)  # measured disagreement of the sensing interval
        self.q_last = np.ones(b)
        self.log_ratio = np.zeros(b)
        self.log_change = np.zeros(b)
        self.log_nsr = np.zeros(b)
        self.sigma = np.full(b, float(sc.sigma))
        self.noise_scale = np.ones(b)
        self.steps = np.zeros(b, dtype=np.int64)
        self.measurements = np.zeros((b, e, n))
        self.delta_sq = np.ones(b)
        self.drift_sq = np.zeros(b)
        self.diverged = np.zeros(b, dtype=bool)

    # ------------------------------------------------------------- plumbing
    def _make_sde(self, network: Network) -> ConsensusSDE:
        noise = self.scenario.build_noise(network)
        return ConsensusSDE(
            network,
            noise,
            self.scenario.state_dim,
            dtype=self.dtype,
            backend=self.backend,
            device=self.device,
        )

    def network_of(self, env: int) -> Network:
        """The graph of episode ``env``."""
        return self._per_env_sde[env].network if self._per_env_sde else self.network

    def sde_of(self, env: int) -> ConsensusSDE:
        """The integrator of episode ``env``."""
        return self._per_env_sde[env] if self._per_env_sde else self._sde

    # ---------------------------------------------------------------- reset
    def reset(self, envs: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Start new episodes ``envs`` with the given generators (one each)."""
        envs = np.asarray(envs, dtype=np.int64).reshape(-1)
        if len(rngs) != envs.size:
            raise ValueError(f"need one generator per reset env, got {len(rngs)} for {envs.size}")
        sc = self.scenario
        for b, rng in zip(envs.tolist(), rngs, strict=True):
            self.rngs[b] = rng
            sig = sc.sample_sigma(rng)
            self.sigma[b] = sc.sigma if sig is None else sig
            self.noise_scale[b] = 1.0 if sig is None or sc.sigma == 0 else sig / sc.sigma
            if self._per_env_sde is not None:
                self._per_env_sde[b] = self._make_sde(sc.build_network(rng))
            self.state[b] = sc.sample_initial_state(rng)
        x = self.state[envs]
        self.avg0[envs] = x.mean(axis=1)
        d0 = ((x - x.mean(axis=1, keepdims=True)) ** 2).sum(axis=(1, 2))
        self.delta0_sq[envs] = np.maximum(d0, TINY)
        self.delta_sq[envs] = d0
        self.drift_sq[envs] = 0.0
        self.steps[envs] = 0
        self.diverged[envs] = False
        if self._open is not None:
            self._open.reset(envs, x)
        # Sensing interval: zero gain, the state does not move.
        res = self._advance(envs, gain=np.zeros(envs.size), gain_matrix=None, drive=None)
        if self._open is not None:
            self._open.reset(envs, x)  # the sensing interval is not part of the history
        self.measurements[envs] = res.measurements
        q = self._measured_q(res.measurements)
        self.q0[envs] = np.maximum(q, TINY)
        self.q_last[envs] = self.q0[envs]
        self.log_ratio[envs] = 0.0
        self.log_change[envs] = 0.0
        self.log_nsr[envs] = self._log_nsr(envs, res.measurements)

    # ----------------------------------------------------------------- step
    def _advance(
        self,
        envs: np.ndarray,
        *,
        gain: np.ndarray | None,
        gain_matrix: np.ndarray | None,
        drive: np.ndarray | None,
    ) -> IntervalResult:
        sc = self.scenario
        x = self.state[envs]
        # Per episode, spelt (B, 1) / (B, 1, n, n): never read per agent when B == N.
        if gain is not None and np.ndim(gain) == 1:
            gain = np.asarray(gain)[:, None]
        if gain_matrix is not None and np.ndim(gain_matrix) == 3:
            gain_matrix = np.asarray(gain_matrix)[:, None]
        if self._per_env_sde is None:
            sde = self._sde
            if self._open is not None:
                return self._open.advance(
                    sde,
                    x,
                    envs,
                    [self.rngs[b] for b in envs.tolist()],
                    gain=gain,
                    gain_matrix=gain_matrix,
                    noise_scale=self.noise_scale[envs],
                    drive=drive,
                )
            rngs = [self.rngs[b] for b in envs.tolist()]
            if all(type(r) is np.random.Generator for r in rngs):
                normals = episode_normals(rngs, sc.substeps, sde.num_brownian, sde.dtype)
            else:
                normals = sde.draw_normals(rngs, envs.size, sc.substeps)
            return sde.integrate(
                x,
                sc.control_interval,
                normals,
                gain=gain,
                gain_matrix=gain_matrix,
                noise_scale=self.noise_scale[envs],
                drive=drive,
                measure=True,
            )
        parts = []
        for pos, b in enumerate(envs.tolist()):
            sde = self._per_env_sde[b]
            sl = slice(pos, pos + 1)
            parts.append(
                sde.step(
                    x[sl],
                    sc.control_interval,
                    sc.substeps,
                    self.rngs[b],
                    gain=None if gain is None else np.asarray(gain)[sl],
                    gain_matrix=None if gain_matrix is None else gain_matrix[sl],
                    noise_scale=self.noise_scale[[b]],
                    drive=None if drive is None else drive[sl],
                    measure=True,
                )
            )
        return IntervalResult(
            state=np.concatenate([p.state for p in parts]),
            measurements=np.concatenate([p.measurements for p in parts]),
            diverged=np.concatenate([p.diverged for p in parts]),
        )

    def step(
        self,
        *,
        gain: np.ndarray | None = None,
        gain_matrix: np.ndarray | None = None,
        drive: np.ndarray | None = None,
        effort: np.ndarray | None = None,
    ) -> StepOutcome:
        """Advance every episode one control interval.

        Parameters
        ----------
        gain : ndarray, shape (B,) or (B, N), optional
            Scalar gain per episode or per agent.
        gain_matrix : ndarray, shape (B, n, n), optional
            Gain matrix per episode.
        drive : ndarray, shape (B, N, n), optional
            Direct control inputs (with ``gain`` zero).
        effort : ndarray, shape (B,), optional
            Squared control effort per episode for ``effort_weight``
            (default: mean squared gain).
        """
        sc = self.scenario
        envs = np.arange(self.num_envs)
        if gain is None and gain_matrix is None:
            gain = np.zeros(self.num_envs)
        res = self._advance(envs, gain=gain, gain_matrix=gain_matrix, drive=drive)
        prev_delta_sq = self.delta_sq.copy()
        x = res.state
        avg = x.mean(axis=1)
        delta_sq = ((x - avg[:, None, :]) ** 2).sum(axis=(1, 2))
        drift_sq = ((avg - self.avg0) ** 2).sum(axis=1)
        blown = res.diverged | ~(delta_sq <= sc.divergence_threshold**2 * self.delta0_sq)
        self.state = x
        self.delta_sq = delta_sq
        self.drift_sq = drift_sq
        self.diverged = blown
        self.steps += 1
        meas = res.measurements
        self.measurements = meas
        q = np.maximum(self._measured_q(meas), TINY)
        new_ratio = np.clip(np.log(q / self.q0), -FEATURE_LOG_CLIP, FEATURE_LOG_CLIP)
        self.log_change = np.clip(new_ratio - self.log_ratio, -FEATURE_LOG_CLIP, FEATURE_LOG_CLIP)
        self.log_ratio = new_ratio
        self.q_last = q
        self.log_nsr = self._log_nsr(envs, meas)
        if effort is None:
            if gain_matrix is not None:
                effort = (np.asarray(gain_matrix) ** 2).sum(axis=(-2, -1))
            else:
                g = np.asarray(gain, dtype=np.float64).reshape(self.num_envs, -1)
                effort = (g**2).mean(axis=1)
        reward = self.reward(prev_delta_sq, delta_sq, drift_sq, effort)
        if blown.any():
            # Divergence is the worst outcome: the documented terminal penalty.
            penalty = divergence_penalty(
                sc,
                self.steps,
                value=delta_sq,
                reference=self.delta0_sq,
                previous=prev_delta_sq,
                blown_up=res.diverged,
                effort=effort,
                drift_sq=drift_sq,
            )
            reward = np.where(blown, penalty, reward)
        truncated = (self.steps >= self.max_steps) & ~blown
        return StepOutcome(
            measurements=meas,
            reward=reward,
            delta_sq=delta_sq,
            drift_sq=drift_sq,
            terminated=blown,
            truncated=truncated,
        )

    # ------------------------------------------------------ reward/features
    def reward(
        self,
        prev_delta_sq: np.ndarray,
        delta_sq: np.ndarray,
        drift_sq: np.ndarray,
        effort: np.ndarray,
    ) -> np.ndarray:
        """Team reward of a step, shape (B,).

        :func:`~consensus_env.envs.rewards.step_reward` of the true
        disagreement: ``ms``: ``-||delta||^2 / ||delta(0)||^2``; ``log``:
        ``-(1/2) log(||delta||^2 / ||delta_prev||^2)``, the decay of
        ``log ||delta||`` over the interval.  Minus
        ``drift_weight * ||avg - avg(0)||^2 / ||delta(0)||^2`` and
        ``effort_weight * effort``; clipped to ``[-reward_clip, reward_clip]``
        when set.  Always finite.
        """
        return step_reward(
            self.scenario,
            delta_sq,
            reference=self.delta0_sq,
            previous=prev_delta_sq,
            effort=effort,
            drift_sq=drift_sq,
        )

    @staticmethod
    def _measured_q(meas: np.ndarray) -> np.ndarray:
        """Measured disagreement: mean over channels of ``||m_e||^2``."""
        return (meas**2).sum(axis=-1).mean(axis=-1)

    def _log_nsr(self, envs: np.ndarray, meas: np.ndarray) -> np.ndarray:
        """Measured noise-to-signal ratio, shape (len(envs),).

        ``log(sum ||m_ji + m_ij||^2 / sum ||m_ji - m_ij||^2)``: for linear odd
        intensities ``r_ji = -r_ij``, so ``m_ji + m_ij`` is pure noise while
        ``m_ji - m_ij`` carries the relative state; the ratio estimates the
        noise level from measurements alone.  Under symmetric coupling the two
        noises cancel and it sits at ``-FEATURE_LOG_CLIP``.
        """

        def nsr(m: np.ndarray, rev: np.ndarray) -> np.ndarray:
            num = ((m + m[:, rev]) ** 2).sum(axis=(1, 2))
            den = ((m - m[:, rev]) ** 2).sum(axis=(1, 2))
            return np.log(np.maximum(num, TINY) / np.maximum(den, TINY))

        if self._per_env_sde is None:
            val = nsr(meas, self.network.reverse_channels())
        else:
            val = np.array(
                [
                    nsr(meas[p : p + 1], self.network_of(b).reverse_channels())[0]
                    for p, b in enumerate(envs.tolist())
                ]
            )
        return np.clip(val, -FEATURE_LOG_CLIP, FEATURE_LOG_CLIP)

    def features(self, last_action: np.ndarray) -> np.ndarray:
        """Compact observation per episode, shape (B, 4 + action_dim), float32.

        ``[log(q/q_0), last change of it, elapsed fraction, log noise-to-signal,
        *last action]`` where ``q`` is the measured disagreement (mean squared
        interval-averaged relative measurement) -- measurements only, never
        the true state.
        """
        frac = self.steps / self.max_steps
        base = np.stack([self.log_ratio, self.log_change, frac, self.log_nsr], axis=1)
        act = np.asarray(last_action, dtype=np.float64).reshape(self.num_envs, -1)
        return np.concatenate([base, act], axis=1).astype(np.float32)
