"""Scenario resolution and config rejection at the environment boundary."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest

import consensus_env  # noqa: F401
from consensus_env.envs.gain_tuning import make_scenario
from consensus_env.envs.registration import ENV_ID
from consensus_env.scenarios import PRESETS, Scenario


def test_presets_build_envs() -> None:
    for name in PRESETS:
        env = gym.make(ENV_ID, scenario=name)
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
    env = gym.make(ENV_ID, scenario=str(yml))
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
        gym.make(ENV_ID, scenario=str(path))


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
