"""PPO settings of the central learner of per-agent gains, scaled from the scenario.

The default learner of ``compare`` on a per-agent scenario
(``action_mode="gain"``) is one central PPO policy on ``GainTuning-v0`` that
outputs all ``A = N`` gains.  Its settings follow from the episode length
``T`` (control intervals), the action size ``A`` and nothing tuned on one
preset:

* ``n_steps = T`` (clipped to ``[8, 512]``): a rollout holds whole episodes;
* ``n_envs``: the smallest multiple of 4 with ``n_envs n_steps >= 1280 A``
  (clipped to ``[16, 512]``): the rollout grows with the number of gains its
  advantage estimates must separate;
* ``batch_size = n_envs n_steps / 4`` (four minibatches), ``n_epochs = 10``,
  ``clip_range = 0.3``, ``learning_rate = 3e-4``, ``gae_lambda = 0.95``;
* ``gamma = 1 - 1 / (2 T)`` (clipped to ``[0.9, 0.999]``): the discount's
  horizon is twice the episode;
* ``log_std_init = log(0.7 / sqrt(A))`` (std clipped to ``[0.05, 0.5]``): the
  exploration noise of the whole gain vector, ``||std||``, stays 0.7 in action
  units whatever ``N`` (per gain it shrinks as ``1/sqrt(A)``; one noisy
  agent's gain perturbed by too much makes episodes explode);
* ``net_arch = [w, w]`` with ``w = max(64, 4 A)`` rounded up to a multiple
  of 16, ``tanh``; observations normalised, rewards not.

At ``hetero_ring10`` (``T = 50``, ``A = 10``) the rule gives the settings of
``training/hyperparams/ppo_agent_gains.yml`` (256 envs, 50 steps, batch
3200, ``gamma = 0.99``, std 0.22, ``[64, 64]``), which were tuned there by
hand; elsewhere it scales them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from consensus_env.scenario.spec import Scenario
from training.env_factory import GAIN_TUNING_ID
from training.outputs import atomic_write_text

__all__ = ["scaled_ppo_agent_gains", "write_scaled_hyperparams"]


def scaled_ppo_agent_gains(sc: Scenario) -> dict[str, Any]:
    """The RL Zoo settings block of the rule above for scenario ``sc``.

    Raises
    ------
    ValueError
        A scenario whose ``action_mode`` is not ``"gain"``.
    """
    if sc.action_mode != "gain":
        raise ValueError(
            "the scaled central learner learns per-agent gains: it needs action_mode='gain', "
            f"found {sc.action_mode!r}"
        )
    t, a = sc.max_steps, sc.num_agents
    n_steps = min(512, max(8, t))
    n_envs = 4 * math.ceil(1280 * a / n_steps / 4)
    n_envs = min(512, max(16, n_envs))
    gamma = min(0.999, max(0.9, 1.0 - 1.0 / (2.0 * t)))
    std = min(0.5, max(0.05, 0.7 / math.sqrt(a)))
    width = 16 * math.ceil(max(64, 4 * a) / 16)
    return {
        "n_envs": n_envs,
        "n_timesteps": 3e7,
        "policy": "MlpPolicy",
        "normalize": "dict(norm_obs=True, norm_reward=False)",
        "n_steps": n_steps,
        "batch_size": n_envs * n_steps // 4,
        "n_epochs": 10,
        "gamma": round(gamma, 6),
        "gae_lambda": 0.95,
        "learning_rate": 3e-4,
        "ent_coef": 0.0,
        "clip_range": 0.3,
        "policy_kwargs": (
            f"dict(net_arch=[{width}, {width}], activation_fn=nn.Tanh, "
            f"log_std_init={math.log(std):.4f})"
        ),
    }


def write_scaled_hyperparams(sc: Scenario, path: Path) -> Path:
    """Write :func:`scaled_ppo_agent_gains` as an RL Zoo-format file at ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    head = (
        f"# PPO settings scaled from scenario {sc.name!r} (T = {sc.max_steps} control "
        f"intervals, A = {sc.num_agents} gains) by training.scaled_hyperparams.\n"
    )
    atomic_write_text(path, head + yaml.safe_dump({GAIN_TUNING_ID: scaled_ppo_agent_gains(sc)}))
    return path
