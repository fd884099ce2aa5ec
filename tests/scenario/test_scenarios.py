"""Scenario resolution and config rejection at the environment boundary."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import consensus_env  # noqa: F401
from consensus_env.envs.gain_tuning import make_scenario
from consensus_env.envs.registration import GAIN_TUNING_ID
from consensus_env.scenario.spec import PRESETS, Scenario


def test_presets_build_envs() -> None:
    for name in PRESETS:
        env = gym.make(GAIN_TUNING_ID, scenario=name)
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs), name


def test_scenario_forms_agree(tmp_path: Path) -> None:
    base = make_scenario("ring10", sigma=0.3)
    assert make_scenario(Scenario(name="ring10", sigma=0.3)) == base
    assert make_scenario({"preset": "ring10", "sigma": 0.3}) == base
    assert make_scenario({"preset": "ring10"}, sigma=0.3) == base
    path = tmp_path / "s.json"
    path.write_text(json.dumps(base.to_dict()))
    assert make_scenario(path) == base
    assert make_scenario(str(path), horizon=2.0) == base.replace(horizon=2.0)
    yml = tmp_path / "s.yaml"
    yml.write_text("preset: unknown_sigma\nsigma_range: [0.3, 0.6]\n")
    assert make_scenario(yml).sigma_range == (0.3, 0.6)
    env = gym.make(GAIN_TUNING_ID, scenario=str(yml))
    assert env.unwrapped.scenario.sigma_range == (0.3, 0.6)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("sigma: [1, 2\n", "cannot parse"),  # malformed YAML
        ("- 1\n- 2\n", "mapping"),  # not a mapping
        ("sigmaa: 0.5\n", "unknown scenario key"),
        ("sigma: -0.5\n", "sigma"),
        ("horizon: fast\n", "horizon"),
        ("reward: mse\n", "reward"),
        ("gain_mapping: log\ngain_low: 0.0\n", "gain_low"),
    ],
)
def test_bad_yaml_is_rejected(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        gym.make(GAIN_TUNING_ID, scenario=str(path))


def test_missing_file_and_bad_types(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        make_scenario("does/not/exist.yaml")
    with pytest.raises(ValueError, match="preset"):
        make_scenario("no_such_preset")
    with pytest.raises(TypeError, match="scenario"):
        make_scenario(3.5)
    with pytest.raises(ValueError, match="unknown environment argument"):
        make_scenario("ring10", sigmaa=1.0)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    with pytest.raises(ValueError, match="cannot parse"):
        make_scenario(bad_json)
    wrong_suffix = tmp_path / "s.toml"
    wrong_suffix.write_text("sigma = 1")
    with pytest.raises(ValueError, match="must end in"):
        make_scenario(wrong_suffix)


# ------------------------------------------------------- the one resolver
def test_resolver_accepts_every_input_kind(tmp_path: Path) -> None:
    from types import MappingProxyType

    from consensus_env.scenario.spec import resolve_scenario

    ref = resolve_scenario("hetero_ring10", horizon=2.0)
    assert ref.horizon == 2.0 and ref.noise == "channel"
    data = {"preset": "hetero_ring10", "horizon": 2.0}
    yml = tmp_path / "s.yml"
    yml.write_text("preset: hetero_ring10\nhorizon: 2.0\n")
    js = tmp_path / "s.json"
    js.write_text(json.dumps(ref.to_dict()))
    forms = [
        data,
        MappingProxyType(data),
        MappingProxyType({"preset": "hetero_ring10"}),  # + the override below
        ref,
        yml,
        str(yml),
        js,
        str(js),
    ]
    for form in forms:
        got = resolve_scenario(form, horizon=2.0)
        assert got == ref, form
        assert got is not ref
    # A mapping that is not a dict, with a nested read-only mapping.
    nested = MappingProxyType({"graph_params": MappingProxyType({"num_agents": 6})})
    assert resolve_scenario(nested).num_agents == 6
    with pytest.raises(TypeError, match="scenario"):
        resolve_scenario(3)
    with pytest.raises(ValueError, match="unknown scenario preset"):
        resolve_scenario("ring11")
    with pytest.raises(ValueError, match="unknown scenario key"):
        resolve_scenario("ring10", sigmaa=1.0)


def test_every_resolver_is_the_one_resolver() -> None:
    from types import MappingProxyType

    from consensus_env.envs.parallel import parallel_env
    from consensus_env.envs.shared_policy import SharedPolicyVecEnv
    from consensus_env.scenario.spec import get_scenario, resolve_scenario
    from training import env_factory as training_envs

    assert get_scenario is resolve_scenario
    assert training_envs.resolve_scenario is resolve_scenario
    proxy = MappingProxyType({"preset": "hetero_star8", "horizon": 1.0})
    want = resolve_scenario(proxy)
    assert make_scenario(proxy) == want
    assert gym.make(GAIN_TUNING_ID, scenario=proxy).unwrapped.scenario == want
    assert parallel_env(scenario=proxy).scenario == want
    assert SharedPolicyVecEnv(proxy, num_envs=1).scenario == want


def test_presets_are_immutable() -> None:
    from consensus_env.scenario.spec import resolve_scenario

    first = resolve_scenario("hetero_ring10")
    first.graph_params["num_agents"] = 3
    first.sigma_links[0][2] = 9.0
    with_override = resolve_scenario("hetero_ring10", horizon=1.0)
    with_override.sigma_links.append([2, 3, 5.0])
    looked_up = PRESETS["hetero_ring10"]
    looked_up.graph_params["num_agents"] = 4
    again = resolve_scenario("hetero_ring10")
    assert again.num_agents == 10
    assert again.sigma_links == [[0, 1, 1.2], [0, 9, 1.2]]
    assert PRESETS["hetero_ring10"] == again
    assert resolve_scenario("hetero_ring10") is not resolve_scenario("hetero_ring10")
    with pytest.raises(TypeError):
        PRESETS["mine"] = again  # type: ignore[index]
    # A caller's own Scenario is not shared either.
    mine = Scenario(graph_params={"num_agents": 5})
    copy = resolve_scenario(mine)
    copy.graph_params["num_agents"] = 7
    assert mine.num_agents == 5


def test_field_groups_partition_the_fields_and_presets_are_their_fields() -> None:
    from consensus_env.scenario import FIELD_GROUPS, PRESET_FIELDS, SCENARIO_FIELDS

    grouped = [f for fields in FIELD_GROUPS.values() for f in fields]
    assert len(grouped) == len(set(grouped))
    assert set(grouped) == SCENARIO_FIELDS - {"name"}
    assert list(PRESETS) == list(PRESET_FIELDS)
    for name, fields in PRESET_FIELDS.items():
        assert PRESETS[name] == Scenario(**fields)
        assert PRESETS[name].name == name


def test_noise_spec_is_the_noise_group() -> None:
    sc = PRESETS["hetero_ring10"]
    spec = sc.noise_spec
    assert (spec.kind, spec.sigma, spec.coupling) == ("channel", 0.3, "independent")
    assert spec.sigma_links == [[0, 1, 1.2], [0, 9, 1.2]]
    assert spec.sigma_bar == sc.sigma_bar == 1.2
    net = sc.build_network()
    np.testing.assert_array_equal(
        spec.model(lambda: net).bind(net).sigma, sc.build_noise(net).bind(net).sigma
    )


def test_read_scenario_file_refuses_repeated_keys(tmp_path) -> None:
    from consensus_env.scenario.io import read_scenario_file

    path = tmp_path / "s.json"
    path.write_text('{"sigma": 0.3, "sigma": 0.4}')
    with pytest.raises(ValueError, match="appears twice"):
        read_scenario_file(path)
    path.write_text('{"sigma": 0.3}')
    assert read_scenario_file(path) == {"sigma": 0.3}
    with pytest.raises(FileNotFoundError):
        read_scenario_file(tmp_path / "missing.yaml")
