"""The policy protocol shared by the single- and multi-agent environments.

A :class:`Policy` maps a batch of observations to a batch of actions in the
environment's action space ``[-1, 1]``:

* central tuning (``GainTuning-v0``): ``obs (B, d) -> actions (B, a)``;
* per-agent tuning (``NoisyConsensus-v0``): ``obs (B, N, d) -> actions (B, N, 1)``.

Every call also receives a :class:`StepContext` with the step index of each
episode and, for *oracle* baselines only, privileged information such as the
episode's true noise level (never part of an observation).  Analytic baselines
are :class:`GainPolicy` objects: they choose gains and convert them with the
scenario's documented gain mapping; a policy whose gains depend only on the
step index is *open loop* and its expected cost can be computed exactly by
the moment engine.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from consensus_env.envs.action_gain import action_from_gain
from consensus_env.scenario.spec import Scenario

__all__ = [
    "AgentGains",
    "ConstantGain",
    "GainPolicy",
    "GainSchedule",
    "Policy",
    "SB3Policy",
    "StepContext",
]


@dataclass(frozen=True)
class StepContext:
    """What a policy may know besides the observation.

    Attributes
    ----------
    step : ndarray of int, shape (B,)
        Control steps taken in each episode (0 at reset).
    privileged : mapping
        Oracle-only information (e.g. ``"sigma"``: the true noise level of
        each episode, shape (B,)); learned policies must not read it.
    measurements : ndarray, shape (B, E, n), optional
        The interval-averaged measurements ``(1/D) int (y_ji - x_i) dt`` of
        every channel over the last interval (the sensing interval at step
        0), in the network's channel order.  Not privileged (agents measure
        them), but more than one agent's own channels: a per-agent policy
        that reads another agent's channels models communication.
    """

    step: np.ndarray
    privileged: Mapping[str, np.ndarray] = field(default_factory=dict)
    measurements: np.ndarray | None = None


class Policy(ABC):
    """A batched policy; see the module docstring."""

    #: Display name in tables and plots.
    name: str = "policy"
    #: Whether the actions depend only on the step index (exact costs apply).
    open_loop: bool = False
    #: Whether the policy reads :attr:`StepContext.privileged` (an oracle).
    oracle: bool = False
    #: Exact expected return, when an optimiser computed it.
    exact_value: float | None = None

    def reset(self, num_envs: int) -> None:  # noqa: B027 - optional hook
        """Called before a batch of episodes starts."""

    @abstractmethod
    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        """Actions in ``[-1, 1]`` for a batch of observations."""


class GainPolicy(Policy):
    """A policy that picks gains and maps them to actions.

    Parameters
    ----------
    scenario : Scenario
        Supplies the gain range and mapping (:mod:`consensus_env.envs.action_gain`;
        gains outside the range are clipped to it, as the env would).
    multi_agent : bool
        Per-agent actions ``(B, N, 1)`` instead of central ``(B, 1)``.
    """

    def __init__(self, scenario: Scenario, *, multi_agent: bool = False, name: str = "") -> None:
        self.scenario = scenario
        self.multi_agent = multi_agent
        if name:
            self.name = name

    @abstractmethod
    def gains(self, ctx: StepContext) -> np.ndarray:
        """Gains, shape (B,) or (B, N)."""

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        k = np.asarray(self.gains(ctx), dtype=np.float64)
        b = ctx.step.shape[0]
        if self.multi_agent:
            n_agents = self.scenario.num_agents
            k = np.broadcast_to(k.reshape(b, -1), (b, n_agents))
            return action_from_gain(self.scenario, k)[..., None].astype(np.float32)
        if self.scenario.action_mode == "matrix":
            # K = k I_n: diagonal actions map to k, off-diagonal actions 0 give K_ij = 0
            # (see consensus_env.envs.gain_tuning.gain_matrix_from_action).
            n = self.scenario.state_dim
            acts = np.zeros((b, n, n))
            diag = np.arange(n)
            acts[:, diag, diag] = action_from_gain(self.scenario, k.reshape(b, 1))
            return acts.reshape(b, n * n).astype(np.float32)
        return action_from_gain(self.scenario, k.reshape(b, 1)).astype(np.float32)

    def schedule(self, steps: int) -> np.ndarray:
        """The open-loop gain sequence, shape (steps,) or (steps, N).

        Raises
        ------
        TypeError
            For a closed-loop policy.
        """
        if not self.open_loop:
            raise TypeError(f"{self.name} is closed loop; it has no open-loop schedule")
        one = [np.asarray(self.gains(StepContext(step=np.array([t]))))[0] for t in range(steps)]
        return np.asarray(one, dtype=np.float64)


class ConstantGain(GainPolicy):
    """The same gain ``k`` at every step (``K = k I_n``)."""

    open_loop = True

    def __init__(
        self, scenario: Scenario, gain: float, *, multi_agent: bool = False, name: str = ""
    ) -> None:
        super().__init__(scenario, multi_agent=multi_agent, name=name or f"k={gain:.4g}")
        self.gain = float(gain)

    def gains(self, ctx: StepContext) -> np.ndarray:
        return np.full(ctx.step.shape[0], self.gain)


class GainSchedule(GainPolicy):
    """An open-loop schedule ``k_t`` (the last value holds after the end)."""

    open_loop = True

    def __init__(
        self,
        scenario: Scenario,
        schedule: np.ndarray,
        *,
        multi_agent: bool = False,
        name: str = "",
    ) -> None:
        super().__init__(scenario, multi_agent=multi_agent, name=name or "schedule")
        self.values = np.asarray(schedule, dtype=np.float64).reshape(-1)

    def gains(self, ctx: StepContext) -> np.ndarray:
        return self.values[np.minimum(ctx.step, self.values.size - 1)]


class AgentGains(GainPolicy):
    """Constant per-agent gains ``K_i = k_i I_n`` (multi-agent env)."""

    open_loop = True

    def __init__(self, scenario: Scenario, gains: np.ndarray, *, name: str = "") -> None:
        super().__init__(scenario, multi_agent=True, name=name or "per-agent")
        self.values = np.asarray(gains, dtype=np.float64).reshape(-1)
        if self.values.size != scenario.num_agents:
            raise ValueError(
                f"need one gain per agent ({scenario.num_agents}), found {self.values.size}"
            )

    def gains(self, ctx: StepContext) -> np.ndarray:
        return np.broadcast_to(self.values, (ctx.step.shape[0], self.values.size))


class OracleGain(GainPolicy):
    """A gain computed from privileged information (e.g. the true sigma)."""

    oracle = True

    def __init__(
        self,
        scenario: Scenario,
        rule: Callable[[Mapping[str, np.ndarray]], np.ndarray],
        *,
        multi_agent: bool = False,
        name: str = "oracle",
    ) -> None:
        super().__init__(scenario, multi_agent=multi_agent, name=name)
        self.rule = rule

    def gains(self, ctx: StepContext) -> np.ndarray:
        return np.asarray(self.rule(ctx.privileged), dtype=np.float64)


class SB3Policy(Policy):
    """A trained stable-baselines3 model as a :class:`Policy` (deterministic actions).

    Parameters
    ----------
    model : stable_baselines3 BaseAlgorithm
        The model (its ``predict`` is used).
    obs_rms : object, optional
        ``VecNormalize.obs_rms`` statistics (with ``clip_obs`` and ``epsilon``)
        to normalise observations exactly as in training.
    multi_agent : bool
        Observations ``(B, N, d)`` are flattened to rows ``b*N + i``.
    frame_stack : int
        Stack the last ``frame_stack`` normalised observations along the last
        axis, oldest first and zero-filled at reset, as SB3's ``VecFrameStack``
        does in training.
    recurrent : bool
        The model is recurrent (``RecurrentPPO``): its LSTM state is carried
        from step to step and reset at :meth:`reset`.
    """

    def __init__(
        self,
        model: Any,
        *,
        obs_rms: Any = None,
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
        multi_agent: bool = False,
        frame_stack: int = 1,
        name: str = "RL",
        recurrent: bool = False,
    ) -> None:
        self.model = model
        self.recurrent = bool(recurrent)
        self._hidden: Any = None
        self._starts: np.ndarray | None = None
        self.obs_rms = obs_rms
        self.clip_obs = clip_obs
        self.epsilon = epsilon
        self.multi_agent = multi_agent
        self.frame_stack = int(frame_stack)
        self.name = name
        self._stack: np.ndarray | None = None

    def reset(self, num_envs: int) -> None:
        self._stack = None
        self._hidden = None
        self._starts = None

    def _predict(self, o: np.ndarray) -> np.ndarray:
        """The model's deterministic action; recurrent models (sb3-contrib's
        ``RecurrentPPO``) keep their hidden state per row between calls, reset
        with the episodes (:meth:`reset`)."""
        if not getattr(self, "recurrent", False):
            action, _ = self.model.predict(o, deterministic=True)
            return action
        if getattr(self, "_starts", None) is None or self._starts.shape[0] != o.shape[0]:
            self._hidden = None
            self._starts = np.ones(o.shape[0], dtype=bool)
        action, self._hidden = self.model.predict(
            o, state=self._hidden, episode_start=self._starts, deterministic=True
        )
        self._starts = np.zeros(o.shape[0], dtype=bool)
        return action

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        shape = o.shape
        if self.multi_agent:
            o = o.reshape(-1, shape[-1])
        if self.obs_rms is not None:
            o = np.clip(
                (o - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                -self.clip_obs,
                self.clip_obs,
            )
        if self.frame_stack > 1:
            if self._stack is None or self._stack.shape[0] != o.shape[0]:
                self._stack = np.zeros((o.shape[0], o.shape[1] * self.frame_stack))
            d = o.shape[1]
            self._stack[:, :-d] = self._stack[:, d:].copy()
            self._stack[:, -d:] = o
            o = self._stack
        action = np.asarray(self._predict(o.astype(np.float32)), dtype=np.float32)
        if self.multi_agent:
            action = action.reshape(*shape[:-1], -1)
        return action
