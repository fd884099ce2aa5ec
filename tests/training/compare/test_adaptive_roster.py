"""The adaptive rows of ``compare``: the certified adaptive k* first, where it applies."""

from __future__ import annotations

import pytest

from agents.adaptive_certified import CertifiedAdaptiveKStar
from consensus_env.scenario.spec import get_scenario
from training.compare.run import adaptive_baselines


@pytest.mark.parametrize("name", ["hetero_ring10", "hetero_star8", "unknown_sigma"])
def test_the_certified_adaptive_row_leads_the_adaptive_rows(name: str) -> None:
    rows = adaptive_baselines(get_scenario(name))
    assert isinstance(rows[0], CertifiedAdaptiveKStar)
    assert len({p.name for p in rows}) == len(rows) >= 3


def test_no_adaptive_rows_where_sigma_is_known_and_common() -> None:
    assert adaptive_baselines(get_scenario("ring10")) == []
