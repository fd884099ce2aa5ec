"""Options of the adaptive baselines, the safety layer, the CMA-ES searches, MAPPO,
sweeps, ``evaluate --policies`` and the open-problem scenario fields: each bad
value is refused with a message naming it (these were accepted silently, ran
forever or failed with a library's bare message)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_env.scenario.spec import get_scenario

RING = get_scenario("ring10")


# -------------------------------------------------------------- CMA-ES search
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"budget_seconds": math.nan}, "budget_seconds must be a number > 0"),  # never stopped
        ({"budget_seconds": -1.0}, "budget_seconds must be a number > 0"),  # ran 1 generation
        ({"budget_seconds": math.inf}, "budget_seconds=inf needs max_generations"),
        ({"max_generations": 0}, "max_generations must be an integer >= 1"),  # ran 1
        ({"max_generations": 1.5}, "max_generations must be an integer >= 1"),  # ran 2
        ({"sigma0": 0.0}, "sigma0 must be a finite number > 0"),  # cmaes: bare assert
        ({"sigma0": math.nan}, "sigma0 must be a finite number > 0"),
        ({"seed": 1.7}, "seed must be an integer >= 0"),  # was int(1.7) = 1
        ({"seed": None}, "seed must be an integer >= 0"),
        ({"episodes_per_generation": 1}, "episodes_per_generation must be an integer >= 2"),
        ({"episodes_per_generation": 2.5}, "episodes_per_generation must be an integer"),
    ],
)
@pytest.mark.parametrize("which", ["feedback", "agents"])
def test_cma_options_are_checked_before_the_search(which: str, kwargs: dict, message: str) -> None:
    pytest.importorskip("cmaes")
    from training.learners.cmaes import search_agent_gains, search_feedback

    if which == "agents":
        fn, sc = search_agent_gains, get_scenario("hetero_ring10", horizon=1.0)
    else:
        fn, sc = search_feedback, get_scenario("ring10", horizon=1.0)
    opts = {"episodes_per_generation": 4, "max_generations": None, "budget_seconds": 1.0}
    with pytest.raises(ValueError, match=message):
        fn(sc, **{**opts, **kwargs})


def test_cma_population_is_an_integer_of_at_least_two() -> None:
    pytest.importorskip("cmaes")
    from training.learners.cmaes import search_agent_gains

    sc = get_scenario("hetero_ring10", horizon=1.0)
    for pop in (1, 3, 4.5, True):  # below 4: cmaes divides by zero
        with pytest.raises(ValueError, match="population must be an integer >= 4"):
            search_agent_gains(sc, population=pop, episodes_per_generation=4, max_generations=1)
    res = search_agent_gains(sc, population=4, episodes_per_generation=4, max_generations=2)
    assert res.generations == 2 and res.episodes == 2 * 4 * (4 + 1)


# ------------------------------------------------------ adaptive and safety layer
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"min_units": 2.7}, "min_units must be an integer >= 1"),  # was int(2.7)
        ({"min_units": -5}, "min_units must be an integer >= 1"),
        ({"min_units": "ten"}, "min_units must be an integer >= 1"),
    ],
)
def test_adaptive_k_star_options(kwargs: dict, message: str) -> None:
    from agents.adaptive import AdaptiveKStar

    with pytest.raises(ValueError, match=message):
        AdaptiveKStar(RING, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"refresh_steps": 5}, "refresh_steps must be a tuple of integers"),
        ({"refresh_steps": (2.5,)}, "refresh_steps must be a tuple of integers"),
        ({"refresh_steps": (-1,)}, "refresh_steps must be a tuple of integers >= 0"),
        ({"table_size": 1}, "table_size must be an integer >= 2"),
        ({"maxiter": 0}, "maxiter must be an integer >= 1"),
    ],
)
def test_adaptive_exact_options(kwargs: dict, message: str) -> None:
    from agents.adaptive import AdaptiveExact

    with pytest.raises(ValueError, match=message):
        AdaptiveExact(RING, **kwargs)


def test_noise_estimator_options() -> None:
    from agents.adaptive import NoiseEstimator

    net = RING.build_network()
    with pytest.raises(ValueError, match="control_interval must be finite and > 0"):
        NoiseEstimator(net, math.inf)
    with pytest.raises(ValueError, match="forgetting must be in"):
        NoiseEstimator(net, 0.5, forgetting="1")


def test_safety_layer_options_and_unmodelled_scenarios() -> None:
    from agents import baselines as b
    from agents.safety import SafetyLayer

    k = b.k_star_policy(RING)
    with pytest.raises(ValueError, match="margin must be in"):
        SafetyLayer(k, RING, margin=True)
    with pytest.raises(ValueError, match="exact_limit must be an integer >= 0"):
        SafetyLayer(k, RING, exact_limit="400")
    with pytest.raises(ValueError, match="multi_agent=True, the safety layer multi_agent=False"):
        SafetyLayer(b.exact_optimal_agent_gains(get_scenario("hetero_ring10")), RING)
    # delay_ring10: k* passes the undelayed certificate but is m.s. unstable with the
    # delay; the layer certifies the delayed chain itself and plays a gain below 1.43.
    sc = get_scenario("delay_ring10")
    layer = SafetyLayer(b.k_star_policy(sc), sc)
    assert layer.mode == "certificate" and layer.project(np.array([[2.22]]))[0, 0] < 1.43
    sc = get_scenario("fading_ring10")
    with pytest.raises(ValueError, match=r"channel_law=.*does not cover"):
        SafetyLayer(b.k_star_policy(sc), sc)
    # Homogeneous noise keeps the threshold under link failures: accepted.
    sc = get_scenario("link_failure_ring10")
    SafetyLayer(b.k_star_policy(sc), sc)


# ------------------------------------------------------------------ evaluate
def test_a_per_agent_policy_on_a_central_scenario_is_named(tmp_path, capsys) -> None:
    from training.cli import main

    rc = main(
        ["evaluate", "--policies", "exact_agents", "--episodes", "2", "--out", str(tmp_path)]
    )
    err = capsys.readouterr().err
    assert rc == 2
    assert "policy 'exact-optimal per-agent' acts on the per-agent env" in err
    assert "scenario 'ring10' is central" in err


# ------------------------------------------------------------------ MAPPO
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("gamma", 2.0),
        ("gamma", math.nan),
        ("lmbda", -1.0),
        ("learning_rate", -1e-3),
        ("learning_rate", "3e-4"),
        ("clip_epsilon", 0.0),
        ("entropy_coef", math.nan),
        ("obs_scale", 0.0),
        ("hidden", 0),
        ("depth", 0),
        ("seed", "0"),
        ("env_kwargs", [1]),
    ],
)
def test_mappo_settings_are_checked(field: str, value) -> None:
    from training.learners.mappo import MAPPOConfig

    MAPPOConfig().validate()  # the defaults pass
    with pytest.raises(ValueError, match=f"{field} must be"):
        MAPPOConfig(**{field: value}).validate()


# ------------------------------------------------------------------ sweeps
@pytest.mark.parametrize("num_cpus", [0, -2, 1.5, True])
def test_sweep_num_cpus(tmp_path, num_cpus) -> None:
    from training.sweeps.run import run_sweep
    from training.sweeps.spec import parse_sweep

    spec = parse_sweep({"defaults": {"kind": "montecarlo"}, "grid": {"sigma": [0.3]}})
    with pytest.raises(ValueError, match="num_cpus must be an integer >= 1"):
        run_sweep(spec, tmp_path / "o", executor="serial", num_cpus=num_cpus)
    assert not (tmp_path / "o").exists()


def test_sweep_search_seed(tmp_path) -> None:
    from training.sweeps.run import run_sweep
    from training.sweeps.spec import parse_sweep

    pytest.importorskip("ray.tune")
    spec = parse_sweep({"defaults": {"kind": "montecarlo"}, "grid": {"sigma": [0.3, 0.5]}})
    for seed in ("x", -1, 1.5):
        with pytest.raises(ValueError, match=r"seed \(--search-seed\) must be an integer"):
            run_sweep(spec, tmp_path / "o", search="optuna", metric="m", mode="min", seed=seed)
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------ open-problem fields
def test_open_problem_fields() -> None:
    with pytest.raises(ValueError, match=r"'leader\.velocity': expected a finite number"):
        get_scenario("leader_ring10", leader={"agent": 0, "velocity": "fast"})
    # A delay longer than the episode only costs memory (10^7 states per episode hung).
    sc = get_scenario("delay_ring10")
    steps = sc.max_steps * sc.substeps
    with pytest.raises(ValueError, match=f"'delay_steps': expected at most .* = {steps}"):
        get_scenario("delay_ring10", delay_steps=10**7)
    assert get_scenario("delay_ring10", delay_steps=steps).delay_steps == steps
    assert np.isfinite(steps)
    # Link failures need channel weights, which the numba kernel lacks: refused at once.
    from consensus_env.envs.gain_tuning import GainTuningEnv

    with pytest.raises(ValueError, match="link_failure, which backend='numba' does not apply"):
        GainTuningEnv("link_failure_ring10", backend="numba")
