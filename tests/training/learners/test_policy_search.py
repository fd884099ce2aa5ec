"""CMA-ES gain search: reproducible, inside the gain range, learns from returns only."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.scenario.spec import get_scenario
from training.learners.cmaes import search_agent_gains
from training.learners.selection import read_learning_curve

pytest.importorskip("cmaes")

FAST = dict(horizon=1.0, control_interval=0.1, substeps=5)


def test_search_is_reproducible_and_writes_its_curve(tmp_path):
    sc = get_scenario("hetero_ring10", **FAST)
    kw = dict(budget_seconds=1e9, max_generations=3, episodes_per_generation=8, seed=2)
    a = search_agent_gains(sc, out_dir=tmp_path, **kw)
    b = search_agent_gains(sc, **kw)
    np.testing.assert_array_equal(a.policy.values, b.policy.values)
    lo, hi = sc.gain_range
    assert a.policy.values.shape == (10,)
    assert np.all((a.policy.values >= lo * (1 - 1e-9)) & (a.policy.values <= hi * (1 + 1e-9)))
    assert a.generations == 3 and a.agent_steps == a.episodes * sc.max_steps * 10
    rows = read_learning_curve(a.curve_path)
    assert len(rows["timesteps"]) == 3 and np.all(np.diff(rows["timesteps"]) > 0)
    assert a.policy.open_loop  # its exact return is computable


def test_search_rejects_central_scenarios():
    with pytest.raises(ValueError, match="action_mode"):
        search_agent_gains(get_scenario("ring10", **FAST), max_generations=1)
    with pytest.raises(ValueError, match="episodes_per_generation"):
        search_agent_gains(get_scenario("hetero_ring10", **FAST), episodes_per_generation=1)


def test_feedback_search_on_a_central_scenario(tmp_path):
    from training.learners.cmaes import search

    sc = get_scenario("unknown_sigma", reward="ms", **FAST)
    kw = dict(budget_seconds=1e9, max_generations=2, episodes_per_generation=8, seed=1)
    a = search(sc, out_dir=tmp_path, **kw)
    b = search(sc, **kw)
    np.testing.assert_array_equal(a.policy.theta, b.policy.theta)
    assert not a.policy.open_loop and a.policy.theta.shape == (3,)
    assert len(read_learning_curve(a.curve_path)["timesteps"]) == 2


@pytest.mark.parametrize(
    ("also", "seed", "match"),
    [(("cmaes",), -1, "seed must be an integer >= 0"), (("cmaez",), 0, "unknown extra learner")],
)
def test_compare_refuses_a_bad_search_before_training(tmp_path, also, seed, match):
    """``compare --also cmaes`` checks the search's options before PPO trains: nothing
    is trained and nothing is written."""
    from training.compare.run import compare

    with pytest.raises(ValueError, match=match):
        compare("hetero_ring10", budget=1.0, episodes=2, seed=seed, also=also, out_dir=tmp_path)
    assert not any(tmp_path.iterdir())


def test_search_under_the_certificate_and_selection_on_fresh_episodes():
    """``certify``: the result lies in the closed-loop certified set (the layer's);
    ``select_episodes``: the result is the (projected) CMA-ES mean or k*, whichever the
    fresh episodes favour;
    the default search is unchanged by the new options' defaults."""
    from agents.baselines import k_star_policy
    from agents.certificate import ClosedLoopCertificate

    sc = get_scenario("hetero_ring10", **FAST)
    kw = dict(budget_seconds=1e9, max_generations=1, episodes_per_generation=4, seed=1)
    plain = search_agent_gains(sc, **kw)
    same = search_agent_gains(sc, start="range", select_episodes=0, certify=False, **kw)
    np.testing.assert_array_equal(plain.policy.values, same.policy.values)
    cert = ClosedLoopCertificate.for_scenario(sc, per_agent=True)
    found = search_agent_gains(sc, certify=True, **kw)  # candidates projected too
    assert cert.contains(found.policy.values[None])[0]
    picked = search_agent_gains(sc, certify=True, select_episodes=8, **kw)
    k = cert.project(np.full((1, 10), k_star_policy(sc).gain))[0]
    assert np.array_equal(picked.policy.values, found.policy.values) or np.array_equal(
        picked.policy.values, k
    )
    assert picked.episodes == found.episodes + 16
    with pytest.raises(ValueError, match="select_episodes"):
        search_agent_gains(sc, select_episodes=-1, **kw)
    with pytest.raises(ValueError, match="start"):
        search_agent_gains(sc, start="middle", **kw)


def test_first_safe_guards_the_tail_only_when_asked():
    """A candidate that wins in the mean with a worse CVaR95 than k* is kept without the
    tail guard and skipped with it; the next candidate that wins in both is kept."""
    from training.learners.cmaes import first_safe

    ref = np.full(100, -2.0)
    heavy = np.full(100, -1.0)
    heavy[:5] = -10.0  # mean -1.45 > -2, CVaR95 -10 < -2
    light = np.full(100, -1.8)  # mean and tail both better
    worse = np.full(100, -3.0)
    assert first_safe([heavy, light], ref, tail=False) == 0
    assert first_safe([heavy, light], ref, tail=True) == 1
    assert first_safe([heavy, worse], ref, tail=True) is None
    assert first_safe([worse], ref, tail=False) is None


def test_tail_aware_selection_picks_the_mean_a_blend_or_kstar():
    """``select_tail``: the result is the projected CMA-ES mean, one of its log-gain blends
    toward k*, or k*; it needs ``select_episodes``."""
    from agents.baselines import k_star_policy
    from training.learners.cmaes import TAIL_BLENDS

    sc = get_scenario("hetero_ring10", **FAST)
    kw = dict(budget_seconds=1e9, max_generations=1, episodes_per_generation=4, seed=1)
    found = search_agent_gains(sc, **kw)
    picked = search_agent_gains(sc, select_episodes=8, select_tail=True, **kw)
    z, z_k = np.log(found.policy.values), np.log(k_star_policy(sc).gain)
    allowed = [z, *(w * z + (1 - w) * z_k for w in TAIL_BLENDS), np.full(10, z_k)]
    assert any(np.allclose(np.log(picked.policy.values), a, rtol=1e-12) for a in allowed)
    assert found.episodes + 16 <= picked.episodes <= found.episodes + 8 * (2 + len(TAIL_BLENDS))
    with pytest.raises(ValueError, match="select_episodes"):
        search_agent_gains(sc, select_tail=True, **kw)
    with pytest.raises(TypeError, match="select_tail"):
        search_agent_gains(sc, select_episodes=8, select_tail="yes", **kw)
