"""The per-step reward of every environment, in one place.

The Gymnasium env, its vector twin, the PettingZoo env (team and local
scopes) and the shared-policy VecEnv all score a control interval with
:func:`step_reward`; only the disagreement they feed it differs:

* team reward (:meth:`~consensus_env.envs.core.EpisodeBatch.step`): the true
  ``||delta||^2`` with reference ``||delta(0)||^2``, plus the drift of the
  network average;
* local reward (:class:`~consensus_env.envs.agent_batch.AgentBatch`): agent
  ``i``'s measured disagreement ``q_i`` with reference ``s^2`` and no drift
  term (the drift is not locally measurable).
"""

from __future__ import annotations

import numpy as np

from consensus_env.constants import TINY
from consensus_env.scenarios import Scenario

__all__ = ["REWARD_BOUND", "step_reward"]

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
