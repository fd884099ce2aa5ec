"""Training: hyperparameter parsing, save/load, exact resume, bad input."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from training.hyperparams import load_hyperparams, parse_policy_kwargs
from training.learners.sb3 import TrainConfig, load_checkpoint_model, train

HP = """
consensus_env/GainTuning-v0:
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 50
  batch_size: 100
  n_epochs: 2
  policy_kwargs: "dict(net_arch=[16, 16])"
"""


@pytest.fixture
def cfg(train_config) -> Callable[..., TrainConfig]:
    """``cfg(out, **fields)``: 800 steps of PPO, checkpoints every 200, seed 7."""

    def make(out: Path, **kw) -> TrainConfig:
        # Reward normalisation on, so that resume must restore VecNormalize's returns too.
        base = dict(total_timesteps=800, checkpoint_every=200, eval_every=0, seed=7)
        return train_config(out, HP, **{**base, **kw})

    return make


def _params(path: Path) -> list[torch.Tensor]:
    model = load_checkpoint_model("ppo", path)
    return [p.detach().clone() for p in model.policy.parameters()]


def test_resume_equals_uninterrupted_run(tmp_path: Path, interrupt_at, cfg) -> None:
    full = train(cfg(tmp_path / "full"))
    assert full.timesteps == 800
    with pytest.raises(KeyboardInterrupt):
        train(cfg(tmp_path / "cut"), callbacks=[interrupt_at(500)])
    ckpts = sorted((tmp_path / "cut" / "checkpoints").iterdir())
    assert ckpts, "a checkpoint was written before the interruption"
    resumed = train(cfg(tmp_path / "cut"), resume=True)
    assert resumed.timesteps == 800  # the step counter continued
    for a, b in zip(_params(full.model_path), _params(resumed.model_path), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # A different seed gives a different policy (the comparison can fail).
    other = train(cfg(tmp_path / "other", seed=8))
    diffs = [
        float((a - b).abs().max())
        for a, b in zip(_params(full.model_path), _params(other.model_path), strict=True)
    ]
    assert max(diffs) > 0


SAC_HP = """
consensus_env/GainTuning-v0:
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_starts: 60
  batch_size: 32
  buffer_size: 2000
  policy_kwargs: "dict(net_arch=[16, 16])"
"""


def test_sac_resume_equals_uninterrupted_run(tmp_path: Path, interrupt_at, cfg) -> None:
    hp = tmp_path / "sac.yml"
    hp.write_text(SAC_HP)
    kw = dict(algo="sac", hyperparams=hp, total_timesteps=200, n_envs=2, checkpoint_every=40)
    full = train(cfg(tmp_path / "full", **kw))
    with pytest.raises(KeyboardInterrupt):
        train(cfg(tmp_path / "cut", **kw), callbacks=[interrupt_at(130)])
    resumed = train(cfg(tmp_path / "cut", **kw), resume=True)
    assert resumed.timesteps == full.timesteps
    a = load_checkpoint_model("sac", full.model_path).policy.parameters()
    b = load_checkpoint_model("sac", resumed.model_path).policy.parameters()
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


def test_bad_inputs(tmp_path: Path, cfg) -> None:
    with pytest.raises(ValueError, match="unknown algorithm"):
        train(cfg(tmp_path, algo="dqn"))
    with pytest.raises(ValueError, match="unknown env id"):
        train(cfg(tmp_path, env_id="CartPole-v1"))
    with pytest.raises(FileNotFoundError, match="no complete checkpoint"):
        train(cfg(tmp_path / "empty"), resume=True)
    with pytest.raises(FileNotFoundError, match="not found"):
        load_checkpoint_model("ppo", tmp_path / "missing.zip")
    bad = tmp_path / "corrupt.zip"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="corrupt"):
        load_checkpoint_model("ppo", bad)
    yml = tmp_path / "bad.yml"
    yml.write_text("consensus_env/GainTuning-v0: [unclosed\n")
    with pytest.raises(ValueError, match="malformed YAML"):
        load_hyperparams("ppo", "consensus_env/GainTuning-v0", yml)
    with pytest.raises(ValueError, match="no settings"):
        load_hyperparams("ppo", "Other-v0")


def test_policy_kwargs_parsed_not_evaluated() -> None:
    out = parse_policy_kwargs("dict(net_arch=[32, 32], activation_fn=nn.ReLU)")
    assert out["net_arch"] == [32, 32]
    assert out["activation_fn"] is torch.nn.ReLU
    with pytest.raises(ValueError, match="literals"):
        parse_policy_kwargs("dict(net_arch=__import__('os').system('true'))")
    with pytest.raises(ValueError, match="activation_fn"):
        parse_policy_kwargs({"activation_fn": "nn.Evil"})
    hp = load_hyperparams("ppo", "consensus_env/GainTuning-v0")
    assert hp["normalize"] == {"norm_obs": True, "norm_reward": False}
    assert isinstance(hp["n_timesteps"], int)
    assert np.isfinite(hp["learning_rate"])


def test_frame_stack_training_resume_and_playback(tmp_path: Path, interrupt_at, cfg) -> None:
    """RL Zoo's frame_stack: training stacks normalised observations; resume stays
    exact; the evaluation policy reproduces the training env's stacked inputs."""
    from stable_baselines3.common.vec_env import VecFrameStack

    from consensus_env.scenario.spec import get_scenario
    from training.compare.run import load_rl_policy
    from training.env_factory import make_sb3_env
    from training.evaluate import rollout

    hp = tmp_path / "fs.yml"
    hp.write_text(HP + "  frame_stack: 3\n")
    kw = dict(hyperparams=hp)
    full = train(cfg(tmp_path / "full", **kw))
    with pytest.raises(KeyboardInterrupt):
        train(cfg(tmp_path / "cut", **kw), callbacks=[interrupt_at(500)])
    resumed = train(cfg(tmp_path / "cut", **kw), resume=True)
    for a, b in zip(_params(full.model_path), _params(resumed.model_path), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)

    sc = get_scenario("ring10")
    pol = load_rl_policy(full.model_path, full.vecnormalize_path, sc)
    assert pol.frame_stack == 3
    model = pol.model
    # The same three episodes through SB3's own wrappers.
    import pickle

    with open(full.vecnormalize_path, "rb") as fh:
        vn = pickle.load(fh)
    vn.set_venv(make_sb3_env("consensus_env/GainTuning-v0", sc, n_envs=3, seed=40))
    vn.training, vn.norm_reward = False, False
    env = VecFrameStack(vn, n_stack=3)
    obs = env.reset()
    expected = []
    for _ in range(4):
        act, _ = model.predict(obs, deterministic=True)
        expected.append(sc.gain_from_action(np.clip(act[:, 0], -1, 1)))
        obs, *_ = env.step(act)
    ro = rollout(pol, sc, episodes=3, seed=40, num_envs=3)
    np.testing.assert_allclose(ro.gains[:, :4], np.stack(expected, axis=1), rtol=1e-5)
