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


def _laughs(levels: int, width: int = 9) -> str:
    """A "billion laughs" document: each level repeats the one before ``width`` times."""
    lines = ["l0: &l0 [" + ", ".join(["lol"] * width) + "]"]
    for i in range(1, levels + 1):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def test_nested_aliases_are_refused_fast_before_anything_is_built(tmp_path: Path) -> None:
    import time

    from consensus_env.safe_yaml import MAX_EXPANDED_NODES

    doc = _laughs(9)  # 9**10 scalars from about 600 bytes
    assert len(doc) < 700
    start = time.perf_counter()
    with pytest.raises(ValueError, match=rf"expands to more than {MAX_EXPANDED_NODES} nodes"):
        load_yaml_unique(doc, "thing")
    assert time.perf_counter() - start < 1.0
    # The same through a file reader, with a short message.
    hp = tmp_path / "ppo.yml"
    hp.write_text(doc.replace("l0:", "consensus_env/GainTuning-v0: {}\nl0:", 1))
    start = time.perf_counter()
    with pytest.raises(ValueError, match="expands to more than") as info:
        load_hyperparams("ppo", "consensus_env/GainTuning-v0", hp)
    assert time.perf_counter() - start < 1.0
    assert len(str(info.value)) < 400
    # Small alias use stays fine.
    assert load_yaml_unique(_laughs(2)) is not None


def test_recursive_aliases_are_refused() -> None:
    with pytest.raises(ValueError, match="recursive"):
        load_yaml_unique("a: &a [1, *a]\n")


def test_merge_keys_work_and_own_keys_stay_unique() -> None:
    doc = "base: &b {n_steps: 32, gamma: 0.9}\nrun:\n  <<: *b\n  gamma: 0.99\n"
    assert load_yaml_unique(doc)["run"] == {"n_steps": 32, "gamma": 0.99}
    many = "a: &a {x: 1}\nb: &b {y: 2}\nc:\n  <<: [*a, *b]\n  z: 3\n"
    assert load_yaml_unique(many)["c"] == {"x": 1, "y": 2, "z": 3}
    with pytest.raises(ValueError, match="key 'gamma' appears twice"):
        load_yaml_unique("base: &b {n: 1}\nrun:\n  <<: *b\n  gamma: 1\n  gamma: 2\n")


def test_hyperparameter_file_with_merge_keys(tmp_path: Path) -> None:
    hp = tmp_path / "ppo.yml"
    hp.write_text(
        "common: &common\n  policy: MlpPolicy\n  n_steps: 16\n"
        "consensus_env/GainTuning-v0:\n  <<: *common\n  n_steps: 32\n"
    )
    out = load_hyperparams("ppo", "consensus_env/GainTuning-v0", hp)
    assert out["policy"] == "MlpPolicy" and out["n_steps"] == 32


def test_error_messages_quote_a_short_excerpt(tmp_path: Path) -> None:
    from consensus_env.safe_yaml import excerpt

    hp = tmp_path / "ppo.yml"
    hp.write_text(
        "big: &big [" + ", ".join(str(i) for i in range(5000)) + "]\n"
        "consensus_env/GainTuning-v0:\n  n_timesteps: *big\n"
    )
    with pytest.raises(ValueError, match="n_timesteps must be a number") as info:
        load_hyperparams("ppo", "consensus_env/GainTuning-v0", hp)
    assert len(str(info.value)) < 300
    assert len(excerpt("x" * 10**6)) < 200
    assert excerpt({"a": 1}) == "{'a': 1}"
