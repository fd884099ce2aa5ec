"""The safety layer on the closed-loop certificate: held policies, untouched gains, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from agents.base import AgentGains, ConstantGain, Policy, StepContext
from agents.certificate import NoCertifiedGain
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


def test_exploding_policies_are_held_with_the_certified_bound():
    sc = get_scenario("hetero_ring10", horizon=2.0)
    for inner, multi in ((AgentGains(sc, np.full(10, 8.0)), True), (RandomGains((10,), 1), False)):
        alone = rollout(inner, sc, episodes=64, seed=0, multi_agent=multi)
        layer = SafetyLayer(inner, sc, multi_agent=multi)
        assert layer.mode == "certificate" and layer.certified
        held = rollout(layer, sc, episodes=64, seed=0, multi_agent=multi)
        assert alone.diverged.any() or alone.rel_disagreement[:, -1].mean() > 1.0
        assert not held.diverged.any()
        # E||delta_T||^2 / ||delta_0||^2 <= cond(P) (1 - h alpha)^m on every path's law.
        cert = layer.certificate
        ev = np.linalg.eigvalsh(cert.p)
        m = sc.max_steps * sc.substeps
        bound = ev[-1] / ev[0] * (1 - sc.dt * cert.rate) ** m
        last = held.rel_disagreement[:, -1]
        assert last.mean() <= bound + 4 * last.std() / np.sqrt(last.size)
        assert held.returns.mean() > alone.returns.mean()


def test_a_stable_constant_gain_inside_is_played_bit_for_bit():
    for sc, inner, multi in (
        (get_scenario("ring10", horizon=1.0), ConstantGain(get_scenario("ring10"), 2.0), False),
        (
            get_scenario("hetero_ring10", horizon=1.0),
            AgentGains(get_scenario("hetero_ring10"), np.array([0.3, 0.9] + [5.0] * 7 + [0.9])),
            True,
        ),
    ):
        layer = SafetyLayer(inner, sc, multi_agent=multi)
        assert layer.mode == "certificate"
        a = rollout(inner, sc, episodes=32, seed=4, multi_agent=multi)
        b = rollout(layer, sc, episodes=32, seed=4, multi_agent=multi)
        np.testing.assert_array_equal(a.returns, b.returns)
        assert layer.interventions == 0 and layer.decisions > 0


def test_a_range_without_certified_gains_is_refused_not_clipped():
    from training.cli import _policy_from_spec

    sc = get_scenario("ring10", gain_low=6.0, gain_high=10.0)
    with pytest.raises(NoCertifiedGain, match=r"action range \[6, 10\].*4\.44444"):
        _policy_from_spec("safe:fixed:8", sc)
    with pytest.raises(NoCertifiedGain, match=r"action range \[6, 10\]"):
        SafetyLayer(ConstantGain(sc, 8.0), sc, exact="frozen")


def test_modes_are_named_for_what_they_certify():
    sc = get_scenario("hetero_ring10")
    inner = AgentGains(sc, np.full(10, 1.0))
    small = SafetyLayer(inner, sc, multi_agent=True, exact_limit=1)
    assert small.mode == "small_gain" and not small.certified
    assert small.name.endswith("small-gain cap (heuristic)")
    frozen = SafetyLayer(inner, sc, multi_agent=True, exact="frozen")
    assert not frozen.certified and "not a closed-loop certificate" in frozen.name
    lf = get_scenario("link_failure_ring10")
    cap = SafetyLayer(ConstantGain(lf, 1.0), lf, exact_limit=1)
    assert cap.mode == "small_gain" and cap.certified and cap.name.endswith("small-gain cap")
    modes = SafetyLayer(ConstantGain(lf, 1.0), lf)  # the link-mode certificate
    assert modes.mode == "certificate" and modes.name.endswith("+ safety layer")
    with pytest.raises(ValueError, match="channel_law"):
        SafetyLayer(
            ConstantGain(get_scenario("fading_ring10"), 0.1), get_scenario("fading_ring10")
        )
    with pytest.raises(ValueError, match="exact must be"):
        SafetyLayer(inner, sc, multi_agent=True, exact="bisection")


def test_small_gain_common_cap_is_certified_on_every_subgraph():
    # The cap's claim, checked with the moment engine's operators: V = ||delta||^2 (P = I)
    # does not grow on the Euler-Maruyama chain at the cap, on the ring and on a subgraph.
    from agents.certificate import ClosedLoopCertificate
    from consensus_env.exact.dense import MomentEngine
    from consensus_env.model.network import make_network
    from consensus_env.model.noise import HomogeneousNoise

    lf = get_scenario("link_failure_ring10")
    layer = SafetyLayer(ConstantGain(lf, 1.0), lf, exact_limit=1)
    cap = float(layer.project(np.array([[100.0]]))[0, 0])
    assert cap < 10 / (9 * lf.sigma**2)  # below Theorem 3.2's bound
    for net in (lf.build_network(), make_network("path", num_agents=10)):
        eng = MomentEngine(net, HomogeneousNoise(lf.sigma), 1)
        cert = ClosedLoopCertificate(
            eng, np.eye(eng.d), 0.0, step=lf.dt, centre=np.full(10, 0.5 * cap)
        )
        assert cert.contains(np.array([[cap]]))[0]
    # On the ring l_N = 4 = 2 max degree: the cap without its margin is the exact boundary.
    ring = MomentEngine(lf.build_network(), HomogeneousNoise(lf.sigma), 1)
    at_ring = ClosedLoopCertificate(ring, np.eye(9), 0.0, step=lf.dt, centre=np.full(10, cap))
    assert not at_ring.contains(np.array([[cap / layer.margin * 1.01]]))[0]
    assert at_ring.contains(np.array([[cap / layer.margin * 0.99]]))[0]
