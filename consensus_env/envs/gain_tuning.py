"""``consensus_env/GainTuning-v0``: a central tuner picks the consensus gain.

The environment is :class:`~consensus_env.envs.episode_batch.EpisodeBatch` with one
episode; :class:`~consensus_env.envs.vector.GainTuningVectorEnv` is the same
engine with many.  The helpers of this module (scenario resolution, spaces,
action decoding, observation and info building) are shared by both, so the two
cannot drift apart.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from consensus_env.constants import (
    FEATURE_LOG_CLIP,
    GAIN_TUNING_ACTION_MODES,
    GAIN_TUNING_MEASUREMENT_CLIP,
)
from consensus_env.envs.auto_backend import resolve_backend
from consensus_env.envs.episode_batch import EpisodeBatch
from consensus_env.envs.reset_options import check_reset_options, warned_keys
from consensus_env.envs.single_step import SingleEpisodeStep, unsupported
from consensus_env.scenario.spec import Scenario, check_fields, resolve_scenario

__all__ = [
    "GainTuningEnv",
    "gain_matrix_from_action",
    "make_scenario",
]


# --------------------------------------------------------------------- scenario
def make_scenario(scenario: Any = "ring10", **overrides: Any) -> Scenario:
    """The environments' ``scenario`` argument as a :class:`Scenario`.

    :func:`consensus_env.scenario.spec.resolve_scenario` (preset name, YAML/JSON
    path, mapping or Scenario; a fresh object), with unknown keyword
    arguments reported as environment arguments.

    Raises
    ------
    ValueError
        Unknown preset, bad value or malformed file.
    FileNotFoundError
        A scenario file path that does not exist.
    TypeError
        ``scenario`` of another type, or an unknown keyword argument
        (:class:`~consensus_env.errors.UnexpectedKeywordError`, also a ValueError).
    """
    check_fields(
        overrides, what="environment argument(s)", extra=" (or render_mode)", keyword=True
    )
    return resolve_scenario(scenario, **overrides)


# ---------------------------------------------------------------- action codec
def action_dim(scenario: Scenario) -> int:
    """Length of the flat action vector of ``scenario.action_mode``."""
    mode = scenario.action_mode
    if mode == "scalar":
        return 1
    if mode == "matrix":
        return scenario.state_dim**2
    if mode == "gain":
        return scenario.num_agents
    raise ValueError(
        f"action_mode {mode!r} is not available in GainTuning-v0; expected one of "
        f"{GAIN_TUNING_ACTION_MODES} ('control' is the PettingZoo env's mode)"
    )


def gain_matrix_from_action(scenario: Scenario, action: np.ndarray) -> np.ndarray:
    """Map flat matrix actions to gain matrices ``K``.

    Parameters
    ----------
    scenario : Scenario
        Gives ``n``, the gain range ``[k_min, k_max]`` and the mapping.
    action : ndarray, shape (..., n * n)
        Row-major ``K`` entries in ``[-1, 1]`` (clipped).

    Returns
    -------
    ndarray, shape (..., n, n)
        Diagonal ``K_ii = scenario.gain_from_action(a_ii)`` (linear or log onto
        ``[k_min, k_max]``); off-diagonal ``K_ij = a_ij (k_max - k_min) / 2``,
        a symmetric range ``[-(k_max - k_min)/2, (k_max - k_min)/2]`` with
        ``a_ij = 0`` giving a diagonal ``K``.
    """
    n = scenario.state_dim
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    a = a.reshape(*a.shape[:-1], n, n)
    lo, hi = scenario.gain_range
    k = a * (0.5 * (hi - lo))
    diag = np.arange(n)
    k[..., diag, diag] = scenario.gain_from_action(a[..., diag, diag])
    return k


def check_actions(actions: Any, batch: int, dim: int, what: str) -> np.ndarray:
    """Validate actions and return them clipped to ``[-1, 1]``, float64, shape ``(batch, dim)``.

    Accepted shapes: ``(batch, dim)``; ``(batch,)`` when ``dim == 1``; for one
    env also ``(dim,)`` and, when ``dim == 1``, a scalar.  Any other shape is
    refused even if it has the right size (a transposed array would otherwise
    be reshaped into scrambled gains).

    Raises
    ------
    TypeError
        Non-numeric (``None``, strings) or complex actions.
    ValueError
        Wrong shape or a NaN/inf entry.
    """
    try:
        raw = np.asarray(actions)
    except ValueError:  # ragged nested lists
        raise ValueError(f"{what} must be a rectangular array, found {actions!r}") from None
    if np.iscomplexobj(raw):
        raise TypeError(f"{what} must be real, found complex dtype {raw.dtype}")
    if raw.dtype.kind not in "biuf":
        raise TypeError(
            f"{what} must be a real number array, found {type(actions).__name__} "
            f"(dtype {raw.dtype})"
        )
    ok = {(batch, dim)}
    if dim == 1:
        ok.add((batch,))
    if batch == 1:
        ok.add((dim,))
        if dim == 1:
            ok.add(())
    if raw.shape not in ok:
        expected = f"({dim},)" if batch == 1 and what == "action" else f"({batch}, {dim})"
        raise ValueError(f"{what} must have shape {expected}, found shape {raw.shape}")
    a = raw.astype(np.float64).reshape(batch, dim)
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0].tolist()
        raise ValueError(
            f"{what} must be finite; found {a[tuple(bad)]} at index {bad} "
            "(actions outside [-1, 1] are clipped, NaN and inf are rejected)"
        )
    return np.clip(a, -1.0, 1.0)


def engine_gains(scenario: Scenario, actions: np.ndarray) -> tuple[dict[str, np.ndarray], Any]:
    """Engine keyword arguments for clipped actions ``(B, dim)`` and the gains for ``info``."""
    mode = scenario.action_mode
    if mode == "matrix":
        k = gain_matrix_from_action(scenario, actions)
        return {"gain_matrix": k}, k
    if mode == "gain":
        k = scenario.gain_from_action(actions)
        return {"gain": k}, k
    k = scenario.gain_from_action(actions[:, 0])
    return {"gain": k}, k


def zero_gains(scenario: Scenario, batch: int) -> np.ndarray:
    """Gains reported in ``info`` after a reset (the sensing interval uses zero gain)."""
    mode = scenario.action_mode
    if mode == "matrix":
        return np.zeros((batch, scenario.state_dim, scenario.state_dim))
    if mode == "gain":
        return np.zeros((batch, scenario.num_agents))
    return np.zeros(batch)


# --------------------------------------------------------------------- spaces
def build_spaces(scenario: Scenario, num_channels: int) -> tuple[spaces.Box, spaces.Box]:
    """Single-episode ``(observation_space, action_space)``, float32 with finite bounds."""
    dim = action_dim(scenario)
    act = spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)
    if scenario.observation == "features":
        low = np.concatenate(
            [[-FEATURE_LOG_CLIP, -FEATURE_LOG_CLIP, 0.0, -FEATURE_LOG_CLIP], -np.ones(dim)]
        )
        high = np.concatenate(
            [[FEATURE_LOG_CLIP, FEATURE_LOG_CLIP, 1.0, FEATURE_LOG_CLIP], np.ones(dim)]
        )
    else:
        m = num_channels * scenario.state_dim
        low = np.concatenate([np.full(m, -GAIN_TUNING_MEASUREMENT_CLIP), [0.0], -np.ones(dim)])
        high = np.concatenate([np.full(m, GAIN_TUNING_MEASUREMENT_CLIP), [1.0], np.ones(dim)])
    obs = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
    return obs, act


def observe(engine: EpisodeBatch, last_action: np.ndarray) -> np.ndarray:
    """Observations of every episode of ``engine``, shape (B, obs_dim), float32.

    Built from the measurements only (never the true state).
    """
    if engine.scenario.observation == "features":
        return engine.features(last_action)
    b = engine.num_envs
    meas = engine.measurements.reshape(b, -1) / np.sqrt(engine.q0)[:, None]
    np.clip(meas, -GAIN_TUNING_MEASUREMENT_CLIP, GAIN_TUNING_MEASUREMENT_CLIP, out=meas)
    frac = (engine.steps / engine.max_steps)[:, None]
    act = np.asarray(last_action, dtype=np.float64).reshape(b, -1)
    return np.concatenate([meas, frac, act], axis=1).astype(np.float32)


def batch_info(engine: EpisodeBatch, gains: np.ndarray) -> dict[str, np.ndarray]:
    """Per-episode diagnostics as arrays with leading dim ``B`` (evaluation only)."""
    return {
        "gain": np.array(gains, dtype=np.float64),
        "delta_sq": engine.delta_sq.copy(),
        "drift_sq": engine.drift_sq.copy(),
        "sigma": engine.sigma.copy(),
        "diverged": engine.diverged.copy(),
        "time": engine.steps * engine.scenario.control_interval,
    }


def info_row(info: dict[str, np.ndarray], i: int) -> dict[str, Any]:
    """Entry ``i`` of :func:`batch_info` as Python scalars (arrays for matrix gains)."""
    out: dict[str, Any] = {}
    for key, val in info.items():
        v = val[i]
        out[key] = v.copy() if isinstance(v, np.ndarray) else v.item()
    return out


class GainTuningEnv(gym.Env):
    r"""Tune the consensus gain of a noisy multi-agent network (Li, Wu and Zhang).

    ``N`` agents with states ``x_i`` in ``R^n`` run the consensus protocol
    ``u_i = K sum_j a_ij (y_ji - x_i)`` on an undirected graph, where every
    measurement ``y_ji = x_j + f_ji(x_j - x_i) xi_ji`` carries white noise whose
    intensity grows with the relative state.  The closed loop is the Ito SDE
    ``dx = -(L (x) K) x dt + sum a_ij [e_i (x) K f_ji(x_j - x_i)] dw_ji``.
    Too small a gain converges slowly; too large a gain amplifies the noise
    and the network diverges (for homogeneous noise, mean-square consensus
    holds iff ``0 < k < N / ((N - 1) sigma^2)``; the paper's
    ``k* = N / (2 (N - 1) sigma^2)`` maximises its bound on the m.s. rate, not
    the exact rate unless ``l_2 = l_N`` -- see ``consensus-env verify``).
    A central tuner chooses the gain once per control interval ``D`` from what
    the agents measure; the SDE is
    integrated by :class:`~consensus_env.sim.dynamics.ConsensusSDE`
    (Euler-Maruyama, ``substeps`` steps per interval).

    The task is a :class:`~consensus_env.scenario.spec.Scenario`; the default
    preset ``ring10`` is a ring of 10 agents, ``n = 1``, ``sigma = 0.5``,
    independent channels, ``D = 0.1``, horizon 5 (50 steps), gain range
    ``[0, 2 N / ((N - 1) sigma^2)] = [0, 8.89]`` (linear), reward ``ms``.

    Action space
    ------------
    ``Box(-1, 1, (d,), float32)``.  Components outside ``[-1, 1]`` are
    **clipped** to it (so the gain always lies in the range; the clipped action
    is what the observation reports); NaN or inf raises ``ValueError``.

    | ``action_mode`` | ``d``   | gain applied over the next interval                          |
    |-----------------|---------|--------------------------------------------------------------|
    | ``"scalar"``    | 1       | ``K = k I_n``, ``k = map(a)`` in ``[gain_low, gain_high]``   |
    | ``"matrix"``    | ``n*n`` | ``K`` row-major: ``K_ii = map(a_ii)`` in ``[gain_low,        |
    |                 |         | gain_high]``; ``K_ij = a_ij (gain_high - gain_low) / 2``     |
    |                 |         | (symmetric range, ``a_ij = 0`` gives a diagonal ``K``)       |
    | ``"gain"``      | ``N``   | per-agent ``K_i = k_i I_n``, ``k_i = map(a_i)``              |

    ``map`` is the scenario's ``gain_mapping``: ``linear``,
    ``k = lo + (a + 1)/2 (hi - lo)``, or ``log``, ``k = lo (hi/lo)^((a + 1)/2)``
    (:meth:`Scenario.gain_from_action`; :func:`gain_matrix_from_action`).
    ``"control"`` (direct control inputs) belongs to the PettingZoo env.

    Observation space
    -----------------
    ``Box(float32)`` with finite bounds, built **only from measurements**:
    the interval averages ``m_e = (1/D) int (y_ji - x_i) dt`` of every channel,
    which the integrator forms from the same Brownian increments that drive
    the state.  Never the true state, never ``sigma``.  ``q = mean_e ||m_e||^2``
    is the measured disagreement; ``q_0`` is that of the sensing interval at
    reset.

    ``observation="features"`` (default), shape ``(4 + d,)``:

    | index   | observation                                                  | min  | max |
    |---------|--------------------------------------------------------------|------|-----|
    | 0       | ``log(q / q_0)``, measured disagreement relative to start    | -50  | 50  |
    | 1       | change of index 0 over the last interval                     | -50  | 50  |
    | 2       | elapsed time fraction ``t / horizon``                        | 0    | 1   |
    | 3       | log measured noise-to-signal ratio (see ``EpisodeBatch``)    | -50  | 50  |
    | 4..     | last (clipped) action, zero after reset                      | -1   | 1   |

    ``observation="measurements"``, shape ``(E n + 1 + d,)``: the ``E``
    channels' measurements ``m_e / sqrt(q_0)`` (channel order of the network,
    components inner), clipped to ``[-1000, 1000]``; then the time fraction;
    then the last action.

    Reward
    ------
    Per step (:meth:`EpisodeBatch.reward`), with ``delta`` the disagreement
    vector ``x - 1 (x) avg(x)``:

    * ``reward="ms"``: ``-||delta(t)||^2 / ||delta(0)||^2`` (the mean-square
      criterion; the return is a discretised ``-int E||delta||^2 / ||delta_0||^2``).
    * ``reward="log"``: ``-(log||delta(t)|| - log||delta(t - D)||)``, the decay
      of ``log||delta||`` over the interval (the almost-sure criterion; the
      return is ``-log(||delta(T)|| / ||delta(0)||)``).
    * minus ``drift_weight * ||avg x(t) - avg x(0)||^2 / ||delta(0)||^2``
      (the consensus-value error) and ``effort_weight`` times the squared gain
      (mean of ``k^2``, or ``sum K_ij^2``);
    * clipped to ``[-reward_clip, reward_clip]`` when ``reward_clip`` is set.
    * **Divergence is the worst outcome.**  The diverging step's reward is
      the terminal penalty of :func:`~consensus_env.envs.rewards.divergence_penalty`:
      what that step and all ``T - k`` steps left would get with the
      disagreement held at the divergence threshold ``theta``
      (``ms``: ``-theta^2`` each, i.e. ``-(T - k + 1) theta^2``; ``log``: the
      return to the threshold plus ``-log(theta)`` per step left; with
      ``reward_clip = c``: ``-c`` per step left, not clipped), times
      ``1 + h`` with ``h`` in ``[0, 1]`` growing with how far past the
      threshold the interval ended (``h = 1`` for a non-finite path).  So it
      is strictly worse the earlier and the harder the loop blows up, and a
      diverging policy never out-scores one that stays below the threshold.
      The value is finite in float64; the SB3 adapters clip rewards to
      ``+-1e15`` for float32 (``info["reward_clipped"]``).

    **The ``ms`` reward is heavy-tailed.**  For two agents with ``f = sigma x``
    the disagreement ``delta = x_2 - x_1`` is a geometric Brownian motion,
    ``d delta = -2k delta dt + sqrt(2) k sigma delta dW`` (independent
    channels), so ``E|delta(t)|^p = |delta_0|^p exp(p k (k sigma^2 (p - 1) - 2) t)``
    decays only while ``p < 1 + 2 / (k sigma^2)``.  The m.s. threshold
    (``p = 2``) is ``k < 2 / sigma^2``, but the 4th moment -- the variance of
    the ``ms`` reward -- already grows without bound once
    ``k > 2 / (3 sigma^2)``, a third of it.  Between the two, Monte Carlo
    returns on ``ms`` have exploding variance and are dominated by rare large
    paths, which makes policy-gradient training and evaluation noisy.
    Remedies: ``reward="log"`` (light-tailed: ``log||delta||`` is a Brownian
    motion with drift for two agents, the a.s. criterion), or an explicit
    ``reward_clip``; both change the objective, which is
    stated here rather than hidden.

    Starting state
    --------------
    Initial states from the scenario (``init="normal"``: i.i.d.
    ``N(0, init_scale^2)`` per component; ``uniform``; or a fixed state);
    ``sigma`` redrawn from ``sigma_range`` and the graph redrawn when the
    scenario says so.  The agents then sense for one control interval with
    zero gain (the state does not move, no time elapses) so that the first
    observation is a real measurement.  All randomness comes from
    ``self.np_random``, in a fixed order, and the number of draws per step does
    not depend on the action (common random numbers across policies).

    Episode end
    -----------
    * Termination: divergence, i.e. ``||delta|| > divergence_threshold *
      ||delta(0)||`` or a non-finite path (a gain outside the stable range).
      ``info["diverged"]`` is then ``True``; the observation stays finite
      (the state is frozen at the start of the blown interval) and the
      reward is the divergence penalty above.
    * Truncation: the time limit, ``horizon / control_interval`` steps.

    Info
    ----
    ``gain`` (float, or array for ``matrix``/``gain``), ``delta_sq``
    (``||delta||^2``), ``drift_sq``, ``sigma`` (this episode's true noise
    level), ``diverged``, ``time``.  These are the true quantities, for
    evaluation and logging only; they are not in the observation.

    Arguments
    ---------
    scenario : str, Path, Scenario or mapping, default ``"ring10"``
        A preset name (``ring10``, ``hetero_ring10``, ``hetero_star8``,
        ``unknown_sigma``, ``speed_vs_error``, and the open problems
        ``fading_ring10``, ``link_failure_ring10``, ``delay_ring10``,
        ``leader_ring10``), a :class:`Scenario`, a mapping,
        or a path to a YAML/JSON scenario file
        (:func:`~consensus_env.scenario.spec.resolve_scenario`).
    render_mode : {None, "rgb_array"}
        ``rgb_array``: agent states over time, the graph, the gains
        (matplotlib, headless).
    backend, device
        The integrator's array back end (``"numpy"``, ``"torch"``, or
        ``"numba"``: the compiled small-batch kernel, the fastest single env:
        reset and step run fused, :mod:`consensus_env.envs.single_step`, with
        the general path's numbers bit for bit) and device; the random
        streams are the numpy generators' on all.  ``None`` (the default):
        ``"numba"`` with the fused step wherever it serves the scenario, else
        ``"numpy"`` (:mod:`consensus_env.envs.auto_backend`); the attribute
        ``backend`` says which was taken (``"numba"`` means the fused step
        unless named explicitly for a scenario it does not serve), and
        ``backend_reason`` why not the fused step (``None`` when taken).
    **overrides
        Any :class:`Scenario` field (``sigma``, ``horizon``, ``action_mode``,
        ``observation``, ``reward``, ``reward_clip``, ``gain_low``,
        ``gain_high``, ``gain_mapping``, ...).  Unknown keys and bad values
        raise ``ValueError``.

    ``reset(options=...)`` takes no options (``None`` or ``{}``; any key
    raises ``ValueError`` naming it).  ``step``
    before the first ``reset``, or after the episode ended (terminated or
    truncated), raises :class:`gymnasium.error.ResetNeeded` (also on the
    unwrapped env; ``gym.make``'s ``OrderEnforcing`` covers only the first
    case).  Made with::

        import consensus_env, gymnasium as gym
        env = gym.make("consensus_env/GainTuning-v0", scenario="ring10")
        envs = gym.make_vec("consensus_env/GainTuning-v0", num_envs=256, scenario="ring10")

    Version history
    ---------------
    * v0, revision 2 (this release): a diverging step pays the terminal
      divergence penalty (:func:`~consensus_env.envs.rewards.divergence_penalty`)
      and ends the episode.  Earlier builds of v0 scored it from the
      restored state with no penalty, so that blowing the network up could
      earn the best return.  Only episodes that diverge score differently:
      every step of an episode that does not diverge gets exactly the reward
      it got before (the penalty replaces the reward of the diverging step
      only).  The SB3 adapters clip rewards to ``+-REWARD_BOUND`` (float32;
      earlier: ``-inf`` and a crash), and ``reset`` ignores unknown options
      with a warning naming them (as Gymnasium's envs do).  The id stays
      ``v0``: Gymnasium bumps the version when a change may affect learning
      results, to keep published results comparable; no build with the old
      reward was ever released, and the old reward paid agents to diverge,
      so there is no ``v0`` worth keeping beside a ``v1``.
    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: Any = "ring10",
        render_mode: str | None = None,
        *,
        backend: str | None = None,
        device: Any = None,
        **overrides: Any,
    ) -> None:
        self.scenario = sc = make_scenario(scenario, **overrides)
        backend, auto_reason = resolve_backend(sc, backend)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"found {render_mode!r}"
            )
        self.render_mode = render_mode
        self._dim = action_dim(sc)
        self._engine = EpisodeBatch(sc, 1, backend=backend, device=device)
        # The fused reset/step of one episode where it applies (numba back end):
        # the same numbers as the engine's general path, without its per-call cost.
        why = unsupported(self._engine)
        self._fast = SingleEpisodeStep(self._engine) if why is None else None
        #: The integrator back end taken, and why not the fused single step.
        self.backend: str = backend
        self.backend_reason: str | None = auto_reason if auto_reason is not None else why
        self.observation_space, self.action_space = build_spaces(
            sc, self._engine.network.num_channels
        )
        self._last_action = np.zeros((1, self._dim))
        self._history: tuple[list[float], list[np.ndarray], list[np.ndarray]] | None = None
        self._ended: str | None = "call reset() before step()"

    @property
    def engine(self) -> EpisodeBatch:
        """The underlying one-episode :class:`EpisodeBatch` (true state: evaluation only)."""
        return self._engine

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        check_reset_options("GainTuning-v0", options, warned=warned_keys(self))
        eng = self._engine
        if self._fast is not None:
            self._fast.reset(self.np_random)
        else:
            eng.reset(np.zeros(1, dtype=np.int64), [self.np_random])
        self._last_action = np.zeros((1, self._dim))
        self._ended = None
        if self.render_mode is not None:
            self._history = ([0.0], [eng.state[0].copy()], [])
        obs = observe(eng, self._last_action)[0]
        return obs, info_row(batch_info(eng, zero_gains(self.scenario, 1)), 0)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._ended is not None:
            raise gym.error.ResetNeeded(self._ended)
        if self._fast is not None:
            return self._step_fused(action)
        a = check_actions(action, 1, self._dim, "action")
        kwargs, gains = engine_gains(self.scenario, a)
        eng = self._engine
        eng.rngs[0] = self.np_random  # follow a re-assigned np_random
        out = eng.step(**kwargs)
        self._last_action = a
        self._record(gains[0])
        obs = observe(eng, a)[0]
        info = info_row(batch_info(eng, gains), 0)
        return self._finish(
            obs, float(out.reward[0]), bool(out.terminated[0]), bool(out.truncated[0]), info
        )

    def _step_fused(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """:meth:`step` through :class:`~consensus_env.envs.single_step.SingleEpisodeStep`."""
        fast = self._fast
        if (
            fast.scalar
            and type(action) is np.ndarray
            and action.shape == (1,)
            and action.dtype.kind == "f"
            and math.isfinite(v := float(action[0]))
        ):  # the common case, checked and clipped as check_actions does
            a: Any = -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)
        else:
            a = check_actions(action, 1, self._dim, "action")
            if fast.scalar:
                a = float(a[0, 0])
        gain, reward, terminated, truncated = fast.step(a, self.np_random)
        self._last_action = a
        self._record(gain if isinstance(gain, float) else gain[0])
        obs = fast.observation(a)
        if obs is None:
            obs = observe(self._engine, a)[0]
        return self._finish(obs, reward, terminated, truncated, fast.info(gain))

    def _record(self, gain: Any) -> None:
        """Append the step to the render history (``render_mode`` set)."""
        if self._history is not None:
            eng = self._engine
            times, states, gain_hist = self._history
            times.append(float(eng.steps[0] * self.scenario.control_interval))
            states.append(eng.state[0].copy())
            gain_hist.append(np.asarray(gain, dtype=np.float64).reshape(-1))

    def _finish(
        self, obs: np.ndarray, reward: float, terminated: bool, truncated: bool, info: dict
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if terminated or truncated:
            how = "terminated (diverged)" if terminated else "truncated (time limit)"
            self._ended = f"the episode has {how}; call reset() before step()"
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """An RGB frame (``render_mode="rgb_array"``): states over time, graph, gains."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                'Pass render_mode="rgb_array" to gym.make.'
            )
            return None
        from consensus_env.envs.render import history_frame

        if self._history is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        title = f"{self.scenario.name}: t = {self._history[0][-1]:.2f}"
        return history_frame(self._engine.network_of(0), self._history, title)
