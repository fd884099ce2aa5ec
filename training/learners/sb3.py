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
  equals an uninterrupted run with the same seed;
* :class:`~stable_baselines3.common.callbacks.EvalCallback` on a separately
  seeded environment, keeping the best model as ``<out>/best_model.zip``;
* the final model ``<out>/model.zip`` with ``<out>/vecnormalize.pkl``.

Security: SB3 model files (``.zip``) and the ``.pkl`` files written here are
**pickles**; loading one runs code from it.  Load only files from a trusted
source.
"""

from __future__ import annotations

import json
import pickle
import random
import time
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training.env_factory import ENV_IDS, make_sb3_env, resolve_scenario
from training.hyperparams import ALGORITHMS, ZOO_KEYS, load_hyperparams
from training.learners.eval_history import make_eval_callback
from training.learners.selection import tail_callback
from training.outputs import (
    atomic_save,
    atomic_write_bytes,
    atomic_write_text,
    check_pickle_trusted,
)
from training.progress import training_progress
from training.rundir import claim_run_folder

__all__ = ["TrainConfig", "TrainResult", "load_checkpoint_model", "train"]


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


def _rng_state() -> dict[str, Any]:
    import torch

    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - SB3 shuffles minibatches with it
        "torch": torch.get_rng_state(),
    }


def _set_rng_state(state: dict[str, Any]) -> None:
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])


def _checkpoints(out_dir: Path) -> list[Path]:
    root = out_dir / "checkpoints"
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.name.startswith("step_") and (p / "done").exists()]
    return sorted(found, key=lambda p: int(p.name.split("_")[1]))


def _env_layers(env: Any) -> list[Any]:
    """The VecEnv and its wrappers below VecNormalize, outermost first."""
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    layers = []
    while True:
        if not isinstance(env, VecNormalize):
            layers.append(env)
        if not isinstance(env, VecEnvWrapper):
            return layers
        env = env.venv


def _find_vecnormalize(env: Any) -> Any:
    """The VecNormalize wrapper in ``env``'s wrapper chain, or ``None``."""
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    while True:
        if isinstance(env, VecNormalize):
            return env
        if not isinstance(env, VecEnvWrapper):
            return None
        env = env.venv


def _layer_state(layer: Any) -> dict[str, Any]:
    from stable_baselines3.common.vec_env import VecEnvWrapper

    if not isinstance(layer, VecEnvWrapper):
        return dict(layer.__dict__)
    # Wrappers keep a dict of class members (unpicklable) and their inner env,
    # which is saved as a layer of its own.
    return {k: v for k, v in layer.__dict__.items() if k not in ("class_attributes", "venv")}


def _save_checkpoint(model: Any, out_dir: Path) -> Path:
    """Everything needed to continue exactly: model, env state, RNG states."""

    path = out_dir / "checkpoints" / f"step_{model.num_timesteps}"
    path.mkdir(parents=True, exist_ok=True)
    # Each file atomically (a full disk leaves no truncated file), ``done`` last:
    # a checkpoint without ``done`` is never resumed from.
    atomic_save(path / "model.zip", model.save)
    env = model.get_env()
    vn = _find_vecnormalize(env)
    if vn is not None:
        atomic_save(path / "vecnormalize.pkl", lambda tmp: vn.save(str(tmp)))
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        atomic_save(path / "replay_buffer.pkl", model.save_replay_buffer)
    state = {
        "num_timesteps": model.num_timesteps,
        "episode_num": model._episode_num,
        "last_obs": model._last_obs,
        "last_original_obs": getattr(model, "_last_original_obs", None),
        "last_episode_starts": model._last_episode_starts,
        "ep_info_buffer": list(model.ep_info_buffer or []),
        "ep_success_buffer": list(model.ep_success_buffer or []),
        # RecurrentPPO: the LSTM states of the rollout in progress.
        "last_lstm_states": getattr(model, "_last_lstm_states", None),
        "rng": _rng_state(),
        # Off-policy warm-up samples actions from the action space's own generator.
        "action_space_rng": model.action_space.np_random.bit_generator.state,
        # VecNormalize.save leaves out the running discounted returns.
        "vecnormalize_returns": vn.returns.copy() if vn is not None else None,
        "env_layers": [_layer_state(layer) for layer in _env_layers(env)],
    }
    atomic_write_bytes(path / "state.pkl", pickle.dumps(state))
    atomic_write_text(path / "done", "ok")
    return path


