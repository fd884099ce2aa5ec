"""The periodic evaluation of a training run, kept across ``--resume``.

:func:`make_eval_callback` builds an SB3
:class:`~stable_baselines3.common.callbacks.EvalCallback` that

* re-seeds the evaluation env before every evaluation, so that successive
  evaluations differ only through the policy (common random numbers) and the
  best model is chosen on a fixed set of episodes, not on lucky noise;
* evaluates at the same environment steps whether or not the run was
  resumed (its call counter starts at ``num_timesteps // n_envs``);
* on resume, keeps the evaluation log ``eval/evaluations.npz`` up to the
  checkpoint's step (later entries, written by the interrupted run after its
  last checkpoint, are replayed by the resumed run) and the best mean reward
  of ``best_model.json``, so a worse model never replaces a better
  ``best_model.zip``;
* writes the VecNormalize statistics of the moment of selection to
  ``best_model_vecnormalize.pkl`` (with normalisation), ``best_model.zip``
  atomically (temporary file, then rename) and then ``best_model.json``
  (``mean_reward``, ``timesteps``).

What SB3 lacks: its EvalCallback starts every ``learn`` with an empty log and
``best_mean_reward = -inf``, and overwrites ``best_model.zip`` in place.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from training.learners.sb3_checkpoints import save_vecnormalize, stats_file_for
from training.outputs import atomic_save, atomic_write_text, record_output

__all__ = ["BEST_META", "make_eval_callback"]

#: Sidecar of ``best_model.zip``.
BEST_META = "best_model.json"


def _read_best(out_dir: Path) -> float | None:
    meta, model = out_dir / BEST_META, out_dir / "best_model.zip"
    if not (meta.is_file() and model.is_file()):
        return None
    try:
        return float(json.loads(meta.read_text())["mean_reward"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def make_eval_callback(
    eval_env: Any,
    seed: int,
    *,
    out_dir: Path,
    resume_step: int | None = None,
    **kwargs: Any,
) -> Any:
    """An EvalCallback with the guarantees of the module docstring.

    Parameters
    ----------
    eval_env : VecEnv
        Evaluation env, re-seeded with ``seed`` before each evaluation.
    seed : int
        Evaluation seed.
    out_dir : path
        Run folder: ``best_model.zip``, ``best_model.json`` and
        ``eval/evaluations.npz`` live here.
    resume_step : int, optional
        The checkpoint step a resumed run starts from (``None``: a new run).
    **kwargs
        Passed to ``EvalCallback`` (not ``best_model_save_path`` or
        ``log_path``, which this function sets).
    """
    from stable_baselines3.common.callbacks import EvalCallback

    out_dir = Path(out_dir)

    class RunEvalCallback(EvalCallback):
        def _init_callback(self) -> None:
            super()._init_callback()
            self.n_calls = int(self.model.num_timesteps) // int(self.model.n_envs)
            if resume_step is not None:
                self._restore(resume_step)

        def _restore(self, step: int) -> None:
            log = Path(f"{self.log_path}.npz")
            if log.is_file():
                with np.load(log) as data:
                    keep = np.asarray(data["timesteps"]) <= step
                    self.evaluations_timesteps = np.asarray(data["timesteps"])[keep].tolist()
                    self.evaluations_results = np.asarray(data["results"])[keep].tolist()
                    self.evaluations_length = np.asarray(data["ep_lengths"])[keep].tolist()
            best = _read_best(out_dir)
            if best is not None:
                self.best_mean_reward = best

        def _on_step(self) -> bool:
            if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
                self.eval_env.seed(seed)
            before = self.best_mean_reward
            cont = super()._on_step()
            if self.best_mean_reward > before:
                # The statistics first: a best model is never on disk without its own.
                best = out_dir / "best_model.zip"
                save_vecnormalize(self.model.get_env(), stats_file_for(best))
                atomic_save(best, self.model.save)
                meta = {"mean_reward": self.best_mean_reward, "timesteps": self.num_timesteps}
                atomic_write_text(out_dir / BEST_META, json.dumps(meta))
            return cont

    kwargs.pop("best_model_save_path", None)
    record_output(out_dir / "eval", is_dir=True)  # SB3 writes evaluations.npz there
    return RunEvalCallback(
        eval_env, best_model_save_path=None, log_path=str(out_dir / "eval"), **kwargs
    )
