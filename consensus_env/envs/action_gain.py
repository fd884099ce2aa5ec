"""The map between the environments' actions and the gains they apply.

Every env of the package acts in ``[-1, 1]``: an action ``a`` is the gain

* ``linear``: ``k = k_min + (a + 1)/2 (k_max - k_min)``;
* ``log``: ``k = k_min (k_max / k_min)^((a + 1)/2)`` (needs ``k_min > 0``),

with ``(k_min, k_max)`` the scenario's
:attr:`~consensus_env.scenario.spec.Scenario.gain_range` and the mapping its
``gain_mapping`` (actions outside ``[-1, 1]`` are clipped, as are gains outside
the range on the way back).  The arithmetic is
:func:`consensus_env.model.gains.action_to_gain` and
:func:`~consensus_env.model.gains.gain_to_action`, which the scenario's methods
``gain_from_action`` / ``action_from_gain`` also call, so the two names agree bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from consensus_env.model.gains import GAIN_MAPPINGS, action_to_gain, gain_to_action
from consensus_env.scenario.spec import Scenario

__all__ = ["GAIN_MAPPINGS", "action_from_gain", "gain_from_action"]


def gain_from_action(scenario: Scenario, action: Any) -> np.ndarray:
    """The gains the actions ``action`` (in ``[-1, 1]``, clipped) stand for in ``scenario``."""
    return action_to_gain(action, *scenario.gain_range, scenario.gain_mapping)


def action_from_gain(scenario: Scenario, gain: Any) -> np.ndarray:
    """The actions that play ``gain`` in ``scenario`` (inverse of :func:`gain_from_action`)."""
    return gain_to_action(gain, *scenario.gain_range, scenario.gain_mapping)
