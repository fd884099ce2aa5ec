"""The settings of a MAPPO run (:class:`MAPPOConfig`), their checks, and the file reader.

A settings file is keyed by env id, in the layout of the SB3 files
(``training/hyperparams/shared_policy/mappo.yml``); it is read by the one
settings reader of :mod:`training.hyperparams` (:func:`~training.hyperparams.read_config`).
The checks refuse values in which PPO would train silently on nonsense: a
discount or GAE ``lambda`` outside ``[0, 1]``, a non-positive learning rate,
clip range or ``obs_scale``, sizes below 1, a minibatch that does not divide
the batch.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ACTORS",
    "CRITIC_INPUTS",
    "EVAL_OFFSET",
    "MAPPOConfig",
    "MAPPOResult",
    "mappo_config",
    "run_settings",
]


#: What the centralised critic reads.
CRITIC_INPUTS = ("observations", "state")
#: Actor networks: a per-agent MLP, or message passing over the graph (training.learners.gnn).
ACTORS = ("mlp", "gnn")
#: Evaluation episodes are seeded from ``seed + EVAL_OFFSET`` (as in ``training.learners.sb3``).
EVAL_OFFSET = 10_000


@dataclass
class MAPPOConfig:
    """Settings of a MAPPO run (defaults: TorchRL's multi-agent PPO tutorial, scaled down).

    ``env_kwargs`` are the ParallelEnv's keyword options (observation options,
    ``reward_scope``); with ``obs_norm`` each input feature of the networks is
    standardised by its mean and standard deviation over one batch of episodes
    of the initial actor (seeded ``seed + 20_000``; fixed afterwards and saved
    with the weights), else ``obs_scale`` divides every feature (they hold log
    features up to 50); ``init_scale`` is the
    actor's initial standard deviation before the tanh squashing (small: wide
    exploration of the gains makes episodes diverge).  ``reward_clip`` bounds
    the per-step rewards the learner trains on from below (``max(r, -c)``): the
    returns of exploring policies are heavy-tailed (a few diverging episodes
    dominate every batch); evaluation always uses the true reward.  Frames are env
    frames: one step of one episode, ``N`` agent-steps.  ``num_envs`` episodes
    run in parallel; ``frames_per_batch`` must be a multiple of it.
    ``torch_threads`` is torch's intra-op thread count during the run (restored
    after): the networks are small, and on a busy machine a second thread makes
    each of their operations up to 100 times slower (measured: ``tanh`` on a
    (40, 10, 64) tensor, 17 us with one thread, 1.7 ms with two under load).
    """

    scenario: Any = "hetero_ring10"
    out_dir: Path = Path("runs/mappo")
    env_kwargs: dict[str, Any] = field(
        default_factory=lambda: {"share_reciprocal": True, "link_stats": True, "agent_id": True}
    )
    total_frames: int = 200_000
    budget_seconds: float | None = None
    num_envs: int = 40
    frames_per_batch: int = 2_000
    num_epochs: int = 5
    minibatch_size: int = 500
    learning_rate: float = 3e-4
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.0
    hidden: int = 64
    depth: int = 2
    obs_scale: float = 10.0
    init_scale: float = 0.2
    obs_norm: bool = True
    reward_clip: float | None = None
    critic_input: str = "observations"
    actor: str = "mlp"
    gnn_rounds: int = 1
    normalize_advantage: bool = False
    eval_every: int = 20_000
    eval_episodes: int = 128
    torch_threads: int = 1
    seed: int = 0

    def validate(self) -> None:
        """Positive sizes, a minibatch that divides the batch, a batch of whole env steps."""
        for name in (
            "total_frames",
            "num_envs",
            "frames_per_batch",
            "num_epochs",
            "minibatch_size",
            "eval_episodes",
            "torch_threads",
            "hidden",
            "depth",
        ):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ValueError(f"{name} must be a positive integer, found {val!r}")
        if isinstance(self.eval_every, bool) or not isinstance(self.eval_every, int):
            raise ValueError(f"eval_every must be an integer >= 0, found {self.eval_every!r}")
        if self.eval_every < 0:
            raise ValueError(f"eval_every must be an integer >= 0, found {self.eval_every!r}")
        if self.frames_per_batch % self.minibatch_size:
            raise ValueError(
                f"minibatch_size ({self.minibatch_size}) must divide frames_per_batch "
                f"({self.frames_per_batch})"
            )
        if self.frames_per_batch % self.num_envs:
            raise ValueError(
                f"frames_per_batch ({self.frames_per_batch}) must be a multiple of num_envs "
                f"({self.num_envs})"
            )
        if self.actor not in ACTORS:
            raise ValueError(f"actor must be one of {ACTORS}, found {self.actor!r}")
        if isinstance(self.gnn_rounds, bool) or not isinstance(self.gnn_rounds, int):
            raise ValueError(f"gnn_rounds must be an integer >= 0, found {self.gnn_rounds!r}")
        if self.gnn_rounds < 0:
            raise ValueError(f"gnn_rounds must be an integer >= 0, found {self.gnn_rounds!r}")
        if self.critic_input not in CRITIC_INPUTS:
            raise ValueError(
                f"critic_input must be one of {CRITIC_INPUTS}, found {self.critic_input!r}"
            )
        val = self.init_scale
        if isinstance(val, bool) or not isinstance(val, int | float) or not val > 0:
            raise ValueError(f"init_scale must be a number > 0, found {val!r}")
        if self.reward_clip is not None and (
            isinstance(self.reward_clip, bool)
            or not isinstance(self.reward_clip, int | float)
            or not self.reward_clip > 0
        ):
            clip = self.reward_clip
            raise ValueError(f"reward_clip must be None or a number > 0, found {clip!r}")
        b = self.budget_seconds
        if b is not None and (isinstance(b, bool) or not isinstance(b, int | float) or not b > 0):
            raise ValueError(f"budget_seconds must be a number > 0, found {b!r}")
        _check_numbers(self)


def _check_numbers(cfg: MAPPOConfig) -> None:
    """The learning settings: ranges in which PPO means what it says (a gamma of
    2, a negative learning rate or a zero ``obs_scale`` would train silently)."""

    def real(name: str, low: float, high: float, *, open_low: bool = False) -> None:
        v = getattr(cfg, name)
        ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
        ok = ok and (v > low if open_low else v >= low) and v <= high
        if not ok:
            lo = f"({low}" if open_low else f"[{low}"
            raise ValueError(f"{name} must be a number in {lo}, {high}], found {v!r}")

    real("learning_rate", 0.0, math.inf, open_low=True)
    real("gamma", 0.0, 1.0)
    real("lmbda", 0.0, 1.0)
    real("clip_epsilon", 0.0, math.inf, open_low=True)
    real("entropy_coef", 0.0, math.inf)
    real("obs_scale", 0.0, math.inf, open_low=True)
    for name, low in (("hidden", 1), ("depth", 1), ("seed", 0)):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValueError(f"{name} must be an integer >= {low}, found {v!r}")
    if not isinstance(cfg.env_kwargs, dict):
        raise ValueError(
            f"env_kwargs must be a mapping of ParallelEnv options, found {cfg.env_kwargs!r}"
        )


@dataclass(frozen=True)
class MAPPOResult:
    """Where the run left its files (``model_path``: the best evaluated actor, if any)."""

    out_dir: Path
    model_path: Path
    frames: int
    agent_steps: int
    wall_seconds: float


def mappo_config(path: Path | None = None, **overrides: Any) -> MAPPOConfig:
    """A :class:`MAPPOConfig` from a YAML file keyed by env id (default: the bundled
    ``training/hyperparams/shared_policy/mappo.yml``) and keyword overrides.

    Raises
    ------
    ValueError
        Malformed file, missing env id or unknown keys.
    """
    from consensus_env.envs.registration import NOISY_CONSENSUS_ID
    from training.hyperparams import read_config

    return read_config(MAPPOConfig, "mappo", NOISY_CONSENSUS_ID, path, overrides, label="MAPPO")


def run_settings(cfg: MAPPOConfig) -> dict[str, Any]:
    """The settings a run records (``policy.json`` and the run folder's identity):
    every field but the run folder and the scenario (recorded on their own)."""
    return {k: v for k, v in asdict(cfg).items() if k not in ("out_dir", "scenario")}
