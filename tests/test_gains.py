"""The one gain validator: forms, messages, and the three modules that use it."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env import ConsensusSDE, HomogeneousNoise, make_network, moments, theory
from consensus_env.gains import (
    GAIN_FORMS,
    agent_gain_matrices,
    common_gain_matrix,
    common_scalar_gain,
    parse_gain,
)

N, n, B = 4, 2, 3


@pytest.mark.parametrize(
    ("gain", "gain_matrix", "batch", "form"),
    [
        (1.5, None, None, "scalar"),
        (np.arange(N), None, None, "agent"),
        (None, np.eye(n), None, "matrix"),
        (None, np.ones((N, n, n)), None, "agent_matrix"),
        (1.5, None, B, "scalar"),
        (np.ones(B), None, B, "path"),
        (np.ones((B, N)), None, B, "path_agent"),
        (None, np.ones((B, n, n)), B, "path_matrix"),
        (None, np.ones((B, N, n, n)), B, "path_agent_matrix"),
    ],
)
def test_every_form(gain, gain_matrix, batch, form) -> None:
    got, value = parse_gain(gain, gain_matrix, num_agents=N, state_dim=n, batch=batch)
    assert got == form and got in GAIN_FORMS
    assert value.dtype == np.float64


def test_bad_gains_are_rejected_with_the_argument_named() -> None:
    with pytest.raises(TypeError, match=r"exactly one.*both"):
        parse_gain(1.0, np.eye(n), num_agents=N, state_dim=n)
    with pytest.raises(TypeError, match=r"exactly one.*neither"):
        parse_gain(None, None, num_agents=N, state_dim=n)
    with pytest.raises(ValueError, match="gain must be finite"):
        parse_gain(np.nan, None, num_agents=N, state_dim=n)
    with pytest.raises(ValueError, match="gain_matrix must be finite"):
        parse_gain(None, np.full((n, n), np.inf), num_agents=N, state_dim=n)
    with pytest.raises(ValueError, match=r"per-agent shape \(N,\) = \(4,\)"):
        parse_gain(np.ones(B), None, num_agents=N, state_dim=n)
    with pytest.raises(ValueError, match=r"\(batch, N\) = \(3, 4\)"):
        parse_gain(np.ones(N), None, num_agents=N, state_dim=n, batch=B)
    with pytest.raises(ValueError, match="gain_matrix must have shape"):
        parse_gain(None, np.ones((B, n, n)), num_agents=N, state_dim=n)


def test_helpers_build_the_defining_matrices() -> None:
    k = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(agent_gain_matrices(N, n, k), k[:, None, None] * np.eye(n))
    np.testing.assert_array_equal(
        agent_gain_matrices(N, n, 2.0), np.broadcast_to(2 * np.eye(n), (N, n, n))
    )
    np.testing.assert_array_equal(common_gain_matrix(2.0, n), 2 * np.eye(n))
    assert common_scalar_gain(3 * np.eye(n), n, "T") == 3.0
    with pytest.raises(ValueError, match="T assumes K = k I_n"):
        common_scalar_gain(np.diag([1.0, 2.0]), n, "T")
    with pytest.raises(ValueError, match=r"K must be a scalar k"):
        common_gain_matrix(np.ones(n), n)


def test_simulator_moments_and_theory_share_the_validator() -> None:
    net = make_network("ring", num_agents=N)
    noise = HomogeneousNoise(0.3)
    sde = ConsensusSDE(net, noise, state_dim=1)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((B, N, 1))
    for call in (
        lambda: sde.step(x, dt=0.1, substeps=2, rngs=rng, gain=np.nan),
        lambda: moments.ms_decay_rate(net, noise, np.nan),
        lambda: theory.corollary_4_1(net, noise, np.nan),
    ):
        with pytest.raises(ValueError, match="gain must be finite"):
            call()
