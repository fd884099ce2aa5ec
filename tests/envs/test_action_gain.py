"""The env-side map between actions in [-1, 1] and gains."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.envs.action_gain import action_from_gain, gain_from_action
from consensus_env.scenario.spec import Scenario


@pytest.mark.parametrize("mapping", ["linear", "log"])
def test_actions_map_onto_the_gain_range_and_back(mapping: str) -> None:
    sc = Scenario(gain_low=0.5, gain_high=8.0, gain_mapping=mapping)
    a = np.array([-2.0, -1.0, 0.0, 0.5, 1.0, 3.0])
    k = gain_from_action(sc, a)
    u = (np.clip(a, -1, 1) + 1) / 2
    expected = 0.5 + u * 7.5 if mapping == "linear" else 0.5 * 16.0**u
    np.testing.assert_allclose(k, expected, rtol=1e-15)
    assert k[1] == 0.5 and k[4] == pytest.approx(8.0)
    np.testing.assert_allclose(action_from_gain(sc, k), np.clip(a, -1, 1), atol=1e-15)
    # Gains outside the range are clipped to its ends.
    np.testing.assert_allclose(action_from_gain(sc, [0.0, 100.0]), [-1.0, 1.0], atol=1e-15)
    # The scenario's own methods are the same map, bit for bit.
    np.testing.assert_array_equal(sc.gain_from_action(a), k)
    np.testing.assert_array_equal(sc.action_from_gain(k), action_from_gain(sc, k))
