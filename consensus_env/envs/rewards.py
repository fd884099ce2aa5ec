"""The per-step reward of every environment, in one place.

The Gymnasium env, its vector twin, the PettingZoo env (team and local
scopes) and the shared-policy VecEnv all score a control interval with
:func:`step_reward`; only the disagreement they feed it differs:

* team reward (:meth:`~consensus_env.envs.episode_batch.EpisodeBatch.step`): the true
  ``||delta||^2`` with reference ``||delta(0)||^2``, plus the drift of the
  network average;
* local reward (:class:`~consensus_env.envs.agent_batch.AgentBatch`): agent
  ``i``'s measured disagreement ``q_i`` with reference ``s^2`` and no drift
  term (the drift is not locally measurable).

Divergence is the worst outcome
-------------------------------
An interval that diverges (``||delta||^2 > theta^2 ||delta(0)||^2`` with
``theta = divergence_threshold``, or a path the integrator flags as blown up
and restores to the start of the interval) ends the episode, and its reward
is :func:`divergence_penalty` instead of :func:`step_reward`: the reward
that the diverging step and all the steps left would get with the
disagreement held at the threshold, scaled up by how hard it blew up,

``ms``:  ``r = -(T - k + 1) theta^2 (1 + h)``,
``log``: ``r = -(1/2) log(theta^2 v_0 / v_prev) - (T - k + 1) log(theta) (1 + h)``

(``T`` = ``max_steps``, ``k`` = the diverging step, ``1 <= k <= T``;
``v_prev`` = the disagreement before the step).  The ``log`` form first
takes the return to the threshold (the ``log`` rewards telescope) and then
charges every step left at ``log theta``.  With ``reward_clip = c`` each
step left is charged ``c`` instead (the worst any step can score), and the
penalty itself is not clipped.  ``h = min(log rho, H) / H`` in ``[0, 1]``
measures how hard: ``rho = ||delta||^2 / (theta^2 ||delta(0)||^2)`` at the
end of the interval, ``h = 1`` for an integrator blow-up, ``H =``
:data:`~consensus_env.constants.FEATURE_LOG_CLIP`.  The penalty is finite,
strictly more negative the earlier (smaller ``k``) and the harder (larger
``rho``) the loop blows up, and no worse than ``-2 T theta^2`` (``ms``).
Drift and effort terms are subtracted as in a normal step.  Both envs and
the evaluation (which replays the env's rewards) use it.
"""

from __future__ import annotations

import numpy as np

from consensus_env.constants import FEATURE_LOG_CLIP, TINY
from consensus_env.scenario.spec import Scenario

__all__ = ["REWARD_BOUND", "divergence_penalty", "step_reward"]

#: Magnitude that non-finite rewards are mapped to (``float64`` max / 4).
REWARD_BOUND = np.finfo(np.float64).max / 4


def step_reward(
    scenario: Scenario,
    value: np.ndarray,
    *,
    reference: np.ndarray,
    previous: np.ndarray,
    effort: np.ndarray | float,
    drift_sq: np.ndarray | None = None,
) -> np.ndarray:
    """Reward of one control interval.

    With ``v`` the disagreement at the end of the interval, ``v_0`` its
    reference and ``v_prev`` its value at the start:

    ``ms`` (mean-square criterion): ``r = -v / v_0``;
    ``log`` (almost-sure criterion): ``r = -(1/2) log(v / v_prev)``, the decay
    of ``log sqrt(v)`` over the interval (both floored at :data:`~consensus_env.constants.TINY`).

    Then ``r -= drift_weight * drift_sq / v_0`` (when ``drift_sq`` is given),
    ``r -= effort_weight * effort``, ``r`` is clipped to
    ``[-reward_clip, reward_clip]`` when ``reward_clip`` is set, and NaN and
    infinities become ``-REWARD_BOUND`` / ``+-REWARD_BOUND``: the reward is
    always finite.

    Parameters
    ----------
    scenario : Scenario
        Gives ``reward``, ``drift_weight``, ``effort_weight`` and ``reward_clip``.
    value, reference, previous : ndarray
        ``v``, ``v_0`` and ``v_prev`` (broadcastable to one shape).
    effort : ndarray or float
        Squared control effort the ``effort_weight`` multiplies.
    drift_sq : ndarray, optional
        ``||avg x - avg x(0)||^2`` (team reward only).

    Returns
    -------
    ndarray of float64
    """
    sc = scenario
    if sc.reward == "ms":
        r = -value / reference
    else:
        ratio = np.maximum(value, TINY) / np.maximum(previous, TINY)
        r = -0.5 * np.log(ratio)
    if drift_sq is not None and sc.drift_weight:
        r = r - sc.drift_weight * drift_sq / reference
    if sc.effort_weight:
        r = r - sc.effort_weight * np.asarray(effort, dtype=np.float64)
    if sc.reward_clip is not None:
        r = np.clip(r, -sc.reward_clip, sc.reward_clip)
    return np.nan_to_num(r, nan=-REWARD_BOUND, posinf=REWARD_BOUND, neginf=-REWARD_BOUND)


def divergence_penalty(
    scenario: Scenario,
    step: np.ndarray,
    *,
    value: np.ndarray,
    reference: np.ndarray,
    previous: np.ndarray,
    blown_up: np.ndarray,
    effort: np.ndarray | float = 0.0,
    drift_sq: np.ndarray | None = None,
) -> np.ndarray:
    """Terminal reward of a diverging interval (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Gives ``reward``, ``divergence_threshold``, ``max_steps``,
        ``reward_clip`` and the drift/effort weights.
    step : ndarray of int
        ``k``, the number of the diverging step (``1 .. max_steps``).
    value, reference, previous : ndarray
        ``||delta||^2`` at the end of the interval, ``||delta(0)||^2`` and
        ``||delta||^2`` before it.
    blown_up : ndarray of bool
        The integrator flagged the path (its state was restored): ``h = 1``.
    effort, drift_sq :
        As for :func:`step_reward`.

    Returns
    -------
    ndarray of float64, finite, ``< 0``.
    """
    sc = scenario
    theta_sq = float(sc.divergence_threshold) ** 2
    left = np.maximum(sc.max_steps - np.asarray(step, dtype=np.float64) + 1.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        rho = np.asarray(value, dtype=np.float64) / (theta_sq * np.asarray(reference))
        hard = np.clip(np.log(np.where(np.isfinite(rho), np.maximum(rho, 1.0), np.inf)), 0.0, None)
    h = np.where(
        np.asarray(blown_up) | ~np.isfinite(hard),
        1.0,
        np.minimum(hard, FEATURE_LOG_CLIP) / FEATURE_LOG_CLIP,
    )
    if sc.reward == "ms":
        per_step = theta_sq if sc.reward_clip is None else float(sc.reward_clip)
        r = -left * per_step * (1.0 + h)
    else:
        log_theta = 0.5 * np.log(theta_sq)
        per_step = log_theta if sc.reward_clip is None else float(sc.reward_clip)
        to_threshold = -0.5 * np.log(
            np.maximum(theta_sq * np.asarray(reference), TINY) / np.maximum(previous, TINY)
        )
        r = np.minimum(to_threshold, 0.0) - left * per_step * (1.0 + h)
    if drift_sq is not None and sc.drift_weight:
        r = r - sc.drift_weight * np.minimum(drift_sq / reference, theta_sq)
    if sc.effort_weight:
        r = r - sc.effort_weight * np.asarray(effort, dtype=np.float64)
    return np.nan_to_num(r, nan=-REWARD_BOUND, posinf=-REWARD_BOUND, neginf=-REWARD_BOUND)
