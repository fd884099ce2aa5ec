"""Training and command-line inputs that once trained nonsense, crashed or wrote NaN.

SB3 accepts ``normalize: dict(clip_obs=-1.0)`` (every observation becomes
``-1``), ``net_arch=[0]`` and ``gamma: 1.5``; ``net_arch=[-5, 0]`` crashed
with a traceback.  ``simulate --sigma 0`` told a user who gave no gain that
"gain must be finite"; ``evaluate --episodes 1`` wrote ``[nan, nan]`` into
the tails table and ``nan`` into ``results.csv``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from training import cli
from training.hyperparams import load_hyperparams

ENV = "consensus_env/GainTuning-v0"


@pytest.mark.parametrize(
    ("line", "match"),
    [
        ('normalize: "dict(norm_obs=True, clip_obs=-1.0)"', r"normalize clip_obs .*found -1\.0"),
        ("normalize: {norm_obs: true, clip_reward: 0}", "normalize clip_reward"),
        ('policy_kwargs: "dict(net_arch=[0])"', r"net_arch .*integers >= 1.*\[0\]"),
        ('policy_kwargs: "dict(net_arch=[-5, 0])"', r"net_arch .*\[-5, 0\]"),
        ("policy_kwargs: {net_arch: {pi: [8], vf: [0]}}", r"net_arch vf"),
        ("gamma: 1.5", r"gamma must be a number in \[0\.0, 1\.0\], found 1\.5"),
        ("gae_lambda: -0.1", "gae_lambda"),
    ],
)
def test_hyperparameters_that_train_nonsense_are_refused(
    tmp_path: Path, line: str, match: str
) -> None:
    hp = tmp_path / "ppo.yml"
    hp.write_text(f"{ENV}:\n  policy: MlpPolicy\n  {line}\n")
    with pytest.raises(ValueError, match=match):
        load_hyperparams("ppo", ENV, hp)


def test_good_settings_still_load(tmp_path: Path) -> None:
    hp = tmp_path / "ppo.yml"
    hp.write_text(
        f"{ENV}:\n  gamma: 1.0\n  gae_lambda: 0.95\n"
        '  normalize: "dict(norm_obs=True, clip_obs=5.0)"\n'
        "  policy_kwargs: {net_arch: {pi: [8, 8], vf: [16]}}\n"
    )
    out = load_hyperparams("ppo", ENV, hp)
    assert out["gamma"] == 1.0 and out["normalize"]["clip_obs"] == 5.0


def test_cli_reports_a_bad_net_arch_without_a_traceback(tmp_path: Path, capsys) -> None:
    hp = tmp_path / "ppo.yml"
    hp.write_text(f'{ENV}:\n  policy_kwargs: "dict(net_arch=[-5, 0])"\n')
    args = ["train", "--hyperparams", str(hp), "--timesteps", "10", "--out", str(tmp_path / "r")]
    assert cli.main(args) != 0
    err = capsys.readouterr().err
    assert "net_arch" in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()


def test_simulate_without_noise_asks_for_a_gain(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sim"
    args = ["simulate", "--sigma", "0", "--paths", "4", "--horizon", "0.2", "--out", str(out)]
    assert cli.main(args) != 0
    err = capsys.readouterr().err
    assert "--gain" in err and "gain must be finite" not in err
    assert cli.main([*args, "--gain", "1"]) == 0


def test_evaluate_one_episode_writes_no_nan(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    args = ["evaluate", "--episodes", "1", "--policies", "k_star", "fixed:1", "--out", str(out)]
    assert cli.main(args) == 0
    assert "nan" not in (out / "table.md").read_text().lower()
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert all("nan" not in v.lower() for r in rows for v in r.values())
    assert rows[1]["return_ci"] == ""  # undefined, as results.json's null
    data = json.loads((out / "results.json").read_text())
    assert data["policies"][1]["return_ci"] is None


def test_mappo_weights_on_another_graph_are_refused_by_name(tmp_path: Path, tiny_mappo) -> None:
    pytest.importorskip("torchrl")
    from consensus_env.scenario.spec import get_scenario
    from training.evaluate import rollout
    from training.learners.mappo import MAPPOConfig, load_mappo_policy, train_mappo

    fast = dict(horizon=0.5, control_interval=0.1, substeps=5)
    tiny = {**tiny_mappo, "total_frames": 50, "num_envs": 5, "eval_every": 0}
    sc = get_scenario("hetero_ring10", **fast)
    res = train_mappo(MAPPOConfig(scenario=sc, out_dir=tmp_path / "m", **tiny))
    pol = load_mappo_policy(res.model_path)
    rollout(pol, sc, episodes=2, seed=0, multi_agent=True)  # its own scenario plays
    other = get_scenario("hetero_star8", **fast)  # another degree: another observation length
    with pytest.raises(ValueError, match=r"mappo\.pt were trained on observations of length"):
        rollout(pol, other, episodes=2, seed=0, multi_agent=True)
