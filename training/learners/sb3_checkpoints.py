"""Checkpoints of SB3 runs that resume exactly, and the loading of SB3 model files.

A checkpoint ``<out>/checkpoints/step_<n>/`` holds the model, the
VecNormalize statistics (and its running discounted returns, which
``VecNormalize.save`` leaves out), an off-policy learner's replay buffer,
the environment's full state (every VecEnv layer below VecNormalize:
episode states and random generators), the last observation, the episode
buffers, RecurrentPPO's LSTM states and the Python, NumPy, torch and
action-space RNG states -- everything :func:`resume_checkpoint` needs to
continue exactly as an uninterrupted run with the same seed.  Each file is
written atomically and ``done`` last: a checkpoint without ``done`` is never
resumed from.

Security: model files (``.zip``) and the ``.pkl`` files are **pickles**;
loading one runs code from it.  ``state.pkl``, ``vecnormalize.pkl`` and
``replay_buffer.pkl`` are loaded only when trusted.
"""

from __future__ import annotations

import pickle
import random
import zipfile
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from training.learners.sb3_algorithms import learner_class
from training.outputs import (
    atomic_save,
    atomic_write_bytes,
    atomic_write_text,
    check_pickle_trusted,
    record_output,
)

__all__ = [
    "checkpoints",
    "env_layers",
    "find_vecnormalize",
    "load_checkpoint_model",
    "resume_checkpoint",
    "save_checkpoint",
    "save_vecnormalize",
    "stats_file_for",
]

#: The statistics of a run's final model (``model.zip``) and of a checkpoint.
VECNORMALIZE = "vecnormalize.pkl"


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


def checkpoints(out_dir: Path) -> list[Path]:
    root = out_dir / "checkpoints"
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.name.startswith("step_") and (p / "done").exists()]
    return sorted(found, key=lambda p: int(p.name.split("_")[1]))


def env_layers(env: Any) -> list[Any]:
    """The VecEnv and its wrappers below VecNormalize, outermost first."""
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    layers = []
    while True:
        if not isinstance(env, VecNormalize):
            layers.append(env)
        if not isinstance(env, VecEnvWrapper):
            return layers
        env = env.venv


def find_vecnormalize(env: Any) -> Any:
    """The VecNormalize wrapper in ``env``'s wrapper chain, or ``None``."""
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    while True:
        if isinstance(env, VecNormalize):
            return env
        if not isinstance(env, VecEnvWrapper):
            return None
        env = env.venv


def stats_file_for(model_path: Path) -> Path:
    """The file that holds the VecNormalize statistics a model file was saved with.

    ``vecnormalize.pkl`` beside a ``model.zip`` (the final model, a
    checkpoint's model), else ``<stem>_vecnormalize.pkl`` beside it
    (``best_model_vecnormalize.pkl`` beside ``best_model.zip``): the
    statistics of the moment the model was selected, as RL Zoo keeps a
    ``vecnormalize.pkl`` beside its ``best_model.zip``.
    """
    model_path = Path(model_path)
    if model_path.name == "model.zip":
        return model_path.with_name(VECNORMALIZE)
    return model_path.with_name(f"{model_path.stem}_{VECNORMALIZE}")


def save_vecnormalize(env: Any, path: Path) -> Path | None:
    """Write the statistics of the VecNormalize in ``env``'s wrapper chain to ``path``
    (listed in the run folder's ``run.json`` first, then written atomically); returns
    ``path``, or ``None`` when ``env`` does not normalise."""
    vn = find_vecnormalize(env)
    if vn is None:
        return None
    record_output(path)  # a run killed mid-write still lists it
    return atomic_save(path, lambda tmp: vn.save(str(tmp)))


def layer_state(layer: Any) -> dict[str, Any]:
    from stable_baselines3.common.vec_env import VecEnvWrapper

    if not isinstance(layer, VecEnvWrapper):
        return dict(layer.__dict__)
    # Wrappers keep a dict of class members (unpicklable) and their inner env,
    # which is saved as a layer of its own.
    return {k: v for k, v in layer.__dict__.items() if k not in ("class_attributes", "venv")}


def save_checkpoint(model: Any, out_dir: Path) -> Path:
    """Everything needed to continue exactly: model, env state, RNG states."""

    path = out_dir / "checkpoints" / f"step_{model.num_timesteps}"
    path.mkdir(parents=True, exist_ok=True)
    # Each file atomically (a full disk leaves no truncated file), ``done`` last:
    # a checkpoint without ``done`` is never resumed from.
    atomic_save(path / "model.zip", model.save)
    env = model.get_env()
    vn = find_vecnormalize(env)
    save_vecnormalize(env, path / VECNORMALIZE)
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
        "env_layers": [layer_state(layer) for layer in env_layers(env)],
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
        return learner_class(algo).load(path, env=env, device="cpu", force_reset=False)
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


def resume_checkpoint(ck: Path, env: Any, *, algo: str, out_dir: Path, trust_pickles: bool) -> Any:
    """The model of checkpoint ``ck`` on ``env``, with the env's, the normaliser's and
    the RNGs' states restored as they were when it was written (pickles only when
    trusted: :func:`training.outputs.check_pickle_trusted`)."""
    from stable_baselines3.common.vec_env import VecNormalize

    state_file = ck / "state.pkl"
    if not state_file.is_file():
        raise ValueError(f"checkpoint {ck} is incomplete: state.pkl missing")
    for pkl in (state_file, ck / "vecnormalize.pkl", ck / "replay_buffer.pkl"):
        if pkl.exists():
            check_pickle_trusted(pkl, trust=trust_pickles)
    try:
        with open(state_file, "rb") as fh:
            state = pickle.load(fh)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError) as exc:
        raise ValueError(f"checkpoint file {state_file} is corrupt: {exc}") from None
    layers = env_layers(env)
    if len(layers) != len(state["env_layers"]):
        raise ValueError(f"checkpoint {ck} was written for a different environment stack")
    for layer, saved in zip(layers, state["env_layers"], strict=True):
        layer.__dict__.update(saved)
    vn = find_vecnormalize(env)
    if vn is not None:
        stats = VecNormalize.load(str(ck / "vecnormalize.pkl"), vn.venv)
        vn.obs_rms, vn.ret_rms = stats.obs_rms, stats.ret_rms
        vn.returns = state["vecnormalize_returns"]
    model = load_checkpoint_model(algo, ck / "model.zip", env=env)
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
    model.ep_info_buffer = deque(state["ep_info_buffer"], maxlen=100)
    model.ep_success_buffer = deque(state["ep_success_buffer"], maxlen=100)
    _set_rng_state(state["rng"])
    model.action_space.np_random.bit_generator.state = state["action_space_rng"]
    model.tensorboard_log = str(Path(out_dir) / "tb")
    return model
