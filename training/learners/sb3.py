"""Training of RL gain tuners with stable-baselines3, with exact resume.

``train`` builds the batched environment of an env id (the native vector env
through its SB3 adapter for ``consensus_env/GainTuning-v0``; the
shared-parameter agent VecEnv for ``consensus_env/NoisyConsensus-v0``), wraps
it in :class:`~stable_baselines3.common.vec_env.VecNormalize` when the
hyperparameters say so, and trains PPO, SAC or TD3 with

* a progress bar on stderr (:func:`training.progress.training_progress`:
  seconds of the budget for a budgeted run, else steps);
* TensorBoard logs under ``<out>/tb``;
* periodic checkpoints under ``<out>/checkpoints/step_<n>/`` holding the
  model, the VecNormalize statistics, the environment's full state (episode
  states and random generators), the last observation and the Python, NumPy
  and torch RNG states, and one more at the end of the run -- so
  ``resume=True`` continues from the latest state (the final one of a
  finished run, to extend it with a larger ``total_timesteps``) with nothing
  lost: the step counter goes on, no step is logged twice, and the result
  equals an uninterrupted run with the same seed
  (:mod:`training.learners.sb3_checkpoints`);
* :class:`~stable_baselines3.common.callbacks.EvalCallback` on a separately
  seeded environment, keeping the best model as ``<out>/best_model.zip`` with
  the VecNormalize statistics it was selected with,
  ``<out>/best_model_vecnormalize.pkl`` (and the best CVaR95 model
  ``best_tail_model.zip`` with ``best_tail_model_vecnormalize.pkl``): a model
  selected early plays on the observations it was trained on, not on the
  end-of-run normalisation;
* the final model ``<out>/model.zip`` with ``<out>/vecnormalize.pkl``.

Security: SB3 model files (``.zip``) and the ``.pkl`` files written here are
**pickles**; loading one runs code from it.  Load only files from a trusted
source.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training.env_factory import ENV_IDS, make_sb3_env, resolve_scenario
from training.hyperparams import ALGORITHMS, ZOO_KEYS, load_hyperparams
from training.learners.eval_history import make_eval_callback
from training.learners.sb3_checkpoints import (
    checkpoints,
    find_vecnormalize,
    load_checkpoint_model,
    resume_checkpoint,
    save_checkpoint,
    save_vecnormalize,
)
from training.learners.selection import tail_callback
from training.outputs import (
    atomic_save,
    atomic_write_text,
    record_output,
)
from training.progress import training_progress
from training.rundir import claim_run_folder

__all__ = ["TrainConfig", "TrainResult", "load_checkpoint_model", "train"]

#: The files SB3's TensorBoard logger writes into ``<out>/tb/<algo>_<n>/``.
TB_FILES = ("events.out.tfevents.*",)


@dataclass
class TrainConfig:
    """Settings of one training run.

    Parameters
    ----------
    algo : {"ppo", "sac", "td3"}
        Algorithm.
    env_id : str
        ``"consensus_env/GainTuning-v0"`` or ``"consensus_env/NoisyConsensus-v0"``.
    scenario : str or dict
        Preset name, scenario file path, or a dict of Scenario fields.
    out_dir : path
        Run folder.
    total_timesteps : int, optional
        Environment steps (default: ``n_timesteps`` of the hyperparameters).
    budget_seconds : float, optional
        Stop at the first rollout end after this wall time (not
        reproducible; use ``total_timesteps`` for exact runs).
    seed : int
        Seeds the algorithm, the training envs (``seed + i``) and the
        evaluation envs (``seed + 10_000 + i``).
    hyperparams : path, optional
        RL Zoo-format YAML file (default: bundled).
    n_envs : int, optional
        Override of the file's ``n_envs``.
    checkpoint_every : int
        Environment steps between checkpoints (rounded up to whole rollouts).
    eval_every : int
        Environment steps between evaluations (0 disables the EvalCallback).
        Steps are SB3's: VecEnv rows, so on ``NoisyConsensus-v0`` one step of
        ``n_envs`` episodes of ``N`` agents counts ``n_envs * N``.
    eval_episodes : int
        Episodes per evaluation.
    progress_bar : bool
        Show the progress bar.
    torch_threads : int
        ``torch.set_num_threads`` for the run (small MLPs are fastest on one).
    trust_pickles : bool
        On resume, unpickle the checkpoint's ``state.pkl``, ``vecnormalize.pkl``
        and replay buffer even when ``run.json`` does not list their SHA-256
        (``--trust-pickles``); by default such a file is refused.
    """

    algo: str = "ppo"
    env_id: str = "consensus_env/GainTuning-v0"
    scenario: str | dict[str, Any] = "ring10"
    out_dir: Path = Path("runs/train")
    total_timesteps: int | None = None
    budget_seconds: float | None = None
    seed: int = 0
    hyperparams: Path | None = None
    n_envs: int | None = None
    checkpoint_every: int = 50_000
    eval_every: int = 20_000
    eval_episodes: int = 64
    progress_bar: bool = True
    torch_threads: int = 1
    trust_pickles: bool = False

    def validate(self) -> None:
        """Reject unknown algorithms and env ids with a clear message."""
        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}; expected one of {ALGORITHMS}")
        if self.env_id not in ENV_IDS:
            raise ValueError(f"unknown env id {self.env_id!r}; expected one of {sorted(ENV_IDS)}")
        from training.learners.sb3_algorithms import SHARED_POLICY_LEARNERS

        if self.algo not in SHARED_POLICY_LEARNERS and self.env_id.endswith("NoisyConsensus-v0"):
            raise ValueError(
                "shared-parameter training on the ParallelEnv supports "
                f"{SHARED_POLICY_LEARNERS} only, found {self.algo!r}"
            )
        if self.total_timesteps is not None and self.total_timesteps < 1:
            raise ValueError(f"total_timesteps must be >= 1, found {self.total_timesteps}")
        if self.budget_seconds is not None and not self.budget_seconds > 0:
            raise ValueError(f"budget_seconds must be > 0, found {self.budget_seconds}")
        for name, low in (("eval_every", 0), ("checkpoint_every", 1), ("eval_episodes", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, found {value!r}")


@dataclass(frozen=True)
class TrainResult:
    """Where a run left its files and how far it got."""

    out_dir: Path
    model_path: Path
    vecnormalize_path: Path | None
    best_model_path: Path | None
    timesteps: int
    wall_seconds: float


def _algo_class(algo: str) -> type:
    from training.learners.sb3_algorithms import learner_class

    return learner_class(algo)


def env_kwargs(hp: dict[str, Any]) -> dict[str, Any]:
    """The hyperparameters' ``env_kwargs`` (RL Zoo's key) as a dict (``{}`` if absent)."""
    from training.hyperparams import parse_policy_kwargs

    value = hp.get("env_kwargs") or {}
    return dict(parse_policy_kwargs(value) if isinstance(value, str) else value)


def _build_env(cfg: TrainConfig, hp: dict[str, Any], n_envs: int, seed: int, training: bool):
    from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

    venv = make_sb3_env(
        cfg.env_id, cfg.scenario, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs(hp)
    )
    if hp.get("normalize", False):
        norm = hp["normalize"] if isinstance(hp["normalize"], dict) else {}
        gamma = hp.get("gamma", 0.99)
        venv = VecNormalize(venv, training=training, gamma=gamma, **norm)
        if not training:
            venv.norm_reward = False
    if int(hp.get("frame_stack", 1) or 1) > 1:
        # RL Zoo's order: stack the normalised observations.
        venv = VecFrameStack(venv, n_stack=int(hp["frame_stack"]))
    return venv


class _Budget:
    """SB3 callback: checkpoints at rollout ends and an optional wall-time budget."""

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback

        class Budget(BaseCallback):
            def __init__(self, out_dir: Path, every: int, budget: float | None) -> None:
                super().__init__()
                self.out_dir, self.every, self.budget = out_dir, every, budget
                self.start = time.perf_counter()
                self.last_saved = 0
                self.stop = False

            def _on_training_start(self) -> None:
                self.last_saved = self.model.num_timesteps

            def _on_step(self) -> bool:
                over = self.budget is not None and time.perf_counter() - self.start > self.budget
                return not over

            def _on_rollout_start(self) -> None:
                # Between the previous update and the next collection the model, the
                # env and the RNGs are in a state that ``resume_checkpoint`` restores exactly.
                if self.model.num_timesteps - self.last_saved >= self.every:
                    save_checkpoint(self.model, self.out_dir)
                    self.last_saved = self.model.num_timesteps

        return Budget(*args, **kwargs)


def _total_timesteps(cfg: TrainConfig, hp: dict[str, Any]) -> int:
    if cfg.total_timesteps is not None:
        return int(cfg.total_timesteps)
    raw = hp.get("n_timesteps", 100_000)
    try:
        total = float(raw)
    except (TypeError, ValueError):
        raise ValueError(f"hyperparameters: n_timesteps must be a number, found {raw!r}") from None
    if not np.isfinite(total) or total < 1 or total > 2**62:
        raise ValueError(f"hyperparameters: n_timesteps must be in [1, 2**62], found {raw!r}")
    return int(total)


def train(
    cfg: TrainConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    callbacks: Sequence[Any] = (),
) -> TrainResult:
    """Train a gain tuner; see the module docstring.

    Parameters
    ----------
    cfg : TrainConfig
        The run.
    resume : bool
        Continue from the last checkpoint in ``cfg.out_dir`` (exactly).
    overwrite : bool
        Replace the earlier run in ``cfg.out_dir`` (its files are deleted).
    callbacks : sequence of stable_baselines3 BaseCallback
        Further SB3 callbacks, called after the built-in checkpoint/budget
        callback and before the evaluation callback.

    The run folder ``cfg.out_dir`` is claimed with
    :func:`~training.rundir.claim_run_folder` after every argument has been
    validated and before anything is written: a non-empty folder is refused
    unless ``resume`` (same algorithm, env id, scenario, number of envs and
    hyperparameters as the run in it; nothing is written before its
    checkpoint has loaded) or ``overwrite``; a second concurrent writer is
    refused.  On resume the evaluation log and the best model are kept (see
    :mod:`training.learners.eval_history`).

    Raises
    ------
    ValueError
        Unknown algorithm or env id, bad hyperparameters, corrupt checkpoint,
        a folder that holds another run or is locked
        (:class:`~training.rundir.RunFolderError`).
    FileNotFoundError
        ``resume=True`` without any checkpoint in ``out_dir``.
    """
    import torch

    cfg.validate()
    torch.set_num_threads(max(1, int(cfg.torch_threads)))
    out = Path(cfg.out_dir)
    hp = load_hyperparams(cfg.algo, cfg.env_id, cfg.hyperparams)
    n_envs = cfg.n_envs or int(hp.get("n_envs", 1))
    total = _total_timesteps(cfg, hp)
    algo_kwargs = {k: v for k, v in hp.items() if k not in ZOO_KEYS}
    policy = hp.get("policy", "MlpPolicy")
    sc = resolve_scenario(cfg.scenario)
    env = _build_env(cfg, hp, n_envs, cfg.seed, training=True)
    # SB3 counts steps in VecEnv rows: n_envs episodes for GainTuning-v0, n_envs
    # episodes times N agents for the shared policy on NoisyConsensus-v0.
    rows = int(env.num_envs)
    if cfg.algo == "ppo" and "n_steps" in algo_kwargs:
        # A minibatch never exceeds one rollout (n_steps * rows).
        rollout = int(algo_kwargs["n_steps"]) * rows
        algo_kwargs["batch_size"] = min(int(algo_kwargs.get("batch_size", 64)), rollout)
    identity = {
        "algo": cfg.algo,
        "env_id": cfg.env_id,
        "scenario": sc.to_dict(),
        "n_envs": n_envs,
        "hyperparams": repr(hp),
    }
    folder = claim_run_folder(
        out, kind="train", identity=identity, resume=resume, overwrite=overwrite
    )
    with folder:
        return _train_in(cfg, hp, env, out, n_envs, total, algo_kwargs, policy, resume, callbacks)


def _train_in(
    cfg: TrainConfig,
    hp: dict[str, Any],
    env: Any,
    out: Path,
    n_envs: int,
    total: int,
    algo_kwargs: dict[str, Any],
    policy: str,
    resume: bool,
    callbacks: Sequence[Any],
) -> TrainResult:
    from stable_baselines3.common.callbacks import CallbackList

    if resume:
        model = _resumed_model(cfg, out, env)
        resume_step: int | None = int(model.num_timesteps)
    else:
        model, resume_step = _new_model(cfg, hp, env, out, algo_kwargs, policy), None
    callbacks = [_Budget(out, cfg.checkpoint_every, cfg.budget_seconds), *callbacks]
    best = None
    if cfg.eval_every > 0:
        rows = int(env.num_envs)  # VecEnv rows (see train)
        callbacks += _eval_callbacks(
            cfg, hp, out, min(n_envs, cfg.eval_episodes), rows, resume_step
        )
        best = out / "best_model.zip"
    remaining = max(0, total - model.num_timesteps)
    if cfg.progress_bar:
        callbacks.append(training_progress(remaining, cfg.budget_seconds))
    # TensorBoard's event files, listed before SB3's learn writes them (a killed run's too).
    record_output(out / "tb", is_dir=True, patterns=TB_FILES)
    t0 = time.perf_counter()
    if remaining:
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(callbacks),
            reset_num_timesteps=not resume,
            tb_log_name=cfg.algo,
        )
    wall = time.perf_counter() - t0
    vn = _save_outputs(cfg, hp, model, out)
    return TrainResult(
        out_dir=out,
        model_path=out / "model.zip",
        vecnormalize_path=vn,
        best_model_path=best if best is not None and best.exists() else None,
        timesteps=int(model.num_timesteps),
        wall_seconds=wall,
    )


def _resumed_model(cfg: TrainConfig, out: Path, env: Any) -> Any:
    """The model of the latest checkpoint: the end-of-run checkpoint when the run
    finished, so a resumed run redoes no steps and TensorBoard gets no step twice."""
    ckpts = checkpoints(out)
    if not ckpts:
        raise FileNotFoundError(f"--resume: no complete checkpoint under {out / 'checkpoints'}")
    return resume_checkpoint(
        ckpts[-1], env, algo=cfg.algo, out_dir=cfg.out_dir, trust_pickles=cfg.trust_pickles
    )


def _new_model(
    cfg: TrainConfig,
    hp: dict[str, Any],
    env: Any,
    out: Path,
    algo_kwargs: dict[str, Any],
    policy: str,
) -> Any:
    """A seeded new model of ``cfg.algo``; writes ``config.json``."""
    from stable_baselines3.common.utils import set_random_seed

    cls = _algo_class(cfg.algo)
    set_random_seed(cfg.seed)
    try:
        model = cls(
            policy,
            env,
            seed=cfg.seed,
            verbose=0,
            device="cpu",
            tensorboard_log=str(out / "tb"),
            **algo_kwargs,
        )
    except (AssertionError, TypeError) as exc:  # SB3 checks its arguments with assert
        raise ValueError(
            f"hyperparameters rejected by {cls.__name__} ({cfg.hyperparams or 'bundled'}): "
            f"{exc or type(exc).__name__}"
        ) from None
    atomic_write_text(
        out / "config.json",
        json.dumps(
            {**asdict(cfg), "out_dir": str(out), "hyperparams_resolved": repr(hp)},
            default=str,
            indent=2,
        ),
    )
    return model


def _eval_callbacks(
    cfg: TrainConfig,
    hp: dict[str, Any],
    out: Path,
    eval_envs: int,
    rows: int,
    resume_step: int | None,
) -> list[Any]:
    """The common-random-number evaluation (best mean) and, after it, the best CVaR95
    model and the learning curve (:mod:`training.learners.selection`)."""
    eval_env = _build_env(cfg, hp, eval_envs, cfg.seed + 10_000, False)
    evaluation = make_eval_callback(
        eval_env,
        cfg.seed + 10_000,
        out_dir=out,
        resume_step=resume_step,
        n_eval_episodes=cfg.eval_episodes,
        eval_freq=max(1, cfg.eval_every // rows),
        deterministic=True,
        verbose=0,
    )
    return [evaluation, tail_callback(evaluation, out, resume=resume_step is not None)]


def _save_outputs(cfg: TrainConfig, hp: dict[str, Any], model: Any, out: Path) -> Path | None:
    """``model.zip``, the final checkpoint, ``vecnormalize.pkl`` (returned; None without
    normalisation) and ``policy.json``: what a player of the saved model needs."""
    atomic_save(out / "model.zip", model.save)
    last = checkpoints(out)
    if not last or int(last[-1].name.split("_")[1]) < model.num_timesteps:
        # The final state as a checkpoint too: ``--resume`` with more steps
        # continues from here rather than from the last periodic checkpoint.
        save_checkpoint(model, out)
    norm = find_vecnormalize(model.get_env())
    vn = save_vecnormalize(model.get_env(), out / "vecnormalize.pkl")
    atomic_write_text(
        out / "policy.json",
        json.dumps(
            {
                "algo": cfg.algo,
                "env_id": cfg.env_id,
                "frame_stack": int(hp.get("frame_stack", 1) or 1),
                "normalize": bool(norm is not None and norm.norm_obs),
                "env_kwargs": env_kwargs(hp),
            },
            indent=2,
        ),
    )
    return vn