def load_checkpoint_model(algo: str, path: Path, env: Any = None) -> Any:
    """Load an SB3 model file, turning a missing or corrupt file into a clear error.

    The file is a pickle: load only trusted files.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"model file {path} is corrupt: not an SB3 zip archive")
    try:
        return _algo_class(algo).load(path, env=env, device="cpu", force_reset=False)
    except (
        zipfile.BadZipFile,
        KeyError,
        EOFError,
        pickle.UnpicklingError,
        RuntimeError,
        AssertionError,  # SB3 asserts the archive's contents
        AttributeError,  # another algorithm's model (policy.json naming the wrong one)
        TypeError,
        ValueError,
    ) as exc:
        why = str(exc) or type(exc).__name__
        raise ValueError(f"model file {path} is corrupt or not a {algo} model: {why}") from None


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
                # env and the RNGs are in a state that ``_resume`` can restore exactly.
                if self.model.num_timesteps - self.last_saved >= self.every:
                    _save_checkpoint(self.model, self.out_dir)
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
    from stable_baselines3.common.utils import set_random_seed

    rows = int(env.num_envs)  # VecEnv rows (see train)
    cls = _algo_class(cfg.algo)
    resume_step = None
    if resume:
        # The latest state: the end-of-run checkpoint when the run finished, so a
        # resumed run redoes no steps and TensorBoard gets no step twice.
        ckpts = _checkpoints(out)
        if not ckpts:
            raise FileNotFoundError(
                f"--resume: no complete checkpoint under {out / 'checkpoints'}"
            )
        ck = ckpts[-1]
        model = _resume(cfg, ck, env)
        resume_step = int(model.num_timesteps)
    else:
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
    callbacks = [_Budget(out, cfg.checkpoint_every, cfg.budget_seconds), *callbacks]
    best = None
    if cfg.eval_every > 0:
        eval_env = _build_env(cfg, hp, min(n_envs, cfg.eval_episodes), cfg.seed + 10_000, False)
        callbacks.append(
            make_eval_callback(
                eval_env,
                cfg.seed + 10_000,
                out_dir=out,
                resume_step=resume_step,
                n_eval_episodes=cfg.eval_episodes,
                eval_freq=max(1, cfg.eval_every // rows),
                deterministic=True,
                verbose=0,
            )
        )
        # Beside the best mean: the best CVaR95 model and the learning curve.
        callbacks.append(tail_callback(callbacks[-1], out, resume=resume))
        best = out / "best_model.zip"
    remaining = max(0, total - model.num_timesteps)
    if cfg.progress_bar:
        callbacks.append(training_progress(remaining, cfg.budget_seconds))
    t0 = time.perf_counter()
    if remaining:
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(callbacks),
            reset_num_timesteps=not resume,
            tb_log_name=cfg.algo,
        )
    wall = time.perf_counter() - t0
    atomic_save(out / "model.zip", model.save)
    last = _checkpoints(out)
    if not last or int(last[-1].name.split("_")[1]) < model.num_timesteps:
        # The final state as a checkpoint too: ``--resume`` with more steps
        # continues from here rather than from the last periodic checkpoint.
        _save_checkpoint(model, out)
    vn = None
    norm = _find_vecnormalize(model.get_env())
    if norm is not None:
        vn = out / "vecnormalize.pkl"
        atomic_save(vn, lambda tmp: norm.save(str(tmp)))
    # What a player of the saved model needs besides the model and statistics.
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
    return TrainResult(
        out_dir=out,
        model_path=out / "model.zip",
        vecnormalize_path=vn,
        best_model_path=best if best is not None and best.exists() else None,
        timesteps=int(model.num_timesteps),
        wall_seconds=wall,
    )


def _resume(cfg: TrainConfig, ck: Path, env: Any) -> Any:
    from stable_baselines3.common.vec_env import VecNormalize

    state_file = ck / "state.pkl"
    if not state_file.is_file():
        raise ValueError(f"checkpoint {ck} is incomplete: state.pkl missing")
    for pkl in (state_file, ck / "vecnormalize.pkl", ck / "replay_buffer.pkl"):
        if pkl.exists():
            check_pickle_trusted(pkl, trust=cfg.trust_pickles)
    try:
        with open(state_file, "rb") as fh:
            state = pickle.load(fh)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError) as exc:
        raise ValueError(f"checkpoint file {state_file} is corrupt: {exc}") from None
    layers = _env_layers(env)
    if len(layers) != len(state["env_layers"]):
        raise ValueError(f"checkpoint {ck} was written for a different environment stack")
    for layer, saved in zip(layers, state["env_layers"], strict=True):
        layer.__dict__.update(saved)
    vn = _find_vecnormalize(env)
    if vn is not None:
        stats = VecNormalize.load(str(ck / "vecnormalize.pkl"), vn.venv)
        vn.obs_rms, vn.ret_rms = stats.obs_rms, stats.ret_rms
        vn.returns = state["vecnormalize_returns"]
    model = load_checkpoint_model(cfg.algo, ck / "model.zip", env=env)
    if (ck / "replay_buffer.pkl").exists():
        model.load_replay_buffer(ck / "replay_buffer.pkl")
    model.num_timesteps = state["num_timesteps"]
    model._episode_num = state["episode_num"]
    model._last_obs = state["last_obs"]
    if state["last_original_obs"] is not None:
        model._last_original_obs = state["last_original_obs"]
    model._last_episode_starts = state["last_episode_starts"]
    if state.get("last_lstm_states") is not None:
        model._last_lstm_states = state["last_lstm_states"]
    from collections import deque

    model.ep_info_buffer = deque(state["ep_info_buffer"], maxlen=100)
    model.ep_success_buffer = deque(state["ep_success_buffer"], maxlen=100)
    _set_rng_state(state["rng"])
    model.action_space.np_random.bit_generator.state = state["action_space_rng"]
    model.tensorboard_log = str(Path(cfg.out_dir) / "tb")
    return model
