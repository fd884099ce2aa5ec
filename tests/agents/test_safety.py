"""Safety layer: projection onto the exact m.s.-stable set, fallbacks, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils import seeding

from agents.base import AgentGains, ConstantGain, StepContext
from agents.safety import SafetyLayer
from consensus_env.envs.agent_batch import AgentBatch
from consensus_env.exact.dense import MomentEngine, ms_gain_threshold
from consensus_env.scenario.spec import get_scenario


def _ctx(b: int, meas=None) -> StepContext:
    return StepContext(step=np.zeros(b, dtype=int), measurements=meas)


def test_common_gain_is_cut_at_the_exact_threshold():
    sc = get_scenario("ring10", gain_high=20.0)
    net = sc.build_network()
    k_c = ms_gain_threshold(net, sc.build_noise(net))
    layer = SafetyLayer(ConstantGain(sc, 8.0), sc, margin=0.9, exact="frozen")
    safe = layer.project(np.array([[8.0], [2.0]]))
    assert safe[0, 0] == pytest.approx(0.9 * k_c, rel=1e-3)
    assert safe[1, 0] == 2.0  # a stable gain is left alone


def test_per_agent_projection_is_stable_and_keeps_the_direction():
    sc = get_scenario("hetero_ring10")
    net = sc.build_network()
    eng = MomentEngine(net, sc.build_noise(net), 1)
    k = np.full(10, 6.0)
    assert not eng.stability(eng.gains(k)).stable
    layer = SafetyLayer(AgentGains(sc, k), sc, multi_agent=True, exact="frozen")
    safe = layer.project(k[None])[0]
    assert eng.stability(eng.gains(safe)).stable
    np.testing.assert_allclose(safe / safe[0], np.ones(10))
    # The largest stable multiple: 1/margin of it is not stable (bisection tolerance).
    assert not eng.stability(eng.gains(safe / 0.9 * 1.001)).stable
    act = layer.act(np.zeros((1, 10, 7)), _ctx(1))
    assert act.shape == (1, 10, 1) and layer.interventions == 1


def test_fallback_and_estimated_sigma():
    sc = get_scenario("hetero_ring10")
    small = SafetyLayer(AgentGains(sc, np.full(10, 6.0)), sc, multi_agent=True, exact_limit=1)
    assert small.engine is None
    capped = small.project(np.full((1, 10), 6.0))[0]
    # Theorem 3.2's bound agent by agent: N/((N-1) sigma_i^2), sigma_i its noisiest channel.
    assert capped[0] == pytest.approx(0.9 * 10 / (9 * 1.2**2))
    assert capped[5] == 6.0
    usc = get_scenario("unknown_sigma")
    est = SafetyLayer(ConstantGain(usc, 16.0), usc)
    assert est.sigma_mode == "estimate"
    ab = AgentBatch(usc.replace(action_mode="gain"), 2)
    ab.reset(np.arange(2), [seeding.np_random(s)[0] for s in range(2)])
    with pytest.raises(ValueError, match="measurements"):
        est.project(np.full((2, 1), 16.0), _ctx(2))
    est.reset(2)
    out = est.project(np.full((2, 1), 16.0), _ctx(2, ab.engine.measurements))
    assert np.all(out <= 16.0) and np.all(out >= usc.gain_range[0])


def test_bad_input():
    sc = get_scenario("ring10")
    with pytest.raises(TypeError, match="Policy"):
        SafetyLayer(object(), sc)
    with pytest.raises(ValueError, match="margin"):
        SafetyLayer(ConstantGain(sc, 1.0), sc, margin=1.5)
    with pytest.raises(ValueError, match="sigma"):
        SafetyLayer(ConstantGain(sc, 1.0), sc, sigma="oracle")


def test_verdict_cache_is_bounded_and_never_loses_the_entry_it_reads(monkeypatch):
    # More distinct gain vectors than the cache holds: each verdict must still be read back
    # (a cache cleared after the store lost the key it had just written and raised KeyError).
    import agents.safety as safety

    monkeypatch.setattr(safety, "_CACHE_SIZE", 3)
    sc = get_scenario("hetero_ring10")
    net = sc.build_network()
    eng = MomentEngine(net, sc.build_noise(net), 1)
    layer = SafetyLayer(AgentGains(sc, np.full(10, 1.0)), sc, multi_agent=True, exact="frozen")
    gains = np.linspace(0.5, 8.0, 12)[:, None] * np.ones((1, 10))
    safe = layer.project(gains)
    assert len(layer._cache) <= 3
    for row in safe:
        assert eng.stability(eng.gains(row)).stable


def test_common_gain_projection_is_the_closed_form_interval():
    sc = get_scenario("ring10", gain_high=20.0)
    net = sc.build_network()
    k_c = ms_gain_threshold(net, sc.build_noise(net))
    layer = SafetyLayer(ConstantGain(sc, 8.0), sc, margin=0.8, exact="frozen")
    k = np.linspace(0.1, 20.0, 5000)[:, None]
    safe = layer.project(k)
    np.testing.assert_array_equal(safe[k < k_c], k[k < k_c])
    np.testing.assert_allclose(safe[k >= k_c], 0.8 * k_c, rtol=1e-9)
    assert layer.common_threshold == pytest.approx(k_c, rel=1e-9)
