"""Hyperparameters in RL Zoo's YAML format, parsed safely.

A file maps env ids to settings, as in ``rl-baselines3-zoo/hyperparams/ppo.yml``::

    consensus_env/GainTuning-v0:
      n_envs: 64
      n_timesteps: !!float 2e5
      policy: 'MlpPolicy'
      normalize: true
      n_steps: 32
      policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"

Files are read with :func:`consensus_env.safe_yaml.load_yaml_unique` (``yaml.safe_load``
with repeated keys refused; never an unsafe loader).  RL Zoo
writes ``policy_kwargs`` as a Python expression string; here it may be a YAML
mapping or such a string, which is parsed with :mod:`ast` -- only
``dict(...)`` of literals and a whitelist of ``nn.<Activation>`` names are
accepted; nothing is evaluated.
"""

from __future__ import annotations

import ast
import dataclasses
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

from consensus_env.safe_yaml import excerpt, load_yaml_unique

__all__ = [
    "ALGORITHMS",
    "check_learning_settings",
    "load_hyperparams",
    "parse_policy_kwargs",
    "read_config",
    "read_settings",
    "read_yaml_file",
]

#: Algorithms ``consensus-env train`` knows (see :mod:`training.learners.registry`).
ALGORITHMS = ("ppo", "sac", "td3", "recurrent_ppo")

#: Keys of a settings block that are not algorithm constructor arguments.
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "frame_stack")

T = TypeVar("T")

_ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid")


def parse_policy_kwargs(value: Any) -> dict[str, Any]:
    """``policy_kwargs`` from a mapping or an RL Zoo ``"dict(...)"`` string.

    Raises
    ------
    ValueError
        Anything but ``dict(key=literal, ...)`` with whitelisted activations.
    """
    import torch.nn as nn

    if value is None:
        return {}
    if isinstance(value, dict):
        out = dict(value)
    elif isinstance(value, str):
        try:
            tree = ast.parse(value.strip(), mode="eval").body
        except SyntaxError as exc:
            raise ValueError(
                f"policy_kwargs is not a valid expression: {excerpt(value)} ({exc})"
            ) from None
        if isinstance(tree, ast.Dict):
            out = {ast.literal_eval(k): v for k, v in zip(tree.keys, tree.values, strict=True)}
        elif (
            isinstance(tree, ast.Call)
            and isinstance(tree.func, ast.Name)
            and tree.func.id == "dict"
            and not tree.args
        ):
            out = {kw.arg: kw.value for kw in tree.keywords}
        else:
            raise ValueError(
                f"policy_kwargs must look like 'dict(key=value, ...)', found {excerpt(value)}"
            )
        for key, node in list(out.items()):
            if isinstance(node, ast.AST):
                out[key] = _literal_or_activation(node, value)
    else:
        raise ValueError(f"policy_kwargs must be a mapping or a string, found {excerpt(value)}")
    act = out.get("activation_fn")
    if isinstance(act, str):
        name = act.split(".")[-1]
        if name not in _ACTIVATIONS:
            raise ValueError(
                f"activation_fn must be one of nn.{_ACTIVATIONS}, found {excerpt(act)}"
            )
        out["activation_fn"] = getattr(nn, name)
    return out


def _literal_or_activation(node: ast.AST, text: str) -> Any:
    if (
        isinstance(node, ast.Attribute)
        and isinstance(node.value, ast.Name)
        and node.value.id in ("nn", "th.nn", "torch")
    ):
        return f"nn.{node.attr}"
    try:
        return ast.literal_eval(node)
    except ValueError:
        raise ValueError(
            f"policy_kwargs may hold only literals and nn.<Activation>, found "
            f"{excerpt(ast.unparse(node))} in {excerpt(text)}"
        ) from None


