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

The estimator and its derivation are in :mod:`agents.estimator`; the exact
objective of :class:`AdaptiveExact` is :class:`~agents.exact_return.ExactAgentReturn`.
"""

from __future__ import annotations

import numpy as np

from agents.base import GainPolicy, StepContext
from agents.estimator import (
    _TINY,
    EstimatorMoments,
    NoiseEstimator,
    _integer,
    estimable_network,
    estimator_moments,
)
from agents.exact_return import ExactAgentReturn
from consensus_env.scenario.spec import Scenario

__all__ = [
    "AdaptiveExact",
    "AdaptiveKStar",
    "EstimateFeedback",
    "EstimatorMoments",
    "ExactAgentReturn",
    "NoiseEstimator",
    "check_scope",
    "estimator_moments",
]


def check_scope(scope: str, multi_agent: bool) -> None:
    """``scope`` is ``"central"`` or ``"local"``, and ``"local"`` only with per-agent gains."""
    if scope not in ("central", "local"):
        raise ValueError(f"scope must be 'central' or 'local', found {scope!r}")
    if scope == "local" and not multi_agent:
        raise ValueError("scope='local' gives per-agent gains: it needs multi_agent=True")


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
        self.network = estimable_network(scenario)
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
        check_scope(scope, multi_agent)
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
