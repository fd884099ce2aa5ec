"""The stable-baselines3 algorithms ``consensus-env train --algo`` knows, and where they come from.

Every one is a library class (none is home-made): stable-baselines3's
``PPO``, ``SAC`` and ``TD3``, and sb3-contrib's ``RecurrentPPO`` (an LSTM
actor-critic: the policy keeps a memory of past intervals instead of a
frame stack).  On the per-agent ``NoisyConsensus-v0`` (its shared-policy
VecEnv, one row per agent) only the on-policy learners apply; each row keeps
its own LSTM state there, so every agent has its own memory under one set of
shared weights.  :mod:`training.learners.registry` puts them beside the other
learners.
"""

from __future__ import annotations

import importlib

__all__ = ["LEARNERS", "SHARED_POLICY_LEARNERS", "is_recurrent", "learner_class"]

#: SB3 algo -> (module, class, extra that installs it).
LEARNERS: dict[str, tuple[str, str, str | None]] = {
    "ppo": ("stable_baselines3", "PPO", None),
    "sac": ("stable_baselines3", "SAC", None),
    "td3": ("stable_baselines3", "TD3", None),
    "recurrent_ppo": ("sb3_contrib", "RecurrentPPO", "contrib"),
}

#: Learners that train the shared-parameter policy of NoisyConsensus-v0.
SHARED_POLICY_LEARNERS = ("ppo", "recurrent_ppo")

_GAIN_TUNING = "consensus_env/GainTuning-v0"
_NOISY_CONSENSUS = "consensus_env/NoisyConsensus-v0"


def is_recurrent(algo: str) -> bool:
    """Whether the learner's policy carries a hidden state between steps."""
    return algo == "recurrent_ppo"


def learner_class(algo: str) -> type:
    """The library class of the SB3 ``algo``.

    Raises
    ------
    ValueError
        Unknown algorithm, or its library is not installed (the message names
        the extra to install).
    """
    if algo not in LEARNERS:
        raise ValueError(f"unknown algorithm {algo!r}; expected one of {tuple(LEARNERS)}")
    module, name, extra = LEARNERS[algo]
    try:
        mod = importlib.import_module(module)
    except ImportError:
        hint = f'pip install -e ".[{extra}]"' if extra else f"pip install {module}"
        raise ValueError(
            f"algorithm {algo!r} needs {module.replace('_', '-')}, which is not installed: {hint}"
        ) from None
    return getattr(mod, name)