def _check_env_kwargs(path: Path, env_id: str, value: Any) -> None:
    """``env_kwargs`` are applied only as the observation options of NoisyConsensus-v0;
    anything else is refused (scenario fields belong in a scenario file)."""
    from consensus_env.envs.observations import OBSERVATION_OPTION_NAMES
    from consensus_env.envs.registration import NOISY_CONSENSUS_ID

    kwargs = parse_policy_kwargs(value) if isinstance(value, str) else value
    known = set(OBSERVATION_OPTION_NAMES)
    unknown = sorted(set(kwargs) - known) if isinstance(kwargs, dict) else []
    if env_id != NOISY_CONSENSUS_ID or not isinstance(kwargs, dict) or unknown:
        raise ValueError(
            f"{path}: env_kwargs of {env_id!r} are not applied by this harness except the "
            f"observation options {list(OBSERVATION_OPTION_NAMES)} of {NOISY_CONSENSUS_ID}; "
            f"put scenario fields in a scenario file (--scenario) instead, found {excerpt(value)}"
        )


#: Env ids whose settings are not RL Zoo input: the shared policy on the
#: PettingZoo env (one VecEnv row per agent), kept out of the files RL Zoo reads.
SHARED_POLICY_IDS = ("consensus_env/NoisyConsensus-v0",)


def default_file(algo: str, env_id: str | None = None) -> Path:
    """The bundled hyperparameter file of ``algo`` for ``env_id``.

    ``training/hyperparams/<algo>.yml`` (RL Zoo's format, read by RL Zoo as
    is) for Gymnasium ids; ``training/hyperparams/shared_policy/<algo>.yml``
    for :data:`SHARED_POLICY_IDS`.
    """
    root = resources.files("training") / "hyperparams"
    if env_id in SHARED_POLICY_IDS:
        root = root / "shared_policy"
    return Path(str(root / f"{algo}.yml"))


def read_yaml_file(path: Path, what: str, *, malformed: str) -> Any:
    """The YAML document in the file ``path``, read with
    :func:`~consensus_env.safe_yaml.load_yaml_unique` (safe, repeated keys refused).

    Parameters
    ----------
    path : Path
        The file.
    what : str
        What the file is, for the messages (``"sweep file"``).
    malformed : str
        The message of malformed YAML, formatted with ``path`` and ``exc``.

    Raises
    ------
    FileNotFoundError
        ``"<what> not found: <path>"``.
    ValueError
        Malformed YAML (``malformed``), or a document refused by ``load_yaml_unique``.
    """
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return load_yaml_unique(path.read_text(), f"{what} {path}")
    except yaml.YAMLError as exc:
        raise ValueError(malformed.format(path=path, exc=exc)) from None


def read_settings(
    algo: str, env_id: str, path: str | Path | None = None
) -> tuple[Path, dict[str, Any]]:
    """``(file, settings of env_id)`` from a YAML file keyed by env id, as read.

    The file is ``path``, or the bundled file of ``algo`` (:func:`default_file`).
    Every learner's settings file is read here (RL Zoo's format for SB3, the
    same layout for MAPPO); the caller checks the values.

    Raises
    ------
    ValueError
        Malformed YAML, not a mapping of env ids, missing env id, or its
        settings not a mapping.
    FileNotFoundError
        The file does not exist.
    """
    p = Path(path) if path is not None else default_file(algo, env_id)
    data = read_yaml_file(p, "hyperparameter file", malformed="malformed YAML in {path}: {exc}")
    if not isinstance(data, dict):
        raise ValueError(f"{p} must map env ids to settings, found {type(data).__name__}")
    if env_id not in data:
        raise ValueError(f"{p} has no settings for env id {env_id!r}; it has {sorted(data)}")
    block = data[env_id]
    if not isinstance(block, dict):
        raise ValueError(
            f"settings of {env_id!r} in {p} must be a mapping, found {excerpt(block)}"
        )
    return p, dict(block)


def read_config(
    cls: type[T],
    algo: str,
    env_id: str,
    path: str | Path | None,
    overrides: dict[str, Any],
    *,
    label: str,
) -> T:
    """``cls(**settings)``: the settings of ``env_id`` (:func:`read_settings`)
    updated by ``overrides``, for a learner whose settings are the fields of the
    dataclass ``cls`` (MAPPO's :class:`~training.learners.mappo_config.MAPPOConfig`).

    Raises
    ------
    ValueError
        As :func:`read_settings`, or keys that are not fields of ``cls``
        (named, with the fields; ``label`` names the learner).
    FileNotFoundError
        The file does not exist.
    """
    p, block = read_settings(algo, env_id, path)
    block = {**block, **overrides}
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(block) - known)
    if unknown:
        raise ValueError(
            f"unknown {label} settings {unknown} in {p}; expected some of {sorted(known)}"
        )
    return cls(**block)


