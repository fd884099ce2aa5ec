"""BenchMARL's algorithms on NoisyConsensus-v0 through :mod:`training.benchmarl_task`."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("benchmarl")

from consensus_env.scenario.spec import PRESETS
from training.benchmarl_task import NoisyConsensusTask


def test_one_task_member_per_preset() -> None:
    assert sorted(m.name.lower() for m in NoisyConsensusTask) == sorted(PRESETS)


@pytest.mark.parametrize("member", list(NoisyConsensusTask), ids=lambda m: m.name.lower())
def test_every_preset_builds_with_the_global_state(member: NoisyConsensusTask) -> None:
    from torchrl.envs.utils import check_env_specs

    task = member.get_task({"horizon": 3 * PRESETS[member.name.lower()].control_interval})
    env = task.get_env_fun(1, True, 0, "cpu")()
    assert list(task.group_map(env)) == ["agent"]
    assert task.state_spec(env) is not None and task.max_steps(env) == 3
    assert "observation" in task.observation_spec(env)["agent"].keys()
    check_env_specs(env, seed=0)
    with pytest.raises(ValueError, match="continuous actions"):
        task.get_env_fun(1, False, 0, "cpu")


def _run(algo: str, tmp_path: Path) -> int:
    from benchmarl.algorithms import IppoConfig, MaddpgConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    cfg.save_folder, cfg.loggers, cfg.create_json, cfg.render = str(tmp_path), [], False, False
    cfg.evaluation, cfg.checkpoint_interval, cfg.checkpoint_at_end = False, 0, False
    cfg.max_n_frames, cfg.max_n_iters = 100, 1
    cfg.on_policy_collected_frames_per_batch, cfg.on_policy_n_envs_per_worker = 50, 2
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size = 1, 25
    cfg.off_policy_collected_frames_per_batch, cfg.off_policy_n_envs_per_worker = 50, 2
    cfg.off_policy_n_optimizer_steps, cfg.off_policy_train_batch_size = 1, 25
    cfg.off_policy_init_random_frames, cfg.off_policy_memory_size = 0, 1000
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    configs = {"mappo": MappoConfig, "ippo": IppoConfig, "maddpg": MaddpgConfig}
    exp = Experiment(
        task=NoisyConsensusTask.HETERO_RING10.get_task({"horizon": 0.5}),
        algorithm_config=configs[algo].get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    exp.run()
    return int(exp.total_frames)


@pytest.mark.parametrize(
    "algo",
    [
        "mappo",
        pytest.param("ippo", marks=pytest.mark.slow),
        pytest.param("maddpg", marks=pytest.mark.slow),
    ],
)
def test_benchmarl_algorithms_run_an_iteration(algo: str, tmp_path: Path) -> None:
    assert _run(algo, tmp_path) == 50
