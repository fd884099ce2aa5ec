"""The safety layer on the open-problem models: exploding policies held, refusals named."""

from __future__ import annotations

import numpy as np
import pytest

from agents.base import ConstantGain, Policy, StepContext
from agents.safety import SafetyLayer
from consensus_env.scenario.spec import get_scenario
from training.evaluate import rollout


class RandomGains(Policy):
    """Actions uniform on [-1, 1] every step (seeded): a policy that switches wildly."""

    name = "random"

    def __init__(self, shape: tuple[int, ...], seed: int = 0) -> None:
        self.shape, self.seed = shape, seed

    def reset(self, num_envs: int) -> None:
        self.rng = np.random.default_rng(self.seed)

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        b = ctx.step.shape[0]
        return self.rng.uniform(-1, 1, (b, *self.shape)).astype(np.float32)


def _history_bound(layer: SafetyLayer, sc) -> float:
    """Certified ``E||delta_T||^2 / ||delta_0||^2 <= rho^T tr(P S_0) / lambda_min(P)``."""
    cert = layer.certificate
    d = (sc.num_agents - 1) * sc.state_dim
    reps = cert.maps.dim // d
    s0 = np.kron(np.ones((reps, reps)), np.eye(d) / d)
    v0 = float(np.sum(cert.p * s0))
    return cert.bound(sc.max_steps, v0) / np.linalg.eigvalsh(cert.p)[0]


@pytest.mark.parametrize(
    ("name", "over", "inner"),
    [
        ("delay_ring10", {"horizon": 2.0}, "top"),
        ("delay_ring10", {"horizon": 2.0, "action_mode": "gain"}, "random"),
        ("leader_ring10", {"horizon": 1.0}, "top"),  # the moving leader: bounded tracking
        ("link_failure_ring10", {"horizon": 1.0, "gain_high": 20.0}, "top"),
    ],
)
def test_an_exploding_policy_is_held_within_the_certified_bound(name, over, inner):
    sc = get_scenario(name, **over)
    policy = (
        ConstantGain(sc, sc.gain_range[1])
        if inner == "top"
        else RandomGains((sc.num_agents,), seed=1)
    )
    alone = rollout(policy, sc, episodes=64, seed=0)
    layer = SafetyLayer(policy, sc)
    assert layer.mode == "certificate" and layer.certified
    assert layer.name.endswith("+ safety layer")
    held = rollout(layer, sc, episodes=64, seed=0)
    grow = alone.rel_disagreement[:, -1]
    assert alone.diverged.any() or grow.mean() > 1.0
    assert not held.diverged.any()
    last = held.rel_disagreement[:, -1]
    assert last.mean() <= _history_bound(layer, sc) + 4 * last.std() / np.sqrt(last.size)
    assert held.returns.mean() > alone.returns.mean()
    assert layer.interventions > 0


def test_a_constant_gain_inside_is_played_bit_for_bit():
    sc = get_scenario("delay_ring10", horizon=1.0)
    inner = ConstantGain(sc, 0.8)
    layer = SafetyLayer(inner, sc)
    assert layer.certificate.contains(np.array([[0.8]]))[0]
    a = rollout(inner, sc, episodes=16, seed=4)
    b = rollout(layer, sc, episodes=16, seed=4)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert layer.interventions == 0 and layer.decisions > 0


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"name": "fading_ring10"}, r"channel_law=.*does not cover"),
        (
            {"name": "ring10", "leader": {"agent": 0}, "delay_steps": 2},
            r"\['leader', 'delay_steps'\].*one model at a time",
        ),
        (
            {"name": "delay_ring10", "delay_steps": 8},
            r"delay_steps: its moment dimension 81 exceeds MAX_DIM = 50",
        ),
        (
            {
                "name": "link_failure_ring10",
                "graph_params": {"num_agents": 14},
                "noise": "channel",
                "sigma_links": [[0, 1, 0.9]],
            },
            r"link_failure on M = 14 links.*MAX_LINKS = 12",
        ),
        ({"name": "delay_ring10", "frozen": True}, r"delay_steps: exact='frozen'"),
    ],
)
def test_refusals_name_the_field_and_the_reason(over, match):
    over = dict(over)
    frozen = over.pop("frozen", False)
    sc = get_scenario(over.pop("name"), **over)
    with pytest.raises(ValueError, match=match):
        SafetyLayer(ConstantGain(sc, 0.5), sc, exact="frozen" if frozen else "certificate")


def test_link_modes_are_certified_and_many_links_fall_back_to_the_small_gain_cap():
    sc = get_scenario("link_failure_ring10")
    assert SafetyLayer(ConstantGain(sc, 0.5), sc).mode == "certificate"  # 2^10 modes
    sc = get_scenario("link_failure_ring10", graph_params={"num_agents": 14})
    layer = SafetyLayer(ConstantGain(sc, 0.5), sc)
    assert layer.mode == "small_gain" and layer.certified


def test_safe_spec_builds_the_open_certificate():
    from training.cli import _policy_from_spec

    sc = get_scenario("delay_ring10")
    layer = _policy_from_spec("safe:fixed:2.22", sc)
    assert layer.mode == "certificate"
    k = float(layer.project(np.array([[2.22]]))[0, 0])
    assert k < 1.43 and layer.certificate.contains(np.array([[k]]))[0]
