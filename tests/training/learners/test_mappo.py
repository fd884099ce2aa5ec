"""MAPPO (TorchRL) on NoisyConsensus-v0: tiny behavioural checks, no learning asserted."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.scenario.spec import get_scenario
from training.evaluate import rollout

pytest.importorskip("torchrl")

from training.learners.mappo import MAPPOConfig, load_mappo_policy, mappo_config, train_mappo

FAST = dict(horizon=0.5, control_interval=0.1, substeps=5)


def test_train_save_load_play(tmp_path, tiny_mappo):
    sc = get_scenario("hetero_ring10", **FAST)
    res = train_mappo(MAPPOConfig(scenario=sc, out_dir=tmp_path, **tiny_mappo))
    assert res.frames == 100 and res.agent_steps == 1000
    assert (tmp_path / "policy.json").exists() and (tmp_path / "learning_curve.csv").exists()
    pol = load_mappo_policy(res.model_path)
    r1 = rollout(pol, sc, episodes=4, seed=0, multi_agent=True)
    r2 = rollout(pol, sc, episodes=4, seed=0, multi_agent=True)
    np.testing.assert_array_equal(r1.returns, r2.returns)  # deterministic actor mean
    assert r1.gains.shape == (4, sc.max_steps, 10)
    # Same seed, same weights (the run is reproducible).
    again = train_mappo(MAPPOConfig(scenario=sc, out_dir=tmp_path / "again", **tiny_mappo))
    r3 = rollout(load_mappo_policy(again.model_path), sc, episodes=4, seed=0, multi_agent=True)
    np.testing.assert_array_equal(r1.returns, r3.returns)  # bit for bit


def test_config_errors(tmp_path):
    with pytest.raises(ValueError, match="minibatch_size"):
        MAPPOConfig(frames_per_batch=100, minibatch_size=30).validate()
    bad = tmp_path / "m.yml"
    bad.write_text("consensus_env/NoisyConsensus-v0:\n  hidden_size: 3\n")
    with pytest.raises(ValueError, match="unknown MAPPO settings"):
        mappo_config(bad)
    assert mappo_config().env_kwargs["share_reciprocal"] is True


def test_cli_train_mappo(tmp_path):
    from training.cli import main

    sc = tmp_path / "s.yaml"
    sc.write_text("preset: hetero_ring10\nhorizon: 0.5\nsubsteps: 5\n")
    hp = tmp_path / "h.yml"
    hp.write_text(
        "consensus_env/NoisyConsensus-v0:\n  num_envs: 10\n  frames_per_batch: 50\n"
        "  minibatch_size: 25\n"
        "  num_epochs: 1\n"
    )
    rc = main(
        [
            "train",
            "--algo",
            "mappo",
            "--env",
            "consensus_env/NoisyConsensus-v0",
            "--scenario",
            str(sc),
            "--hyperparams",
            str(hp),
            "--timesteps",
            "1000",
            "--out",
            str(tmp_path / "run"),
        ]
    )
    assert rc == 0 and (tmp_path / "run" / "mappo.pt").exists()


def test_evaluation_matches_the_harness_and_state_critic(tmp_path, tiny_mappo):
    """The in-training evaluation is the harness's rollout on episodes seed + 10_000 + j."""
    import json

    sc = get_scenario("hetero_ring10", **FAST)
    cfg = MAPPOConfig(
        scenario=sc,
        out_dir=tmp_path,
        seed=3,
        critic_input="state",
        env_kwargs={"link_stats": True, "agent_id": True, "reward_scope": "local"},
        **tiny_mappo,
    )
    res = train_mappo(cfg)
    assert res.model_path.name == "best_mappo.pt"
    meta = json.loads((tmp_path / "policy.json").read_text())
    ro = rollout(load_mappo_policy(res.model_path), sc, episodes=6, seed=10_003, multi_agent=True)
    np.testing.assert_allclose(ro.returns.mean(), meta["best_eval_mean"], rtol=1e-5)
    rows = (tmp_path / "learning_curve.csv").read_text().splitlines()
    assert len(rows) == 1 + 3  # header; before batch 1, before batch 2, final weights


def test_batched_config_errors():
    with pytest.raises(ValueError, match="num_envs"):
        MAPPOConfig(num_envs=30, frames_per_batch=100, minibatch_size=50).validate()
    with pytest.raises(ValueError, match="critic_input"):
        MAPPOConfig(critic_input="joint").validate()
    with pytest.raises(ValueError, match="eval_every"):
        MAPPOConfig(eval_every=-1).validate()


def test_gnn_actor_trains_saves_and_plays(tmp_path, tiny_mappo):
    sc = get_scenario("hetero_ring10", **FAST)
    res = train_mappo(MAPPOConfig(scenario=sc, out_dir=tmp_path, actor="gnn", **tiny_mappo))
    pol = load_mappo_policy(res.model_path)
    r1 = rollout(pol, sc, episodes=3, seed=0, multi_agent=True)
    assert r1.gains.shape == (3, sc.max_steps, 10)
    with pytest.raises(ValueError, match="actor"):
        MAPPOConfig(actor="transformer").validate()
    redrawn = get_scenario(
        "ring10",
        graph="random_regular",
        graph_params={"num_agents": 10, "degree": 4},
        resample_graph=True,
        **FAST,
    )
    with pytest.raises(ValueError, match="fixed graph"):
        train_mappo(
            MAPPOConfig(scenario=redrawn, out_dir=tmp_path / "r", actor="gnn", **tiny_mappo)
        )
