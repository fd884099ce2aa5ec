"""Fixtures shared by the training tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest


@pytest.fixture
def interrupt_at() -> Callable[[int], Any]:
    """A factory of SB3 callbacks that kill a run (KeyboardInterrupt) at a step."""
    from stable_baselines3.common.callbacks import BaseCallback

    def make(step: int) -> BaseCallback:
        class Interrupt(BaseCallback):
            def _on_step(self) -> bool:
                if self.model.num_timesteps >= step:
                    raise KeyboardInterrupt(f"interrupted at step {self.model.num_timesteps}")
                return True

        return Interrupt()

    return make


#: A tiny PPO (normalised observations) on the short ring: runs in seconds.
TINY_HP = """
consensus_env/GainTuning-v0:
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=False)"
  n_steps: 25
  batch_size: 50
  n_epochs: 1
  policy_kwargs: "dict(net_arch=[8])"
"""
#: Scenario overrides of a short episode.
FAST = {"horizon": 1.0, "substeps": 2}


@pytest.fixture(scope="session")
def tiny_config() -> Callable[..., Any]:
    """A factory of tiny PPO ``TrainConfig`` s: ``tiny_config(out, **fields)`` writes
    :data:`TINY_HP` to ``out.parent / "hp.yml"`` (the run's hyperparameters)."""
    from pathlib import Path

    from training.learners.sb3 import TrainConfig

    def make(out: Path, **kw: Any) -> TrainConfig:
        hp = Path(out).parent / "hp.yml"
        hp.parent.mkdir(parents=True, exist_ok=True)
        hp.write_text(TINY_HP)
        base: dict[str, Any] = dict(
            hyperparams=hp,
            scenario={"preset": "ring10", **FAST},
            out_dir=out,
            total_timesteps=400,
            n_envs=4,
            checkpoint_every=100,
            eval_every=100,
            eval_episodes=4,
            progress_bar=False,
            seed=3,
        )
        base.update(kw)
        return TrainConfig(**base)

    return make


@pytest.fixture
def tiny_mappo() -> dict[str, int]:
    """MAPPOConfig fields of a run of two batches: 10 episodes a batch of 50 frames, one
    epoch of two minibatches, a 6-episode evaluation after every batch."""
    return dict(
        total_frames=100,
        num_envs=10,
        frames_per_batch=50,
        minibatch_size=25,
        num_epochs=1,
        eval_every=50,
        eval_episodes=6,
    )


@pytest.fixture
def train_config() -> Callable[..., Any]:
    """A factory of small SB3 runs: ``make(out, hp_text, **fields)`` writes the
    hyperparameter file ``hp.yml`` beside ``out`` and returns the TrainConfig of a
    run into ``out`` with 4 envs and no progress bar (``fields`` override them)."""
    from training.learners.sb3 import TrainConfig

    def make(out: Path, hp_text: str, **fields: Any) -> TrainConfig:
        hp = out.parent / "hp.yml"
        hp.parent.mkdir(parents=True, exist_ok=True)
        hp.write_text(hp_text)
        base = {"hyperparams": hp, "out_dir": out, "n_envs": 4, "progress_bar": False}
        return TrainConfig(**{**base, **fields})

    return make
