"""RLlib recipe: one iteration of multi-agent PPO with a shared policy (about 25 s)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest


def test_rllib_shared_policy_ppo_trains_one_iteration(tmp_path: Path) -> None:
    pytest.importorskip("ray.rllib", reason='RLlib not installed: pip install -e ".[rllib]"')
    import ray

    from training.rllib_recipe import POLICY_ID, train_rllib

    if ray.is_initialized():  # another test module's instance: start from a clean one
        ray.shutdown()
    history = train_rllib(
        1,
        out_dir=tmp_path,
        num_cpus=2,
        verbose=False,
        train_batch_size=200,
        minibatch_size=100,
        num_epochs=1,
        hidden=(16,),
    )
    assert not ray.is_initialized()  # the recipe shut down the instance it started
    (row,) = history
    assert row["env_steps_sampled"] >= 200
    # Team reward -||delta||^2/||delta(0)||^2 per step: every finished episode's return < 0.
    ret = row["episode_return_mean"]
    assert ret is not None and math.isfinite(ret) and ret < 0
    modules = tmp_path / "checkpoint" / "learner_group" / "learner" / "rl_module"
    assert sorted(p.name for p in modules.iterdir() if p.is_dir()) == [POLICY_ID]
    assert (tmp_path / "summary.json").is_file()
