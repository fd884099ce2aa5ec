"""Selected models play with the normalisation statistics they were selected with."""

from __future__ import annotations

import json
import pickle
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agents.base import SB3Policy
from consensus_env.scenario.spec import get_scenario
from training.learners.sb3 import train

HP = """
consensus_env/GainTuning-v0:
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=False)"
  n_steps: 50
  batch_size: 100
  n_epochs: 1
  policy_kwargs: "dict(net_arch=[8])"
"""
#: The first evaluation (after 200 of 800 steps) selects both models.
FIRST_EVAL = 200


def _first_evaluation_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every evaluation after the first returns far less, so the mean and the CVaR95
    selections both keep the model of the first evaluation."""
    import stable_baselines3.common.callbacks as cb

    real, calls = cb.evaluate_policy, [0]

    def evaluate(*args: Any, **kwargs: Any) -> Any:
        rewards, lengths = real(*args, **kwargs)
        calls[0] += 1
        return [r - 1e6 * (calls[0] - 1) for r in rewards], lengths

    monkeypatch.setattr(cb, "evaluate_policy", evaluate)


def _stats_recorder(step: int, seen: dict[str, np.ndarray]) -> Any:
    """An SB3 callback that copies the training env's observation statistics at ``step``."""
    from stable_baselines3.common.callbacks import BaseCallback

    from training.learners.sb3_checkpoints import find_vecnormalize

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.num_timesteps == step:
                rms = find_vecnormalize(self.training_env).obs_rms
                seen.update(mean=rms.mean.copy(), var=rms.var.copy())
            return True

    return Record()


def _stats(path: Path) -> Any:
    with open(path, "rb") as fh:
        return pickle.load(fh).obs_rms


def test_selected_models_play_with_their_selection_statistics(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, train_config
) -> None:
    from training.cli import _policy_from_spec
    from training.learners.registry import LearnRequest, get_learner
    from training.learners.selection import TAIL_MODEL

    _first_evaluation_wins(monkeypatch)
    seen: dict[str, np.ndarray] = {}
    out = tmp_path / "run"
    cfg = train_config(
        out, HP, total_timesteps=800, eval_every=FIRST_EVAL, eval_episodes=4, seed=3
    )
    res = train(cfg, callbacks=[_stats_recorder(FIRST_EVAL, seen)])
    assert res.best_model_path is not None and seen
    best = json.loads((out / "best_model.json").read_text())
    assert best["timesteps"] == FIRST_EVAL < res.timesteps  # selected before the end
    final = _stats(res.vecnormalize_path)
    # The comparison can fail: the statistics moved after the selection.
    assert not np.allclose(final.mean, seen["mean"])

    sc = get_scenario("ring10")
    request = LearnRequest(sc, cfg.env_id, out, budget_seconds=1.0, seed=3)
    rows = get_learner("ppo").rows(res, request, "PPO")
    assert len(rows) == 2  # best mean and CVaR-selected
    spec = _policy_from_spec(f"model:{res.best_model_path}", sc)
    tail_spec = _policy_from_spec(f"model:{out / TAIL_MODEL}", sc)
    obs = np.random.default_rng(0).normal(size=(16, rows[0].model.observation_space.shape[0]))
    for pol in (*rows, spec, tail_spec):
        np.testing.assert_array_equal(pol.obs_rms.mean, seen["mean"])
        np.testing.assert_array_equal(pol.obs_rms.var, seen["var"])
        # Its actions are those of the selected model behind the selection statistics.
        with_seen = SB3Policy(pol.model, obs_rms=_as_rms(seen))
        np.testing.assert_array_equal(pol.act(obs, None), with_seen.act(obs, None))
    stale = SB3Policy(rows[0].model, obs_rms=final)
    assert not np.array_equal(rows[0].act(obs, None), stale.act(obs, None))


def _as_rms(seen: dict[str, np.ndarray]) -> Any:
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    rms = RunningMeanStd(shape=seen["mean"].shape)
    rms.mean, rms.var = seen["mean"], seen["var"]
    return rms


def test_old_run_without_selection_statistics_falls_back_with_a_warning(
    tmp_path: Path, train_config
) -> None:
    from training.learners.sb3_policy import vecnormalize_for

    out = tmp_path / "run"
    cfg = train_config(out, HP, total_timesteps=400, eval_every=FIRST_EVAL, eval_episodes=4)
    res = train(cfg)
    own = out / "best_model_vecnormalize.pkl"
    assert own.is_file()
    own.unlink()  # as a run written before selected models kept their statistics
    with pytest.warns(UserWarning, match="best_model_vecnormalize.pkl is missing"):
        found = vecnormalize_for(res.best_model_path)
    assert found == out / "vecnormalize.pkl"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the final model has its own: no warning
        assert vecnormalize_for(res.model_path) == out / "vecnormalize.pkl"


def test_resumed_run_keeps_the_selection_statistics(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, interrupt_at, train_config
) -> None:
    from training.learners.registry import LearnRequest, get_learner
    from training.outputs import check_pickle_trusted

    _first_evaluation_wins(monkeypatch)
    seen: dict[str, np.ndarray] = {}
    out = tmp_path / "run"
    kw = dict(total_timesteps=800, eval_every=FIRST_EVAL, eval_episodes=4, checkpoint_every=200)
    cfg = train_config(out, HP, **kw)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, callbacks=[_stats_recorder(FIRST_EVAL, seen), interrupt_at(500)])
    res = train(cfg, resume=True)
    assert res.timesteps == 800 and seen
    for name in ("best_model_vecnormalize.pkl", "best_tail_model_vecnormalize.pkl"):
        check_pickle_trusted(out / name)  # listed by the resumed run's run.json
    request = LearnRequest(get_scenario("ring10"), cfg.env_id, out, budget_seconds=1.0, seed=0)
    for pol in get_learner("ppo").rows(res, request, "PPO"):
        np.testing.assert_array_equal(pol.obs_rms.mean, seen["mean"])
    assert not np.allclose(_stats(res.vecnormalize_path).mean, seen["mean"])
