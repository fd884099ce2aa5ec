"""The adaptive rows of ``compare``: the certified adaptive k* first, the others behind the
safety layer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.adaptive_certified import CertifiedAdaptiveKStar
from agents.baselines import k_star_policy
from agents.safety import SafetyLayer
from consensus_env.scenario.spec import get_scenario, resolve_scenario
from training.compare.run import adaptive_baselines
from training.evaluate import evaluate

DOCS = Path(__file__).resolve().parents[3] / "docs"


@pytest.mark.parametrize("name", ["hetero_ring10", "hetero_star8", "unknown_sigma"])
def test_the_certified_adaptive_row_leads_the_adaptive_rows(name: str) -> None:
    rows = adaptive_baselines(get_scenario(name))
    assert isinstance(rows[0], CertifiedAdaptiveKStar)
    assert len({p.name for p in rows}) == len(rows) >= 3


def test_no_adaptive_rows_where_sigma_is_known_and_common() -> None:
    assert adaptive_baselines(get_scenario("ring10")) == []


@pytest.mark.parametrize("name", ["hetero_ring10", "hetero_star8", "unknown_sigma"])
def test_every_adaptive_row_is_certified_or_behind_the_safety_layer(name: str) -> None:
    sc = get_scenario(name)
    for p in adaptive_baselines(sc)[1:]:
        assert isinstance(p, SafetyLayer), p.name
        # certified, or named for what it is (unknown sigma: a cap at the estimate)
        assert p.certified or "heuristic" in p.name, (p.name, p.mode)


def test_the_adaptive_rows_do_not_explode_on_a_network_that_is_not_a_preset() -> None:
    """Alone, adaptive k* lost 9.1 to k* and the adaptive exact-optimal 7.8e10 here."""
    sc = resolve_scenario(DOCS / "scenarios" / "rgg12_noisy.yaml")
    rows = [k_star_policy(sc, multi_agent=True), *adaptive_baselines(sc)]
    report = evaluate(rows, sc, episodes=64, seed=900_000_000, multi_agent=True)
    ref = report.rollouts[rows[0].name].returns
    for p in rows[1:]:
        returns = report.rollouts[p.name].returns
        assert np.all(np.isfinite(returns)), p.name
        assert returns.mean() >= 1.05 * ref.mean(), (p.name, returns.mean(), ref.mean())
