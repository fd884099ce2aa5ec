"""MAPPO (TorchRL) on NoisyConsensus-v0: tiny behavioural checks, no learning asserted."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.scenarios import get_scenario
from training.evaluate import rollout

pytest.importorskip("torchrl")

from training.mappo import MAPPOConfig, load_mappo_policy, mappo_config, train_mappo

FAST = dict(horizon=0.5, control_interval=0.1, substeps=5)
TINY = dict(total_frames=100, frames_per_batch=50, minibatch_size=25, num_epochs=1)


def test_train_save_load_play(tmp_path):
    sc = get_scenario("hetero_ring10", **FAST)
    res = train_mappo(MAPPOConfig(scenario=sc, out_dir=tmp_path, **TINY))
    assert res.frames == 100 and res.agent_steps == 1000
    assert (tmp_path / "policy.json").exists() and (tmp_path / "learning_curve.csv").exists()
    pol = load_mappo_policy(res.model_path)
    r1 = rollout(pol, sc, episodes=4, seed=0, multi_agent=True)
    r2 = rollout(pol, sc, episodes=4, seed=0, multi_agent=True)
    np.testing.assert_array_equal(r1.returns, r2.returns)  # deterministic actor mean
    assert r1.gains.shape == (4, sc.max_steps, 10)
    # Same seed, same weights (the run is reproducible).
    again = train_mappo(MAPPOConfig(scenario=sc, out_dir=tmp_path / "again", **TINY))
    r3 = rollout(load_mappo_policy(again.model_path), sc, episodes=4, seed=0, multi_agent=True)
    np.testing.assert_allclose(r1.returns, r3.returns, rtol=1e-6)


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
        "consensus_env/NoisyConsensus-v0:\n  frames_per_batch: 50\n  minibatch_size: 25\n"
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
