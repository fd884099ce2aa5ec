"""The one base of the open-problem models (consensus_env.open_problems.base)."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.model.network import make_network
from consensus_env.model.noise import HomogeneousNoise
from consensus_env.open_problems.base import OpenProblemModel, check_positive, disagreement_sq
from consensus_env.open_problems.delay import DelayedConsensus
from consensus_env.open_problems.discrete import DiscreteConsensus
from consensus_env.open_problems.laws import BernoulliFading
from consensus_env.open_problems.leader import LeaderTracking
from consensus_env.open_problems.link_failure import LinkFailures


def _models() -> list[OpenProblemModel]:
    ring, noise = make_network("ring", num_agents=5), HomogeneousNoise(0.5)
    return [
        DelayedConsensus(ring, noise, 1, state_dim=2),
        DiscreteConsensus(ring, BernoulliFading(0.6), state_dim=2),
        LeaderTracking(ring, noise, 1, state_dim=2),
        LinkFailures(ring, noise, 0.7, state_dim=2),
    ]


def test_every_model_is_on_the_base() -> None:
    for m in _models():
        assert isinstance(m, OpenProblemModel)
        assert (m.n, m.network.num_agents) == (2, 5)


def test_initial_states_are_the_first_draws_of_the_seed() -> None:
    for m in _models():
        rng, _sde, x = m._start(7, None, 3)
        ref = np.random.default_rng(3)
        np.testing.assert_array_equal(x, ref.standard_normal((7, 5, 2)))
        assert rng.random() == ref.random()
        x0 = np.arange(10.0).reshape(5, 2)
        _rng, _sde, x = m._start(3, x0, 3)
        np.testing.assert_array_equal(x, np.broadcast_to(x0, (3, 5, 2)))


def test_initial_disagreement_is_the_moment_in_the_basis() -> None:
    m = _models()[0]
    x0 = np.random.default_rng(1).standard_normal((5, 2))
    p0 = m.initial_disagreement(x0)
    # the trace is ||delta0||^2, computed without the basis
    assert np.trace(p0) == pytest.approx(((x0 - x0.mean(axis=0)) ** 2).sum(), rel=1e-12)
    np.testing.assert_array_equal(m.initial_disagreement(), np.eye(8))


def test_disagreement_sq_against_pairwise_differences() -> None:
    x = np.random.default_rng(2).standard_normal((4, 6, 3))
    diffs = x[:, :, None, :] - x[:, None, :, :]
    pairwise = (diffs**2).sum(axis=(1, 2, 3)) / (2 * 6)
    np.testing.assert_allclose(disagreement_sq(x), pairwise, rtol=1e-12)


@pytest.mark.parametrize("bad", [0, -1.0, float("inf"), float("nan"), "1", None])
def test_check_positive_names_the_argument(bad: object) -> None:
    with pytest.raises(ValueError, match="h must be a finite number > 0"):
        check_positive("h", bad)
    assert check_positive("h", 2) == 2.0


def test_spectral_radius_is_reproducible() -> None:
    """ARPACK starts from a seeded vector: the same operator gives the same bits."""
    import scipy.sparse.linalg as spla

    from consensus_env.open_problems.operators import spectral_radius

    a = np.random.default_rng(4).random((300, 300))
    op = spla.LinearOperator(a.shape, matvec=lambda v: a @ v, dtype=np.float64)
    first = spectral_radius(op)
    assert all(spectral_radius(op) == first for _ in range(3))
    assert first == pytest.approx(np.max(np.abs(np.linalg.eigvals(a))), rel=1e-10)
