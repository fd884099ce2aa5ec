"""Leader tracking: exact tracking-error moments vs Monte Carlo, closed form, bad input."""

import numpy as np
import pytest

from consensus_env.model.network import make_network
from consensus_env.model.noise import ChannelNoise, HomogeneousNoise
from consensus_env.open_problems.leader import LeaderTracking

RING = make_network("ring", num_agents=6)


@pytest.mark.parametrize("velocity", [0.0, 0.8])
def test_em_recursion_matches_monte_carlo(velocity):
    lt = LeaderTracking(RING, HomogeneousNoise(0.6), leader=2, velocity=velocity)
    run = lt.simulate(1.5, horizon=3.0, dt=0.02, paths=6000, record_every=30, seed=3)
    exact = lt.em_error(1.5, 0.02, 150)[::30]
    z = (run.mse - exact) / run.mse_se
    assert np.all(np.abs(z[1:]) < 4.5), z


def test_em_recursion_converges_to_continuous_time():
    lt = LeaderTracking(RING, HomogeneousNoise(0.6), leader=0, velocity=0.5)
    exact = lt.error(1.0, [2.0])[0]
    errs = [abs(lt.em_error(1.0, h, round(2.0 / h))[-1] - exact) for h in (0.04, 0.02, 0.01)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[1] / errs[2] == pytest.approx(2.0, rel=0.15)  # first order in h


@pytest.mark.parametrize("coupling", ["independent", "symmetric"])
def test_star_led_by_its_centre_has_threshold_two_over_sigma_squared(coupling):
    lt = LeaderTracking(make_network("star", num_agents=5), HomogeneousNoise(0.5, coupling), 0)
    assert lt.threshold() == pytest.approx(8.0, rel=1e-8)


def test_steady_state_of_a_ramp_is_the_long_run_limit():
    lt = LeaderTracking(RING, HomogeneousNoise(0.4), leader=1, velocity=0.3)
    k = 1.2
    assert lt.error(k, [200.0])[0] == pytest.approx(lt.steady_state_error(k), rel=1e-6)
    assert LeaderTracking(RING, HomogeneousNoise(0.4), 1).steady_state_error(k) == 0.0
    assert lt.steady_state_error(1.01 * lt.threshold()) == np.inf


def test_heterogeneous_channels_and_threshold_boundary():
    sig = np.linspace(0.2, 0.9, RING.num_channels)
    lt = LeaderTracking(RING, ChannelNoise(sig), leader=4)
    kc = lt.threshold()
    assert lt.abscissa(0.99 * kc) < 0 < lt.abscissa(1.01 * kc)


@pytest.mark.parametrize("leader", [-1, 6, 10])
def test_leader_must_be_an_agent(leader):
    with pytest.raises(ValueError, match="leader must be an agent"):
        LeaderTracking(RING, HomogeneousNoise(0.5), leader)


def test_leader_type_is_checked():
    with pytest.raises(TypeError, match="leader"):
        LeaderTracking(RING, HomogeneousNoise(0.5), 1.5)
