"""The scaled settings of the central learner of per-agent gains (the default learner)."""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import pytest

from consensus_env.scenario.spec import get_scenario
from training.env_factory import GAIN_TUNING_ID
from training.hyperparams import load_hyperparams
from training.scaled_hyperparams import scaled_ppo_agent_gains, write_scaled_hyperparams


def test_rule_reproduces_the_hand_tuned_file_on_hetero_ring10(tmp_path: Path) -> None:
    sc = get_scenario("hetero_ring10")
    tuned = Path(str(resources.files("training") / "hyperparams" / "ppo_agent_gains.yml"))
    want = load_hyperparams("ppo", GAIN_TUNING_ID, tuned)
    got = load_hyperparams("ppo", GAIN_TUNING_ID, write_scaled_hyperparams(sc, tmp_path / "h.yml"))
    for key in ("n_envs", "n_steps", "batch_size", "n_epochs", "gamma", "clip_range",
                "learning_rate", "gae_lambda", "normalize"):  # fmt: skip
        assert got[key] == want[key], key
    assert got["policy_kwargs"]["net_arch"] == want["policy_kwargs"]["net_arch"]
    assert got["policy_kwargs"]["log_std_init"] == pytest.approx(
        want["policy_kwargs"]["log_std_init"], abs=0.01
    )


@pytest.mark.parametrize("n", [2, 6, 16, 40])
@pytest.mark.parametrize("horizon", [0.3, 1.0, 5.0, 30.0])
def test_rule_scales_and_keeps_whole_minibatches(n: int, horizon: float) -> None:
    sc = get_scenario("hetero_ring10", graph_params={"num_agents": n}, sigma_links=[],
                      horizon=horizon)  # fmt: skip
    hp = scaled_ppo_agent_gains(sc)
    rollout = hp["n_envs"] * hp["n_steps"]
    assert rollout % hp["batch_size"] == 0 and rollout // hp["batch_size"] == 4
    assert hp["n_steps"] == min(512, max(8, sc.max_steps))
    assert 16 <= hp["n_envs"] <= 512
    if 16 < hp["n_envs"] < 512:
        assert rollout >= 1280 * n > (hp["n_envs"] - 4) * hp["n_steps"]
    std = math.exp(float(hp["policy_kwargs"].split("log_std_init=")[1].rstrip(")")))
    assert std == pytest.approx(min(0.5, max(0.05, 0.7 / math.sqrt(n))), rel=1e-3)
    assert 0.9 <= hp["gamma"] <= 0.999


def test_rule_refuses_a_central_gain() -> None:
    with pytest.raises(ValueError, match="action_mode='gain'"):
        scaled_ppo_agent_gains(get_scenario("ring10"))


def test_compare_defaults_to_the_scaled_central_learner_on_per_agent_gains(tmp_path: Path) -> None:
    import json

    from training.compare.run import compare

    sc = get_scenario("hetero_star8", horizon=1.0, substeps=5)
    res = compare(sc, budget=60, timesteps=300, episodes=4, out_dir=tmp_path, progress_bar=False)
    assert res.summary["train_env"] == GAIN_TUNING_ID
    assert "ppo_scaled.yml" in res.summary["files"]
    names = [r["policy"] for r in res.report.rows]
    assert "PPO (central)" in names and "PPO (central) + safety layer" in names
    # the run trained with the scaled settings of this scenario
    cfg = json.loads((res.out_dir / "train" / "config.json").read_text())
    hp = scaled_ppo_agent_gains(sc)
    assert f"'n_envs': {hp['n_envs']}" in cfg["hyperparams_resolved"]
