"""The one YAML reader: repeated keys are refused by every file reader."""

from __future__ import annotations

from pathlib import Path

import pytest

from consensus_env.safe_yaml import load_yaml_unique
from consensus_env.scenario.spec import Scenario
from training.hyperparams import load_hyperparams
from training.sweeps.spec import load_sweep


def test_plain_data_and_nested_repeats() -> None:
    assert load_yaml_unique("a: 1\nb: [1, 2]\nc: {d: x}\n") == {
        "a": 1,
        "b": [1, 2],
        "c": {"d": "x"},
    }
    with pytest.raises(ValueError, match=r"thing: key 'd' appears twice \(line 3\)"):
        load_yaml_unique("c:\n  d: 1\n  d: 2\n", "thing")


def test_no_tag_runs_code() -> None:
    import yaml

    with pytest.raises(yaml.YAMLError):
        load_yaml_unique("!!python/object/apply:os.system ['true']\n")


def test_every_reader_refuses_a_repeated_key(tmp_path: Path) -> None:
    sc = tmp_path / "s.yaml"
    sc.write_text("preset: ring10\nsigma: 0.3\nsigma: 0.4\n")
    with pytest.raises(ValueError, match="scenario file: key 'sigma' appears twice"):
        Scenario.from_file(sc)
    hp = tmp_path / "ppo.yml"
    hp.write_text("consensus_env/GainTuning-v0:\n  n_envs: 4\n  n_envs: 8\n")
    with pytest.raises(ValueError, match=r"hyperparameter file .*ppo.yml: key 'n_envs' appears"):
        load_hyperparams("ppo", "consensus_env/GainTuning-v0", hp)
    sw = tmp_path / "sweep.yml"
    sw.write_text("name: a\nname: b\nruns: []\n")
    with pytest.raises(ValueError, match=r"sweep file .*sweep.yml: key 'name' appears twice"):
        load_sweep(sw)
