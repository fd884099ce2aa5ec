"""Fuzz tests: random scenario files, env actions and CLI arguments (simulate, evaluate).

Every input either raises one of the documented error types (``ValueError``,
``TypeError``; ``gymnasium.error.ResetNeeded`` never arises here) with a
message that names the offending field or argument, or runs and produces
finite outputs.  Bounded example counts, derandomised (reproducible in CI).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from consensus_env.envs.gain_tuning import GainTuningEnv
from consensus_env.scenario.spec import Scenario

# Derandomised in CI through the "ci" profile (tests/conftest.py); random locally.
FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

weird_floats = st.sampled_from(
    [0.0, -1.0, 1e-300, 1e-200, 1e300, 1e308, math.inf, -math.inf, math.nan, 0.5, 2.0, 1e6]
)
weird = st.one_of(
    weird_floats,
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-5, 50),
    st.booleans(),
    st.none(),
    st.sampled_from(["", "1.0e308", "ring", "abc", "1e-1", "../x"]),
    st.lists(st.integers(-2, 12), max_size=4),
)

FIELD_VALUES = {
    "name": st.one_of(st.text(max_size=8), st.integers()),
    "graph": st.sampled_from(
        ["ring", "path", "star", "complete", "grid", "torus", "adjacency", 3]
    ),
    "graph_params": st.one_of(
        st.fixed_dictionaries({"num_agents": st.integers(-1, 12)}),
        st.just({"rows": 2, "cols": 3}),
        weird,
    ),
    "sigma": weird,
    "sigma_range": st.one_of(st.none(), st.tuples(weird_floats, weird_floats), weird),
    "noise": st.sampled_from(["homogeneous", "channel", "matrix", "log_quantizer", "bad"]),
    "sigma_links": st.one_of(st.just([[0, 1, 0.4]]), st.just([[0.5, 1, 0.4]]), weird),
    "coupling": st.sampled_from(["independent", "symmetric", "other"]),
    "state_dim": st.one_of(st.integers(-1, 3), weird),
    "horizon": weird,
    "control_interval": weird,
    "substeps": st.one_of(st.integers(-1, 6), weird),
    "gain_low": weird,
    "gain_high": weird,
    "gain_mapping": st.sampled_from(["linear", "log", "cubic"]),
    "reward": st.sampled_from(["ms", "log", "exp"]),
    "reward_clip": st.one_of(st.none(), weird),
    "drift_weight": weird,
    "effort_weight": weird,
    "divergence_threshold": weird,
    "init_scale": weird,
    "adjacency": st.one_of(st.none(), st.just([[0, 1], [1, 0]]), weird),
    "bogus_key": weird,
}

scenario_dicts = st.dictionaries(
    st.sampled_from(sorted(FIELD_VALUES)), st.just(None), max_size=5
).flatmap(lambda keys: st.fixed_dictionaries({k: FIELD_VALUES[k] for k in keys}))


def _names_a_field(message: str, keys: list[str]) -> bool:
    return any(k in message for k in keys) or "scenario" in message or "graph" in message


def _small(sc: Scenario) -> bool:
    return sc.num_agents <= 40 and sc.max_steps <= 10_000 and sc.substeps <= 50


@FUZZ
@given(data=scenario_dicts, seed=st.integers(0, 2**16))
def test_scenario_fields_fail_clearly_or_run_finite(data: dict, seed: int) -> None:
    try:
        sc = Scenario.from_dict({"preset": "ring10", **data})
        if not _small(sc):
            return
        env = GainTuningEnv(sc)
    except (ValueError, TypeError) as exc:
        assert _names_a_field(str(exc), list(data)), (data, str(exc))
        return
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        assert np.all(np.isfinite(obs))
        obs, r, term, trunc, _ = env.step(env.action_space.sample() * 0 + rng.uniform(-1, 1))
        assert math.isfinite(r)
        if term or trunc:
            break


actions = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), max_size=5),
    st.lists(st.lists(st.floats(-2, 2), min_size=1, max_size=3), min_size=1, max_size=3),
    st.none(),
    st.text(max_size=3),
    st.complex_numbers(max_magnitude=2),
)


@FUZZ
@given(action=actions, mode=st.sampled_from(["scalar", "matrix", "gain"]))
def test_env_actions_fail_clearly_or_step_finite(action, mode: str) -> None:
    env = GainTuningEnv("ring10", action_mode=mode, state_dim=2, horizon=1.0, gain_high=1e12)
    env.reset(seed=0)
    try:
        obs, r, *_ = env.step(action)
    except (ValueError, TypeError) as exc:
        assert "action" in str(exc), str(exc)
        return
    assert np.all(np.isfinite(obs)) and math.isfinite(r)


cli_values = {
    "--paths": st.sampled_from(["1", "4", "0", "-3", "x", "1e3", "2.5"]),
    "--horizon": st.sampled_from(["0.2", "1", "0", "-1", "inf", "nan", "1e308", "abc"]),
    "--dt": st.sampled_from(["0.05", "0.5", "5", "0", "-1", "nan", "1e-9"]),
    "--sigma": st.sampled_from(["0.5", "0", "-1", "1e200", "nan", "x"]),
    "--gain": st.sampled_from(["1", "0", "-5", "1e9", "nan", "inf", "x"]),
    "--scenario": st.sampled_from(["ring10", "hetero_ring10", "nope", "missing.yaml", "c"]),
}


@FUZZ
@given(
    args=st.dictionaries(st.sampled_from(sorted(cli_values)), st.just(None), max_size=4).flatmap(
        lambda keys: st.fixed_dictionaries({k: cli_values[k] for k in keys})
    )
)
def test_cli_arguments_fail_clearly_or_write_finite_results(
    args: dict, tmp_path_factory: pytest.TempPathFactory, capsys
) -> None:
    from training.cli import main

    out = tmp_path_factory.mktemp("sim") / "out"
    argv = ["simulate", "--out", str(out)]
    if "--paths" not in args:
        argv += ["--paths", "4"]
    if "--horizon" not in args:
        argv += ["--horizon", "0.2"]
    for k, v in args.items():
        argv += [f"{k}={v}"]
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse: the message names the argument
        assert exc.code == 2
        err = capsys.readouterr().err
        assert any(k in err for k in args), (argv, err)
        return
    captured = capsys.readouterr()
    assert rc in (0, 2), (argv, captured.err)
    if rc == 2:
        assert "error:" in captured.err
        assert not out.exists() or not any(p.name == "summary.json" for p in out.iterdir())
        return
    summary = json.loads(
        (out / "summary.json").read_text(),
        parse_constant=lambda t: pytest.fail(f"non-standard JSON {t}"),
    )
    for key in ("msd_final_relative", "gain", "k_star"):
        assert summary[key] is None or isinstance(summary[key], float | int | str)


def test_fuzz_inputs_reach_both_outcomes(tmp_path: Path) -> None:
    """The strategies above produce valid inputs too (so the finite checks run)."""
    sc = Scenario.from_dict({"preset": "ring10", "sigma": 0.5, "horizon": 1.0})
    assert _small(sc)
    with pytest.raises(ValueError, match="sigma"):
        Scenario.from_dict({"preset": "ring10", "sigma": math.nan})


eval_values = {
    "--policies": st.lists(
        st.sampled_from(
            [
                "k_star",
                "small_gain",
                "fixed:1",
                "fixed:-5",
                "fixed:x",
                "fixed:1e99",
                "model:missing.zip",
                "bogus",
                "oracle",
            ]
        ),
        min_size=1,
        max_size=3,
        unique=True,
    ),
    "--episodes": st.sampled_from(["1", "2", "0", "-1", "x"]),
    "--epsilon": st.sampled_from(["0.01", "0", "-1", "nan", "inf"]),
    "--scenario": st.sampled_from(["ring10", "unknown_sigma", "nope", "d"]),
}


@settings(FUZZ, max_examples=25)
@given(
    args=st.dictionaries(st.sampled_from(sorted(eval_values)), st.just(None), max_size=3).flatmap(
        lambda keys: st.fixed_dictionaries({k: eval_values[k] for k in keys})
    )
)
def test_evaluate_arguments_fail_clearly_or_write_strict_json(
    args: dict, tmp_path_factory: pytest.TempPathFactory, capsys
) -> None:
    from training.cli import main

    out = tmp_path_factory.mktemp("ev") / "out"
    argv = ["evaluate", "--out", str(out)]
    if "--episodes" not in args:
        argv += ["--episodes", "2"]
    for k, v in args.items():
        argv += [k, *v] if isinstance(v, list) else [f"{k}={v}"]
    try:
        rc = main(argv)
    except SystemExit as exc:
        assert exc.code == 2
        assert any(k in capsys.readouterr().err for k in args)
        return
    err = capsys.readouterr().err
    assert rc in (0, 2), (argv, err)
    if rc == 2:
        assert "error:" in err and not (out / "results.json").exists()
        return
    json.loads(
        (out / "results.json").read_text(),
        parse_constant=lambda t: pytest.fail(f"non-standard JSON {t}"),
    )


# ------------------------------------------------ open-problem scenario fields
open_problem_fields = st.fixed_dictionaries(
    {},
    optional={
        "link_failure": st.one_of(
            st.fixed_dictionaries({"p": weird}, optional={"recover": weird}),
            st.just({"p": 0.7, "recover": 0.2}),
            weird,
        ),
        "leader": st.one_of(
            st.fixed_dictionaries({"agent": weird}, optional={"velocity": weird}),
            st.just({"agent": 2, "velocity": [0.3]}),
            weird,
        ),
        "delay_steps": st.one_of(st.integers(-2, 30), st.just(10**9), weird),
        "channel_law": st.one_of(
            st.fixed_dictionaries(
                {"kind": st.sampled_from(["bernoulli", "gaussian", "rayleigh"])},
                optional={"p": weird, "std": weird},
            ),
            weird,
        ),
        "substeps": st.sampled_from([1, 2, 0]),
    },
)
OPEN_FIELD_NAMES = ["link_failure", "leader", "delay_steps", "channel_law", "substeps", "sigma"]


@settings(FUZZ, max_examples=40)
@given(data=open_problem_fields, seed=st.integers(0, 2**16))
def test_open_problem_fields_fail_clearly_or_run_finite(data: dict, seed: int) -> None:
    try:
        env = GainTuningEnv(Scenario.from_dict({"preset": "ring10", "horizon": 2.0, **data}))
    except (ValueError, TypeError) as exc:
        assert any(k in str(exc) for k in [*OPEN_FIELD_NAMES, "noise"]), (data, str(exc))
        return
    obs, _ = env.reset(seed=seed)
    for a in (-1.0, 0.0, 1.0):
        obs, r, term, trunc, _ = env.step(np.array([a], np.float32))
        assert np.all(np.isfinite(obs)) and math.isfinite(r), data
        if term or trunc:
            break


# -------------------------------- options of the searches, baselines and MAPPO
option_values = st.one_of(
    weird, st.integers(-3, 8), st.sampled_from([1, 2, 4, 0.5, 3.0, (), (1,), (2.5,), "x"])
)


@settings(FUZZ, max_examples=30)
@given(
    opts=st.fixed_dictionaries(
        {},
        optional={
            "budget_seconds": option_values,
            "episodes_per_generation": option_values,
            "sigma0": option_values,
            "seed": option_values,
            "max_generations": option_values,
        },
    )
)
def test_cma_options_fail_clearly_or_run_bounded(opts: dict) -> None:
    pytest.importorskip("cmaes")
    from training.learners.cmaes import search_feedback

    kwargs = {"budget_seconds": 5.0, "episodes_per_generation": 2, "max_generations": 1, **opts}
    mg = kwargs["max_generations"]
    if mg is None or (isinstance(mg, int) and not isinstance(mg, bool) and mg > 2):
        kwargs["max_generations"] = 1  # keep runs short: the loop bound is tested below
    try:
        res = search_feedback(GainTuningEnv("ring10", horizon=1.0).scenario, **kwargs)
    except ValueError as exc:
        assert any(k in str(exc) for k in opts), (opts, str(exc))
        return
    assert 1 <= res.generations <= kwargs["max_generations"]
    assert np.all(np.isfinite(res.policy.theta))


@settings(FUZZ, max_examples=60)
@given(
    field=st.sampled_from(
        [
            *("gamma", "lmbda", "learning_rate", "clip_epsilon", "entropy_coef", "obs_scale"),
            *("hidden", "depth", "seed", "total_frames", "budget_seconds", "env_kwargs"),
        ]
    ),
    value=option_values,
)
def test_mappo_settings_fail_clearly_or_lie_in_range(field: str, value) -> None:
    from training.learners.mappo import MAPPOConfig

    cfg = MAPPOConfig(**{field: value})
    try:
        cfg.validate()
    except ValueError as exc:
        assert field in str(exc), (field, value, str(exc))
        return
    if field in ("gamma", "lmbda"):
        assert 0 <= value <= 1
    elif field in ("learning_rate", "clip_epsilon", "obs_scale"):
        assert math.isfinite(value) and value > 0
    elif field in ("hidden", "depth", "total_frames"):
        assert isinstance(value, int) and value >= 1


policy_specs = st.lists(
    st.sampled_from(
        [
            *("safe:", "fixed:", "model:", "k_star", "small_gain", "oracle", "adaptive_k_star"),
            *("1", "nan", "-1", "1e9", "x", ":", " ", "exact_agents", "K_STAR", "../x.zip"),
        ]
    ),
    min_size=1,
    max_size=3,
).map("".join)


@settings(FUZZ, max_examples=60)
@given(spec=policy_specs, scenario=st.sampled_from(["ring10", "hetero_ring10", "delay_ring10"]))
@example(spec="exact_agents", scenario="delay_ring10")  # once found in CI: an unnamed policy
def test_policy_strings_fail_clearly_or_build_a_policy(spec: str, scenario: str) -> None:
    from consensus_env.scenario.spec import get_scenario
    from training.cli import _policy_from_spec

    try:
        policy = _policy_from_spec(spec, get_scenario(scenario))
    except (ValueError, TypeError, FileNotFoundError) as exc:
        msg = str(exc)
        assert any(k in msg for k in ("policy", "gain", "model", "safety", "noise")), (spec, msg)
        return
    assert isinstance(policy.name, str) and policy.name


def test_ci_runs_hypothesis_derandomised() -> None:
    import os

    ci = os.environ.get("CI", "").lower() in ("1", "true")
    assert settings.default.derandomize is ci and FUZZ.derandomize is ci


# --- the refactored surfaces: settings refused before any work, naming the argument


@pytest.mark.parametrize(
    ("settings_", "error", "word"),
    [
        ({"budget": math.nan}, ValueError, "budget"),
        ({"budget": math.inf}, ValueError, "budget"),
        ({"budget": "5"}, TypeError, "budget"),
        ({"episodes": 2.5}, TypeError, "episodes"),
        ({"episodes": "100"}, TypeError, "episodes"),
        ({"seed": -1}, ValueError, "seed"),
        ({"seed": 1.5}, TypeError, "seed"),
        ({"timesteps": 0}, ValueError, "timesteps"),
        ({"timesteps": 1e3}, TypeError, "timesteps"),
        ({"segments": 0}, ValueError, "segments"),
        ({"overwrite": "no"}, TypeError, "overwrite"),
        ({"progress_bar": 2}, TypeError, "progress_bar"),
        ({"also": "cmaes"}, TypeError, "also"),
        ({"also": ["cmaes", "cmaes"]}, ValueError, "also"),
        ({"hyperparams": "/nonexistent/ppo.yml"}, ValueError, "hyperparams"),
    ],
)
def test_compare_settings_refused_before_work(
    settings_: dict, error: type, word: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import training.compare.run as run

    def ran(*args, **kwargs):
        raise AssertionError("compare accepted bad settings")

    monkeypatch.setattr(run, "_compare_in", ran)
    with pytest.raises(error, match=word):
        run.compare("ring10", out_dir=tmp_path, **settings_)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("horizon", -1.0, ValueError),
        ("horizon", 0, ValueError),
        ("horizon", math.nan, ValueError),
        ("horizon", "10", TypeError),
        ("terminal_weight", math.nan, ValueError),
        ("consensus_weight", math.inf, ValueError),
        ("gain_penalty", -1.0, ValueError),
    ],
)
def test_cost_spec_refuses_bad_weights(field: str, value, error: type) -> None:
    from consensus_env.exact.optimise import CostSpec

    with pytest.raises(error, match=field):
        CostSpec(**{field: value})


@pytest.mark.parametrize(
    ("call", "word"),
    [
        ({"bounds": (5.0, 1.0)}, "bounds"),
        ({"bounds": (-1.0, 2.0)}, "bounds"),
        ({"bounds": (math.nan, 2.0)}, "bounds"),
        ({"bounds": 3}, "bounds"),
        ({"objective": "cost", "horizon": -1.0}, "horizon"),
    ],
)
def test_optimal_gain_options_refused(call: dict, word: str) -> None:
    from consensus_env import make_network
    from consensus_env.exact.optimal import optimal_constant_gain
    from consensus_env.model.noise import HomogeneousNoise

    net = make_network("ring", num_agents=4)
    with pytest.raises(ValueError, match=word):
        optimal_constant_gain(net, HomogeneousNoise(0.3), **call)


@pytest.mark.parametrize("segments", [0, -1, 2.5])
def test_optimal_schedule_segments_refused(segments) -> None:
    from consensus_env import make_network
    from consensus_env.exact.optimal import optimal_schedule
    from consensus_env.model.noise import HomogeneousNoise

    net = make_network("ring", num_agents=4)
    with pytest.raises(ValueError, match="segments"):
        optimal_schedule(net, HomogeneousNoise(0.3), horizon=2.0, segments=segments)


def test_learner_registry_refuses_bad_names_and_roles() -> None:
    from training.learners.registry import get_learner, learner_names

    with pytest.raises(ValueError, match="algorithm"):
        get_learner(["ppo"])
    with pytest.raises(ValueError, match="role"):
        get_learner("ppo", role="searcher")
    with pytest.raises(ValueError, match="role"):
        learner_names("searcher")


@pytest.mark.parametrize("certify", ["no", 1])
def test_cmaes_certify_must_be_bool(certify) -> None:
    from consensus_env.scenario import get_scenario
    from training.learners.cmaes import search_agent_gains

    with pytest.raises(TypeError, match="certify"):
        search_agent_gains(
            get_scenario("hetero_ring10"),
            certify=certify,
            max_generations=1,
            episodes_per_generation=2,
        )


def test_noise_kind_registry_refuses_unnamed_kinds_and_unknown_names() -> None:
    from consensus_env import make_network
    from consensus_env.model.noise import (
        NOISE_KINDS,
        HomogeneousNoise,
        NoiseKind,
        NoiseSpec,
        register_noise_kind,
    )

    body = {
        "model": lambda self, spec, network: HomogeneousNoise(0.1),
        "sigma_bar": lambda self, spec: 0.1,
    }
    before = dict(NOISE_KINDS)
    for extra in ({}, {"name": 5}, {"name": ""}):
        kind = type("Unnamed", (NoiseKind,), {**body, **extra})
        with pytest.raises(TypeError, match="name"):
            register_noise_kind(kind)
    assert NOISE_KINDS == before
    with pytest.raises(ValueError, match="bogus"):
        NoiseSpec(kind="bogus").model(lambda: make_network("ring", num_agents=4))
    with pytest.raises(TypeError, match="sigma"):
        HomogeneousNoise("a")


@pytest.mark.parametrize(
    ("rngs", "substeps", "error", "word"),
    [
        ([1, 2], 2, TypeError, "rngs"),
        (None, -1, ValueError, "substeps"),
        (None, 2.5, ValueError, "substeps"),
    ],
)
def test_episode_normals_refuses_bad_input(rngs, substeps, error: type, word: str) -> None:
    from consensus_env.envs.episode_streams import episode_normals

    rngs = rngs if rngs is not None else [np.random.default_rng(0)]
    with pytest.raises(error, match=word):
        episode_normals(rngs, substeps, 2)


@pytest.mark.parametrize("gain", ["a", {"k": 1}, b"1x"])
def test_theorem_gain_of_wrong_type_names_the_gain(gain) -> None:
    from consensus_env import make_network, theory
    from consensus_env.model.noise import HomogeneousNoise

    with pytest.raises(ValueError, match="gain must be a real number"):
        theory.theorem_3_1(make_network("ring", num_agents=4), HomogeneousNoise(0.3), gain)
