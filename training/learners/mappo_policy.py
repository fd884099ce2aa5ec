"""A trained MAPPO actor played back as a :class:`~agents.base.Policy`.

:func:`load_mappo_policy` rebuilds the actor that ``policy.json`` describes
(:func:`training.learners.mappo_networks.networks`) and loads the weights
with ``weights_only=True``; :class:`TorchRLPolicy` plays its mean action on
the per-agent env of the evaluation harness, and refuses observations of
another shape (another graph or observation options) by name.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Policy, StepContext
from training.learners.mappo_config import MAPPOConfig
from training.learners.mappo_networks import networks, require_torchrl

__all__ = ["TorchRLPolicy", "load_mappo_policy"]


class TorchRLPolicy(Policy):
    """A trained MAPPO actor as a :class:`~agents.base.Policy` (deterministic: the mean action).

    Parameters
    ----------
    actor : ProbabilisticActor
        The TorchRL actor (shared parameters, one agent's observation each).
    observation_options : dict
        The env options it was trained with (rebuilt by the evaluation).
    """

    #: It acts on the per-agent env (``evaluate`` checks it against the scenario).
    multi_agent = True

    def __init__(
        self,
        actor: Any,
        observation_options: dict[str, Any],
        name: str = "MAPPO",
        *,
        obs_dim: int | None = None,
        n_agents: int | None = None,
        source: Path | None = None,
    ):
        self.actor = actor
        self.observation_options = {
            k: v for k, v in observation_options.items() if k != "reward_scope"
        }
        self.name = name
        # What the actor was trained on: an observation of another length (another
        # graph's degree) would fail deep inside the network; the GNN actor also
        # fixes the number of agents.
        self._obs_dim, self._n_agents, self._source = obs_dim, n_agents, source

    def _check_fits(self, shape: tuple[int, ...]) -> None:
        want_d, want_n = self._obs_dim, self._n_agents
        if (want_d is None or shape[-1] == want_d) and (want_n is None or shape[-2] == want_n):
            return
        trained = f"observations of length {want_d}" + (
            f" from {want_n} agents" if want_n is not None else ""
        )
        raise ValueError(
            f"MAPPO weights {self._source or self.name} were trained on {trained}; this "
            f"scenario gives {shape[-2]} agents with observations of length {shape[-1]} "
            "(another graph or observation options): evaluate it on the scenario it was "
            "trained on"
        )

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        o = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        self._check_fits(tuple(o.shape))
        td = TensorDict({("agent", "observation"): o}, batch_size=o.shape[:1])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.actor(td)
        return out.get(("agent", "action")).numpy().astype(np.float32)


def load_mappo_policy(model_path: Path, *, name: str = "MAPPO") -> TorchRLPolicy:
    """The actor saved by :func:`train_mappo` (``policy.json`` beside it)."""
    require_torchrl()
    import torch

    model_path = Path(model_path)
    if not model_path.is_file():
        raise FileNotFoundError(f"MAPPO weights not found: {model_path}")
    meta_path = model_path.parent / "policy.json"
    if not meta_path.is_file():
        raise FileNotFoundError(
            f"{meta_path} not found: MAPPO weights need the policy.json beside them"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{meta_path} is unreadable: {exc}") from None
    if not isinstance(meta, dict) or meta.get("algo") != "mappo":
        raise ValueError(f"{meta_path} is not a MAPPO run")
    need = ("config", "obs_dim", "act_dim", "n_agents", "env_kwargs")
    missing = [k for k in need if k not in meta]
    if missing or not isinstance(meta["config"], dict):
        raise ValueError(
            f"{meta_path} lacks {missing or ['a config mapping']}; expected the policy.json "
            "that train --algo mappo writes"
        )
    known = {f.name for f in fields(MAPPOConfig)}
    try:
        cfg = MAPPOConfig(**{k: v for k, v in meta["config"].items() if k in known})
        actor, _ = networks(
            meta["obs_dim"],
            meta["act_dim"],
            meta["n_agents"],
            cfg,
            meta.get("state_dim", 0),
            meta.get("neighbours"),
        )
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{meta_path} describes no valid MAPPO actor: {exc}") from None
    try:
        state = torch.load(model_path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types (UnpicklingError, RuntimeError, EOFError)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(
            f"MAPPO weights {model_path} are corrupt or not a weights file: {first}"
        ) from None
    if not isinstance(state, dict) or "actor" not in state:
        raise ValueError(
            f"MAPPO weights {model_path} hold no 'actor' (expected train --algo mappo's mappo.pt)"
        )
    try:
        actor.load_state_dict(state["actor"])
    except (RuntimeError, TypeError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise ValueError(f"MAPPO weights {model_path} do not fit {meta_path}: {first}") from None
    return TorchRLPolicy(
        actor,
        meta["env_kwargs"],
        name=name,
        obs_dim=int(meta["obs_dim"]),
        n_agents=int(meta["n_agents"]) if meta.get("neighbours") is not None else None,
        source=model_path,
    )
