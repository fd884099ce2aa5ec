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
