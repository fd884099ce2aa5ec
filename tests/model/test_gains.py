"""The one gain validator: forms, messages, and the three modules that use it."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env import ConsensusSDE, HomogeneousNoise, make_network, theory
from consensus_env.exact import dense as moments
from consensus_env.model.gains import (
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


def test_one_shape_rule_when_batch_equals_num_agents() -> None:
    """(N,) is per agent without a batch axis; with batch == N it is refused, and the
    broadcast spellings (batch, 1) / (1, N) mean per path / per agent everywhere."""
    from consensus_env.sim.dynamics import simulate
    from consensus_env.sim.lyapunov import sample_lyapunov_exponent

    net, noise = make_network("ring", num_agents=5), HomogeneousNoise(0.3)
    sde = ConsensusSDE(net, noise, 1)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((5, 5, 1))
    z = sde.draw_normals(np.random.default_rng(1), 5, 3)
    k = np.linspace(0.2, 1.0, 5)
    for kwargs in ({"gain": k}, {"gain_matrix": k[:, None, None]}):
        with pytest.raises(ValueError, match=r"ambiguous with batch = N = 5.*\(5, 1"):
            sde.integrate(x, 0.2, z, **kwargs)
        with pytest.raises(ValueError, match=r"ambiguous with paths = N = 5.*\(5, 1"):
            simulate(net, noise, paths=5, horizon=0.1, dt=0.05, **kwargs)
    per_path = sde.integrate(x, 0.2, z, gain=k[:, None]).state
    per_agent = sde.integrate(x, 0.2, z, gain=k[None, :]).state
    np.testing.assert_array_equal(
        per_path, sde.integrate(x, 0.2, z, gain=np.tile(k, (5, 1)).T).state
    )
    np.testing.assert_array_equal(
        per_agent, sde.integrate(x, 0.2, z, gain=np.tile(k, (5, 1))).state
    )
    assert not np.allclose(per_path, per_agent)
    mats = sde.integrate(x, 0.2, z, gain_matrix=k[None, :, None, None]).state
    np.testing.assert_allclose(mats, per_agent, rtol=1e-13)
    mats = sde.integrate(x, 0.2, z, gain_matrix=k[:, None, None, None]).state
    np.testing.assert_allclose(mats, per_path, rtol=1e-13)
    # simulate: (1, N) is per agent for every path, like lyapunov's (N,).
    a = simulate(net, noise, k[None], paths=5, horizon=0.1, dt=0.05, seed=3)
    b = simulate(net, noise, np.tile(k, (5, 1)), paths=5, horizon=0.1, dt=0.05, seed=3)
    np.testing.assert_array_equal(a.msd, b.msd)
    c = simulate(net, noise, k[:, None], paths=5, horizon=0.1, dt=0.05, seed=3)
    d = simulate(net, noise, np.tile(k, (5, 1)).T, paths=5, horizon=0.1, dt=0.05, seed=3)
    np.testing.assert_array_equal(c.msd, d.msd)
    # lyapunov (no batch axis): (N,) per agent, whatever the number of paths.
    kw = {"paths": 5, "horizon": 2.0, "dt": 0.05, "interval": 0.5, "check_step": False}
    lam = sample_lyapunov_exponent(net, noise, k, **kw).exponent
    same = sample_lyapunov_exponent(net, noise, gain_matrix=k[:, None, None], **kw).exponent
    assert lam == pytest.approx(same, rel=1e-12)
    with pytest.raises(ValueError, match=r"per-agent shape \(N,\) = \(5,\), found \(4,\)"):
        sample_lyapunov_exponent(net, noise, k[:4], **kw)


def test_env_batch_of_num_agents_episodes_reads_gains_per_episode() -> None:
    """B == N episodes: a (B,) common gain per episode is not read per agent."""
    from consensus_env.envs.vector import GainTuningVectorEnv

    venv = GainTuningVectorEnv(10, "ring10", horizon=0.5)
    venv.reset(seed=0)
    a = np.linspace(-1, 1, 10, dtype=np.float32)[:, None]
    _, r, *_ = venv.step(a)
    for b in (0, 9):
        single = GainTuningVectorEnv(1, "ring10", horizon=0.5)
        single.reset(seed=b)
        _, r1, *_ = single.step(a[b : b + 1])
        assert r1[0] == r[b]
