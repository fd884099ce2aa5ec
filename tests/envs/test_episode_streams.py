"""The batch's per-episode streams: the integrator's own per-row draws, in one pass."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.envs.episode_streams import episode_normals
from consensus_env.scenario.spec import get_scenario
from consensus_env.sim.dynamics import ConsensusSDE


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_episode_normals_are_draw_normals_with_one_generator_per_row(dtype: type) -> None:
    sc = get_scenario("ring10")
    net = sc.build_network(np.random.default_rng(0))
    sde = ConsensusSDE(net, sc.build_noise(net), sc.state_dim, dtype=dtype)
    seeds = [4, 9, 1, 7]
    ours = episode_normals([np.random.default_rng(s) for s in seeds], 3, sde.num_brownian, dtype)
    ref = sde.draw_normals([np.random.default_rng(s) for s in seeds], len(seeds), 3)
    assert ours.shape == (3, len(seeds), sde.num_brownian) and ours.dtype == ref.dtype
    assert ours.flags.c_contiguous
    assert np.array_equal(ours, ref)
    # Row b is episode b's own stream, whatever the rows beside it.
    alone = episode_normals([np.random.default_rng(9)], 3, sde.num_brownian, dtype)
    assert np.array_equal(ours[:, 1], alone[:, 0])
