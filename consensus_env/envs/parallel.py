"""PettingZoo ``NoisyConsensus-v0``: every agent tunes its own gain.

The multi-agent form of the paper: agent ``i`` sees its neighbours only
through its own noisy channels ``y_ji`` and chooses its own gain ``k_i`` (or
its control input ``u_i``).  :class:`~consensus_env.envs.agent_batch.AgentBatch`
maps a batched :class:`~consensus_env.envs.episode_batch.EpisodeBatch` to per-agent
observations, actions and rewards; :class:`NoisyConsensusParallelEnv` is that
view with one episode and the PettingZoo API around it,
:class:`~consensus_env.envs.shared_policy.SharedPolicyVecEnv` the same view with
many (one row per agent, for parameter-sharing PPO).

Creating the env
----------------
PettingZoo has no global ``make``/registry like Gymnasium's: its own
environments are versioned modules that expose ``env``, ``raw_env`` and
``parallel_env`` (``from pettingzoo.butterfly import pistonball_v6``), listed
in ``pettingzoo.utils.all_modules.all_environments`` under ids such as
``"butterfly/pistonball_v6"``.  This package follows that convention::

    from consensus_env.envs import noisy_consensus_v0
    env = noisy_consensus_v0.parallel_env()          # ParallelEnv
    aec = noisy_consensus_v0.env()                   # AEC (order enforced)

and keeps its own id -> module table, :data:`PARALLEL_ENVS`, with the id
``"consensus_env/NoisyConsensus-v0"``, used by :func:`make_parallel`
(PettingZoo's own table is not modified).  ``consensus_env.parallel_env`` is
the same factory as ``noisy_consensus_v0.parallel_env``.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec, parallel_to_aec_wrapper

from consensus_env.constants import NOISY_CONSENSUS_MEASUREMENT_CLIP
from consensus_env.envs.agent_batch import AgentBatch, nominal_scale
from consensus_env.envs.auto_backend import resolve_backend
from consensus_env.envs.episode_batch import EpisodeBatch, StepOutcome
from consensus_env.envs.observations import ObservationOptions, global_state, state_bounds
from consensus_env.envs.registration import NOISY_CONSENSUS_ID, PARALLEL_ENVS
from consensus_env.envs.reset_options import check_reset_options, warned_keys
from consensus_env.scenario.spec import Scenario, resolve_scenario

__all__ = [
    "NOISY_CONSENSUS_ID",
    "PARALLEL_ENVS",
    "AgentBatch",
    "NoisyConsensusParallelEnv",
    "env",
    "make_parallel",
    "nominal_scale",
    "parallel_env",
    "raw_env",
]


class NoisyConsensusParallelEnv(ParallelEnv):
    """``NoisyConsensus-v0``: each agent tunes its own consensus gain.

    ``N`` agents run the protocol ``u_i = k_i sum_j a_ij (y_ji - x_i)`` of Li,
    Wu and Zhang, with measurements ``y_ji = x_j + f_ji(x_j - x_i) xi_ji``
    corrupted by relative-state-dependent noise.  Unlike the Gymnasium env (one
    controller choosing a common gain), here every agent is a learner that
    sees only its own channels and sets its own gain ``k_i`` every control
    interval ``D``.  With heterogeneous noise ``sigma_ji`` the best gains are
    per-agent: an agent whose links are noisy should listen less.  That is the
    point of this env; its default scenario and the presets made for it are

    * ``hetero_ring10`` (default): ring of 10, the two links of agent 0 have
      ``sigma = 1.2``, the other links ``sigma = 0.3``;
    * ``hetero_star8``: star of 8, the hub's links to leaves 1..7 have
      ``sigma`` rising from 0.2 to 1.0 (an irregular graph: the hub has 7
      neighbours, each leaf 1).

    Any other :class:`~consensus_env.scenario.spec.Scenario` works too (homogeneous
    ``ring10``, ``unknown_sigma``, YAML/JSON files, overrides as keywords).

    Agents
    ------
    ``possible_agents = ["agent_0", ..., "agent_{N-1}"]``; agent ``agent_i`` is
    node ``i`` of the graph.  All agents act every step; all of them end
    together (the env is cooperative) and are then removed from ``agents``.

    Observation space
    -----------------
    ``Box(low, high, (d n + d + 1 + a + 1,), float32)`` with finite bounds,
    where ``d`` is the maximum degree (padding width), ``n`` the state
    dimension and ``a`` the action dimension.  For agent ``i``, in order:

    1. ``meas`` (``d x n``, row-major): the interval-averaged noisy relative
       measurements ``m_ji = (1/D) int (y_ji - x_i) dt`` of the last interval,
       one row per neighbour ``j`` in increasing order of ``j`` (the
       network's channel order), divided by ``s``, the scenario's nominal
       RMS of a relative state at the start (:func:`nominal_scale`:
       ``sqrt(2) init_scale`` for normal initial states -- a constant every
       agent knows), clipped to ``[-c, c]`` (``measurement_clip``, default
       100); padding rows are 0.  These are the very increments that drove
       the state (the integrator reports them; no fresh noise).  Not divided
       by the agent's own sensing measurement: for an agent with one
       neighbour that is ``r (1 + sigma Z / sqrt(D))``, which can be
       arbitrarily close to 0.
    2. ``mask`` (``d``): 1 for a real neighbour, 0 for padding.
    3. ``log(q_i / s^2)`` clipped to ``[-50, 50]``: the log of agent ``i``'s
       measured disagreement ``q_i = mean_j ||m_ji||^2`` (a summary of row 1
       on a log scale, readable after row 1 has shrunk below float32 detail).
    4. the agent's own last action in ``[-1, 1]`` (gain mode: its last gain,
       ``action_from_gain(k_i)``; at reset ``action_from_gain(0)``, since the
       sensing interval runs with zero gain. Control mode: its last
       normalised input, 0 at reset).
    5. the elapsed time fraction ``t / T`` in ``[0, 1]``.

    By default nothing else: no true state, no neighbour's gains, no noise
    level.  Optional features (all off by default; the default observation is
    the v0 one) follow entry 5, in this order
    (:mod:`consensus_env.envs.observations` states the statistics):

    6. ``share_reciprocal=True`` (``d`` entries): per slot,
       ``log(||m_ji + m_ij||^2 / ||m_ji - m_ij||^2)`` of the last interval,
       clipped to ``[-50, 50]``, 0 for padding.  Communication model: every
       neighbour ``j`` sends agent ``i`` its own measurement ``m_ij`` of the
       link once per interval (one message per link and direction).  Under
       independent channels ``m_ji + m_ij`` is noise only, so the entry is a
       per-link noise-to-signal estimate (under symmetric coupling the two
       noises cancel and it carries no noise information).
    7. ``link_stats=True`` (``2 d`` entries): per slot, the log of the ratio of
       the noise and signal statistics summed over all past intervals of the
       episode, then the same ratio of their exponential averages
       (``stats_decay``, default 0.8).  With ``share_reciprocal`` the
       statistics are those of entry 6; without it they come from the agent's
       own channel over consecutive intervals, ``||m_ji(t) - m_ji(t-1)||^2``
       over ``||m_ji(t) + m_ji(t-1)||^2`` (no communication).
    8. ``agent_id=True`` (``N`` entries): the one-hot index of the agent.
    9. ``degree_feature=True`` (1 entry): its number of neighbours over ``d``.

    Global state
    ------------
    ``state()`` and ``state_space`` (a float32 ``Box`` with finite bounds) for
    centralised critics; ``state_mode`` chooses what it holds:

    * ``"measurements"`` (default): every agent's entry 1 and 2 (``N d n +
      N d``) and ``t / T`` -- all the measurements of the last interval,
      nothing an agent could not be sent;
    * ``"privileged"``: the *true* disagreement ``(x_i - avg x) / s``
      (``N n``, clipped to ``[-c, c]``), ``log(||delta||^2 /
      ||delta(0)||^2)`` (clipped), every agent's last action (``N a``) and
      ``t / T`` -- privileged information for a critic in centralised
      training with decentralised execution, never for a policy.

    Action space
    ------------
    ``action_mode="gain"`` (default): ``Box(-1, 1, (1,), float32)`` mapped to
    the agent's gain by ``Scenario.gain_from_action`` (``linear``:
    ``k_i = k_min + (a + 1)/2 (k_max - k_min)``, or ``log``), out-of-range
    actions clipped.  Gains are held over the interval and enter the SDE as
    ``K_i = k_i I_n``, so the noise enters the dynamics through the protocol.

    ``action_mode="control"``: ``Box(-1, 1, (n,), float32)``; the agent sets
    ``u_i = c_i a_i`` directly (sample-and-hold over the interval, via the
    integrator's ``drive``), ``c_i = k_max deg_i s``: action ``+-1`` is the
    input the gain protocol with ``k_max`` would produce if all of agent
    ``i``'s measurements were aligned and of the nominal size ``s``.  The
    noise then reaches the state only through the agent's own policy.

    Reward
    ------
    ``reward_scope="team"`` (default): every agent gets the team reward of
    :meth:`EpisodeBatch.reward` -- the Gymnasium env's modes: ``ms``
    (``-||delta||^2/||delta(0)||^2``) or ``log`` (decay of ``log||delta||``),
    minus ``drift_weight`` times the normalised drift of the network average,
    minus ``effort_weight`` times the mean squared gain (control mode: mean
    squared action), clipped to ``reward_clip``.

    ``reward_scope="local"``: agent ``i`` gets the same criterion computed on
    its own measured disagreement, ``-q_i / s^2`` (``ms``) or
    ``-(1/2) log(q_i / q_i,prev)`` (``log``; ``q_i,prev`` of the sensing
    interval at the first step, so the sum telescopes to
    ``-(1/2) log(q_i,T / q_i,sensing)``), minus ``effort_weight k_i^2``
    (control mode: ``||a_i||^2``), clipped.  The drift is not locally
    measurable and is not in the local reward; on a diverging step (no
    measurements) every agent gets the team reward.

    **Divergence is the worst outcome** (both scopes): the diverging step's
    team reward is the terminal penalty of
    :func:`~consensus_env.envs.rewards.divergence_penalty` -- the reward of
    that step and every step left held at the divergence threshold, times
    ``1 + h`` for how hard it blew up -- as in ``GainTuning-v0``.

    Per-agent gains break average preservation (``1^T L_K != 0`` for unequal
    ``k_i``): the network average -- the consensus value -- drifts even
    without noise.  ``info[agent]["drift"]`` reports ``||avg x - avg x(0)||``
    so users can see it; ``drift_weight`` penalises it.

    Starting state
    --------------
    ``reset(seed)`` seeds the env's ``np_random``, draws the scenario's initial
    state (and per-episode ``sigma``/graph when randomised), then runs one
    *sensing interval* of length ``D`` with zero gain (the state does not move;
    no time elapses) so the first observation is a real measurement.  The RNG
    is used in a fixed order and the number of normals per step does not
    depend on the actions (common random numbers across policies).

    Episode end
    -----------
    Truncation for all agents after ``horizon / control_interval`` steps.
    Termination for all agents when the episode diverges
    (``||delta|| > divergence_threshold ||delta(0)||`` or non-finite), with
    ``info[agent]["diverged"] = True``.  Done agents leave ``agents``; a step
    with no live agents returns empty dicts.

    Info
    ----
    Per agent: ``gain`` (its gain this step; 0 in control mode), ``control``
    (its input, control mode), ``diverged``, ``drift``
    (``||avg x - avg x(0)||``), ``disagreement_sq`` (true ``||delta||^2``, for
    evaluation only -- not an observation), ``team_reward``.

    Arguments
    ---------
    scenario : str, Path, Scenario or mapping, default ``"hetero_ring10"``
        Preset name, ``.yaml``/``.json`` file, mapping or :class:`Scenario`.
    action_mode : {"gain", "control"}, optional
        Default: ``"control"`` if the scenario says so, else ``"gain"`` (the
        Gymnasium-only modes ``scalar``/``matrix`` mean ``"gain"`` here).
    reward_scope : {"team", "local"}, default ``"team"``
    measurement_clip : float, default 100
    share_reciprocal, link_stats, agent_id, degree_feature : bool, default False
        Optional observation entries 6-9.
    stats_decay : float, default 0.8
        Factor of the exponential averages of entry 7, in ``(0, 1)``.
    state_mode : {"measurements", "privileged"}, default ``"measurements"``
        What ``state()`` returns.
    render_mode : {None, "rgb_array", "human"}
        ``rgb_array``: :meth:`render` returns the frame (states over time,
        the graph, the per-agent gains; matplotlib Agg, headless, the same
        size for the whole episode).  ``human``: every ``reset``/``step``
        draws that frame in a matplotlib window (nothing shows under a
        non-interactive backend such as Agg) and :meth:`render` returns
        ``None`` (PettingZoo's convention).
    max_cycles : int, optional
        Episode length in steps (PettingZoo's name): the same as
        ``horizon = max_cycles * control_interval``.  Giving both
        ``max_cycles`` and a different ``horizon`` is an error.
    backend : {None, "numpy", "numba"}, default None
        Integrator back end.  ``None``: in the gain mode the fused compiled
        interval (:class:`~consensus_env.envs.single_step.SingleEpisodeStep`,
        ``"numba"``) where its arithmetic is numpy's bit for bit, else
        ``"numpy"`` (:mod:`consensus_env.envs.auto_backend`), so that a seed
        gives the same trajectory either way.  The attribute ``backend`` says
        which was taken and ``backend_reason`` why not the fused step.
    **overrides
        Scenario fields (e.g. ``horizon=2.0``, ``reward="log"``).

    Version history
    ---------------
    * v0, revision 2 (this release): a diverging step pays the terminal
      divergence penalty, to the team reward and to every local reward, and
      ends the episode (earlier builds of v0 scored it from the restored
      state, so blowing up could pay).  Every step of an episode that does
      not diverge gets exactly the reward it got before.
      ``SharedPolicyVecEnv`` clips rewards to ``+-REWARD_BOUND`` (float32),
      and ``reset`` ignores unknown options with a warning naming them.  The id
      stays ``v0`` for the reasons given in ``GainTuning-v0``'s history
      (never released with the old reward; the old reward paid agents to
      diverge).
    * v0: initial release.  The optional observation entries 6-9,
      ``state()`` and ``state_space`` were added later as keyword options;
      with every option at its default the observation is unchanged.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "noisy_consensus_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Path | Scenario | Mapping[str, Any] = "hetero_ring10",
        *,
        action_mode: str | None = None,
        reward_scope: str = "team",
        measurement_clip: float = NOISY_CONSENSUS_MEASUREMENT_CLIP,
        share_reciprocal: bool = False,
        link_stats: bool = False,
        stats_decay: float = 0.8,
        agent_id: bool = False,
        degree_feature: bool = False,
        state_mode: str = "measurements",
        render_mode: str | None = None,
        max_cycles: int | None = None,
        backend: str | None = None,
        **overrides: Any,
    ) -> None:
        options = ObservationOptions(
            share_reciprocal=share_reciprocal,
            link_stats=link_stats,
            stats_decay=stats_decay,
            agent_id=agent_id,
            degree_feature=degree_feature,
            state_mode=state_mode,
        )
        sc = resolve_scenario(scenario, **overrides)
        if max_cycles is not None:
            sc = _with_max_cycles(sc, max_cycles, overrides.get("horizon"))
        if action_mode is None:
            action_mode = "control" if sc.action_mode == "control" else "gain"
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"found {render_mode!r}"
            )
        self.scenario = sc
        self.render_mode = render_mode
        if action_mode == "gain":
            backend, reason = resolve_backend(sc, backend, per_agent=True)
        else:
            backend, reason = backend or "numpy", "the control mode (the fused step sets gains)"
        self._batch = AgentBatch(
            sc,
            1,
            action_mode=action_mode,
            reward_scope=reward_scope,
            measurement_clip=measurement_clip,
            observation=options,
            backend=backend,
        )
        #: The integrator back end taken, and why not the fused step (``None`` when taken).
        self.backend: str = backend
        self.backend_reason: str | None = (
            None if self._batch._fast is not None else reason or f"backend {backend!r} named"
        )
        self.observation_options = options
        self.action_mode = action_mode
        self.reward_scope = reward_scope
        s_low, s_high = state_bounds(self._batch, options.state_mode)
        self.state_space = spaces.Box(s_low, s_high, dtype=np.float32)
        self.possible_agents = [f"agent_{i}" for i in range(sc.num_agents)]
        self.agents: list[str] = []
        low, high = self._batch.observation_bounds()
        a_dim = self._batch.action_dim
        self.observation_spaces = {
            a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents
        }
        self.action_spaces = {
            a: spaces.Box(-1.0, 1.0, (a_dim,), dtype=np.float32) for a in self.possible_agents
        }
        self.np_random: np.random.Generator | None = None
        self.np_random_seed: int | None = None
        self._history: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._window: Any = None

    # -------------------------------------------------------------- spaces
    def state(self) -> np.ndarray:
        """The global state for centralised critics (see *Global state*), float32."""
        if self.np_random is None:
            raise RuntimeError("call reset() before state()")
        return global_state(self._batch, self.observation_options.state_mode)[0]

    def observation_space(self, agent: str) -> spaces.Box:
        """The (cached) observation space of ``agent``."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """The (cached) action space of ``agent``."""
        return self.action_spaces[agent]

    @property
    def engine(self) -> EpisodeBatch:
        """The underlying one-episode :class:`EpisodeBatch`."""
        return self._batch.engine

    @property
    def agent_batch(self) -> AgentBatch:
        """The per-agent view (padding table, scales, last measurements)."""
        return self._batch

    # ---------------------------------------------------------------- api
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` reseeds ``np_random`` (else it continues).

        There are no reset options: ``None`` or ``{}``; any key is ignored
        with a ``UserWarning`` naming it, once per key (PettingZoo's battery
        probes ``reset`` with a dummy option).
        """
        check_reset_options("NoisyConsensus-v0", options, warned=warned_keys(self))
        if seed is not None or self.np_random is None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        self._batch.reset(np.array([0]), [self.np_random])
        self.agents = self.possible_agents[:]
        if self.render_mode is not None:
            self._history = [(0.0, self.engine.state[0].copy(), np.zeros(len(self.agents)))]
        if self.render_mode == "human":
            self._show()
        return self._observations(), self._infos(None)

    def step(
        self, actions: Mapping[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Advance one control interval with every live agent's action.

        Before the first :meth:`reset` this raises ``RuntimeError``; after the
        episode ended (no live agents) it returns five empty dicts, PettingZoo's
        convention.
        """
        if self.np_random is None:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            return {}, {}, {}, {}, {}
        if not isinstance(actions, Mapping):
            raise TypeError(
                f"actions must be a dict keyed by agent, found {type(actions).__name__}"
            )
        live = set(self.agents)
        if actions.keys() != live:
            missing, extra = sorted(live - set(actions)), sorted(set(actions) - live)
            raise ValueError(
                f"actions must have exactly the live agents as keys; missing {missing}, "
                f"unexpected {extra}"
            )
        out, rew = self._batch.step(self._action_array(actions))
        term, trunc = bool(out.terminated[0]), bool(out.truncated[0])
        obs = self._observations()
        rewards = dict(zip(self.agents, rew[0].tolist(), strict=True))
        terminations = dict.fromkeys(self.agents, term)
        truncations = dict.fromkeys(self.agents, trunc)
        infos = self._infos(out)
        if self.render_mode is not None:
            t = float(self.engine.steps[0]) * self.scenario.control_interval
            self._history.append((t, self.engine.state[0].copy(), self._batch.gains[0].copy()))
        if self.render_mode == "human":
            self._show()
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _action_array(self, actions: Mapping[str, Any]) -> np.ndarray:
        """The actions of every agent as one ``(1, N, action_dim)`` float64 array."""
        a_dim = self._batch.action_dim
        shape = (1, len(self.possible_agents), a_dim)
        try:  # the common case: one array of the right size per agent, in one call
            arr = np.array([actions[a] for a in self.possible_agents], dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.size == shape[1] * a_dim and arr.ndim == 2:
            return arr.reshape(shape)
        arr = np.empty(shape)
        for i, agent in enumerate(self.possible_agents):
            act = np.asarray(actions[agent], dtype=np.float64)
            if act.size != a_dim:
                raise ValueError(
                    f"action of {agent} must have {a_dim} entr{'y' if a_dim == 1 else 'ies'}, "
                    f"found shape {act.shape}"
                )
            arr[0, i] = act.reshape(a_dim)
        return arr

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self._batch.observe()[0]
        if len(self.agents) == len(self.possible_agents):  # all live: every row
            return dict(zip(self.possible_agents, obs, strict=True))
        live = set(self.agents)  # a set: linear in N, not quadratic
        return {a: obs[i] for i, a in enumerate(self.possible_agents) if a in live}

    def _infos(self, out: StepOutcome | None) -> dict[str, dict[str, Any]]:
        eng, ab = self.engine, self._batch
        drift = float(np.sqrt(eng.drift_sq[0]))
        common = {
            "diverged": bool(eng.diverged[0]),
            "drift": drift,
            "disagreement_sq": float(eng.delta_sq[0]),
            "team_reward": 0.0 if out is None else float(out.reward[0]),
        }
        infos = {}
        live = set(self.agents)
        gains = ab.gains[0].tolist()
        for i, a in enumerate(self.possible_agents):
            if a not in live:
                continue
            info = dict(common, gain=gains[i])
            if self.action_mode == "control":
                info["control"] = ab.controls[0, i].copy()
            infos[a] = info
        return infos

    def render(self) -> np.ndarray | None:
        """The RGB frame of the episode so far (``"rgb_array"``); ``None`` in
        ``"human"`` mode (the window is redrawn)."""
        if self.render_mode is None:
            gymnasium.logger.warn(
                "You are calling render() without a render_mode; pass render_mode='rgb_array'."
            )
            return None
        if self.render_mode == "human":
            self._show()
            return None
        return self._frame()

    def _show(self) -> None:
        from consensus_env.envs.render import HumanWindow

        if self._window is None:
            self._window = HumanWindow(f"NoisyConsensus-v0 {self.scenario.name}")
        self._window.show(self._frame())

    def _frame(self) -> np.ndarray:
        from consensus_env.envs.render import history_frame

        if not self._history:
            raise RuntimeError("call reset() before render()")
        hist = self._history
        recorded = ([h[0] for h in hist], [h[1] for h in hist], [h[2] for h in hist[1:]])
        title = f"NoisyConsensus-v0 {self.scenario.name} ({self.action_mode})"
        return history_frame(self.engine.network_of(0), recorded, title)

    def close(self) -> None:
        """Close the ``"human"`` window, if one was opened."""
        if self._window is not None:
            self._window.close()
            self._window = None


def _with_max_cycles(sc: Scenario, max_cycles: Any, horizon: Any) -> Scenario:
    """``sc`` with ``horizon = max_cycles * control_interval`` (PettingZoo's episode length)."""
    if (
        isinstance(max_cycles, bool)
        or not isinstance(max_cycles, int | np.integer)
        or max_cycles < 1
    ):
        raise ValueError(f"max_cycles must be a positive integer, found {max_cycles!r}")
    new_horizon = int(max_cycles) * sc.control_interval
    if horizon is not None and not np.isclose(float(horizon), new_horizon):
        raise ValueError(
            f"max_cycles = {max_cycles} means horizon = {new_horizon} "
            f"(control_interval {sc.control_interval}), found horizon = {horizon!r}; "
            "give one of them"
        )
    sc = sc.replace(horizon=new_horizon)
    if sc.max_steps != int(max_cycles):  # rounding of horizon / control_interval
        raise ValueError(
            f"max_cycles = {max_cycles} gives {sc.max_steps} steps with control_interval "
            f"{sc.control_interval}"
        )
    return sc


def parallel_env(**config: Any) -> NoisyConsensusParallelEnv:
    """Create ``NoisyConsensus-v0`` as a PettingZoo ``ParallelEnv``.

    ``config`` are the keyword arguments of :class:`NoisyConsensusParallelEnv`
    (``scenario``, ``action_mode``, ``reward_scope``, ``measurement_clip``, the
    observation options ``share_reciprocal``, ``link_stats``, ``stats_decay``,
    ``agent_id``, ``degree_feature``, ``state_mode``, ``render_mode``,
    ``max_cycles``) and scenario field overrides.
    """
    return NoisyConsensusParallelEnv(**config)


def raw_env(**config: Any) -> parallel_to_aec_wrapper:
    """``NoisyConsensus-v0`` as an AEC env (PettingZoo's conversion, no wrappers)."""
    return parallel_to_aec_wrapper(parallel_env(**config))


def env(**config: Any) -> Any:
    """``NoisyConsensus-v0`` as an AEC env with PettingZoo's order enforcing."""
    return parallel_to_aec(parallel_env(**config))


def make_parallel(env_id: str = NOISY_CONSENSUS_ID, **config: Any) -> ParallelEnv:
    """Create a registered parallel env by id (see :data:`PARALLEL_ENVS`).

    Raises
    ------
    ValueError
        Unknown id.
    """
    if env_id not in PARALLEL_ENVS:
        raise ValueError(f"unknown env id {env_id!r}; registered ids are {sorted(PARALLEL_ENVS)}")
    return importlib.import_module(PARALLEL_ENVS[env_id]).parallel_env(**config)
