"""The safety-layer row of ``compare``: its certificate holds the exact per-agent optimum."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from agents.base import AgentGains, Policy, StepContext
from agents.safety import SafetyLayer
from consensus_env.scenario.spec import Scenario
from training.compare.roster import baselines
from training.compare.run import safety_row
from training.evaluate import evaluate


def _path5() -> Scenario:
    """A path of 5 agents whose middle link 1-2 is very noisy: the exact per-agent
    optimum (low gains beside that link, high ones at the ends) lies outside the
    certificate built from k*, the common gains and the paper's rule per agent."""
    g = nx.path_graph(5)
    links = [[i, j, 1.3 if (i, j) == (1, 2) else 0.3] for i, j in sorted(g.edges)]
    return Scenario(
        name="path5_noisy",
        graph="adjacency",
        adjacency=nx.to_numpy_array(g, dtype=int).tolist(),
        noise="channel",
        sigma=0.3,
        sigma_links=links,
        action_mode="gain",
        gain_low=0.05,
        gain_high=8.0,
        gain_mapping="log",
        horizon=2.0,
    )


class _Central(Policy):
    """A closed-loop-looking central policy (actions (B, N)) that plays fixed gains."""

    multi_agent = False

    def __init__(self, sc: Scenario, gains: np.ndarray) -> None:
        self.sc, self.values, self.name = sc, np.asarray(gains, float), "learned"

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        a = self.sc.action_from_gain(self.values)
        return np.repeat(a[None], ctx.step.shape[0], axis=0).astype(np.float32)


@pytest.fixture(scope="module")
def case() -> tuple[Scenario, list[Policy], np.ndarray]:
    sc = _path5()
    base = baselines(sc)
    opt = next(p for p in base if isinstance(p, AgentGains))
    return sc, base, np.asarray(opt.values)


def test_a_policy_at_the_per_agent_optimum_is_left_alone(case) -> None:
    sc, base, k_opt = case
    inner = _Central(sc, k_opt)
    layer = safety_row(inner, sc, base)
    assert layer.certified and layer.certificate.contains(k_opt[None])[0]
    rep = evaluate([inner, layer], sc, episodes=16, seed=3, multi_agent=True)
    assert layer.interventions == 0 and layer.decisions > 0
    np.testing.assert_array_equal(
        rep.rollouts[inner.name].returns, rep.rollouts[layer.name].returns
    )
    # Without the optimum as an anchor the set misses it and the layer would bind.
    plain = SafetyLayer(inner, sc, multi_agent=False)
    assert not plain.certificate.contains(k_opt[None])[0]


def test_anchors_must_be_a_sequence_of_gains(case) -> None:
    sc, _, k_opt = case
    with pytest.raises(TypeError, match="anchors must be a sequence of gains"):
        SafetyLayer(_Central(sc, k_opt), sc, anchors="k_opt")
