"""Video recording through the peers' recorders writes real, playable files.

Video writers need every frame of an episode to have one size (MoviePy
raises "all images must be the same size" otherwise); these tests write
files with Gymnasium's ``RecordVideo`` and SB3's ``VecVideoRecorder`` and
read them back.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import consensus_env  # noqa: F401  (registers the Gymnasium id)
from consensus_env.envs.registration import GAIN_TUNING_ID as ENV_ID
from consensus_env.scenario.spec import PRESETS

pytest.importorskip("moviepy", reason="video recording needs moviepy (the dev extra)")
imageio = pytest.importorskip("imageio", reason="reading videos back needs imageio")


def _frames(path: Path) -> list[np.ndarray]:
    return list(imageio.v3.imiter(path))


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_record_video_writes_one_file_per_episode(preset: str, tmp_path: Path) -> None:
    from gymnasium.wrappers import RecordVideo

    horizon = 5 * PRESETS[preset].control_interval
    env = gym.make(ENV_ID, scenario=preset, render_mode="rgb_array", horizon=horizon)
    env = RecordVideo(
        env, str(tmp_path / "videos"), episode_trigger=lambda ep: True, disable_logger=True
    )
    for seed in (0, 1):
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            done = terminated or truncated
    env.close()
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 2, videos
    steps = PRESETS[preset].replace(horizon=horizon).max_steps
    frames = _frames(videos[0])
    # One frame at reset and one per step, all of one size.
    assert len(frames) == steps + 1
    assert len({f.shape for f in frames}) == 1


def test_sb3_vec_video_recorder(tmp_path: Path) -> None:
    from stable_baselines3.common.vec_env import VecVideoRecorder

    from consensus_env.envs.sb3 import ConsensusVecEnv

    venv = ConsensusVecEnv("ring10", 2, render_mode="rgb_array", horizon=0.5)
    length = 8
    venv = VecVideoRecorder(
        venv, str(tmp_path), record_video_trigger=lambda step: step == 0, video_length=length
    )
    venv.reset()
    for _ in range(length + 1):  # crosses the autoreset at step 5
        venv.step(np.zeros((2, *venv.action_space.shape), dtype=np.float32))
    venv.close()
    videos = sorted(tmp_path.glob("*.mp4"))
    assert len(videos) == 1
    frames = _frames(videos[0])
    assert len(frames) == length + 1
    assert len({f.shape for f in frames}) == 1
