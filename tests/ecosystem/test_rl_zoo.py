"""RL Zoo end to end: ``rl_zoo3.train`` then ``rl_zoo3.enjoy`` on the bundled
hyperparameter file, with a tiny budget (the ``zoo`` extra)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ENV_ID = "consensus_env/GainTuning-v0"


def _run(args: list[str], cwd: Path) -> str:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    env["MPLBACKEND"] = "Agg"
    proc = subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc.stdout


def test_rl_zoo_train_then_enjoy(tmp_path: Path) -> None:
    pytest.importorskip("rl_zoo3", reason="RL Zoo is the zoo extra: pip install -e '.[zoo]'")
    pytest.importorskip("requests", reason="rl_zoo3.enjoy needs requests (the zoo extra)")
    logs = tmp_path / "logs"
    common = ["--algo", "ppo", "--env", ENV_ID, "--gym-packages", "consensus_env", "-f", str(logs)]
    _run(
        [
            "-m",
            "rl_zoo3.train",
            *common,
            "--conf-file",
            str(ROOT / "training" / "hyperparams" / "ppo.yml"),
            "-n",
            "256",
            "--seed",
            "0",
            "--eval-freq",
            "-1",
            "-params",
            "n_envs:2",
            "n_steps:64",
            "batch_size:64",
            "n_epochs:1",
        ],
        tmp_path,
    )
    run = logs / "ppo" / "consensus_env-GainTuning-v0_1"
    assert (run / "consensus_env-GainTuning-v0.zip").is_file()
    # The file's normalize setting reached RL Zoo (VecNormalize statistics saved).
    assert (run / "consensus_env-GainTuning-v0" / "vecnormalize.pkl").is_file()
    out = _run(
        ["-m", "rl_zoo3.enjoy", *common, "--exp-id", "1", "-n", "60", "--no-render"], tmp_path
    )
    match = re.search(r"Mean episode length: ([0-9.]+)", out)
    assert match, out[-2000:]
    # ring10: horizon 5 / control interval 0.1 = 50 steps per episode.
    assert float(match.group(1)) == 50.0
    assert re.search(r"Mean reward: -?[0-9.]+", out)


def test_rl_zoo_reads_every_block_of_the_bundled_files() -> None:
    """Every env id of the files RL Zoo reads is a Gymnasium id (RL Zoo builds it)."""
    import gymnasium as gym
    import yaml

    import consensus_env  # noqa: F401  (registers the ids)

    for name in ("ppo.yml", "sac.yml", "td3.yml"):
        data = yaml.safe_load((ROOT / "training" / "hyperparams" / name).read_text())
        for env_id in data:
            assert env_id in gym.registry, (name, env_id)