def load_hyperparams(algo: str, env_id: str, path: str | Path | None = None) -> dict[str, Any]:
    """Settings of ``env_id`` for ``algo`` from an RL Zoo-format YAML file.

    Parameters
    ----------
    algo : str
        One of :data:`ALGORITHMS`.
    env_id : str
        Key in the file (e.g. ``"consensus_env/GainTuning-v0"``).
    path : path, optional
        File to read (default: the bundled file, :func:`default_file`).

    Raises
    ------
    ValueError
        Unknown algorithm, malformed YAML, missing env id or bad values.
    FileNotFoundError
        The file does not exist.
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; expected one of {ALGORITHMS}")
    p, out = read_settings(algo, env_id, path)
    if out.get("env_kwargs"):
        _check_env_kwargs(p, env_id, out["env_kwargs"])
    if "n_timesteps" in out:
        raw = out["n_timesteps"]
        try:
            total = float(raw)
        except (TypeError, ValueError):
            raise ValueError(f"{p}: n_timesteps must be a number, found {excerpt(raw)}") from None
        if not (np.isfinite(total) and 1 <= total <= 2**62):
            raise ValueError(f"{p}: n_timesteps must be in [1, 2**62], found {excerpt(raw)}")
        out["n_timesteps"] = int(total)
    if "n_envs" in out and (not isinstance(out["n_envs"], int) or out["n_envs"] < 1):
        raise ValueError(f"n_envs must be a positive integer, found {excerpt(out['n_envs'])}")
    out["policy_kwargs"] = parse_policy_kwargs(out.get("policy_kwargs"))
    if isinstance(out.get("normalize"), str):
        # RL Zoo writes e.g. normalize: "dict(norm_obs=True, norm_reward=False)".
        out["normalize"] = parse_policy_kwargs(out["normalize"])
    check_learning_settings(out, f"{p}: ")
    return out


def _in_range(where: str, name: str, value: Any, low: float, high: float, open_low: bool) -> None:
    ok = not isinstance(value, bool) and isinstance(value, int | float | np.integer | np.floating)
    ok = ok and bool(np.isfinite(value)) and (value > low if open_low else value >= low)
    if not (ok and value <= high):
        lo = f"({low}" if open_low else f"[{low}"
        raise ValueError(
            f"{where}{name} must be a number in {lo}, {high}], found {excerpt(value)}"
        )


def check_learning_settings(hp: dict[str, Any], where: str = "") -> None:
    """Refuse settings that SB3 accepts but that train nonsense without a word.

    ``gamma`` and ``gae_lambda`` in ``[0, 1]`` (a discount above 1 sums a
    growing series); ``normalize``'s ``clip_obs`` / ``clip_reward`` ``> 0``
    (``clip_obs = -1`` turns every observation into ``-1``), its ``gamma`` in
    ``[0, 1]`` and ``epsilon > 0``; ``policy_kwargs``' ``net_arch`` layers
    positive integers (a layer of width 0 or -5 is no network), as a list or
    as ``dict(pi=[...], vf=[...], qf=[...])``.

    Raises
    ------
    ValueError
        Naming the setting, the range and the value found.
    """
    for name in ("gamma", "gae_lambda"):
        if name in hp:
            _in_range(where, name, hp[name], 0.0, 1.0, False)
    norm = hp.get("normalize")
    if isinstance(norm, dict):
        for name in ("clip_obs", "clip_reward", "epsilon"):
            if name in norm:
                _in_range(where, f"normalize {name}", norm[name], 0.0, np.inf, True)
        if "gamma" in norm:
            _in_range(where, "normalize gamma", norm["gamma"], 0.0, 1.0, False)
    arch = (hp.get("policy_kwargs") or {}).get("net_arch")
    if arch is None:
        return
    layers = (
        {"net_arch": arch}
        if not isinstance(arch, dict)
        else {f"net_arch {k}": v for k, v in arch.items()}
    )
    for name, widths in layers.items():
        good = isinstance(widths, list | tuple) and all(
            isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in widths
        )
        if not good:
            raise ValueError(
                f"{where}policy_kwargs {name} must be a list of layer widths (integers >= 1), "
                f"found {excerpt(widths)}"
            )
