"""BenchMARL's MAPPO, IPPO and MADDPG as learners of ``compare`` (``--algo benchmarl:<name>``).

BenchMARL (``pip install --no-deps benchmarl``) trains on the ParallelEnv
through :class:`training.benchmarl_task.NoisyConsensusClass` with the
comparison's resolved scenario.  Its settings are BenchMARL's own defaults
(``ExperimentConfig``, the algorithm's and ``MlpConfig``'s YAML files) except:
CPU devices, no loggers, renders, evaluations or checkpoints (``compare``
evaluates the result itself on its common-random-number episodes), and a
collection batch no larger than the step cap (with the minibatch passes and
optimiser steps scaled to keep BenchMARL's sample reuse).  Frames are env steps of one
episode (``N`` agent-steps each): a cap of ``T`` agent-steps is
``ceil(T / N)`` frames.  The wall-time budget is checked after each collected
batch; training stops at the first batch past it.  The trained policy is the
deterministic mean action of BenchMARL's actor (the TanhNormal's mode for the
PPOs, the actor's output for MADDPG), wrapped as a
:class:`~training.learners.mappo.TorchRLPolicy`, and its weights are saved to
``policy.pt``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["BenchMARLResult", "train_benchmarl"]

try:  # BenchMARL is optional (pip install --no-deps benchmarl)
    from benchmarl.experiment.callback import Callback as _Callback
except ImportError:  # pragma: no cover - train_benchmarl refuses with the install command
    _Callback = object

#: The BenchMARL algorithm config class of each name.
ALGORITHMS = {"mappo": "MappoConfig", "ippo": "IppoConfig", "maddpg": "MaddpgConfig"}
#: The files BenchMARL writes into its experiment folder (``<out>/benchmarl/<name>/``):
#: ``--overwrite`` deletes these there and keeps any other file.
BENCHMARL_FILES = ("*.pt", "*.pkl", "*.csv", "*.json", "*.yaml", "*.mp4", "events.out.tfevents.*")


@dataclass(frozen=True)
class BenchMARLResult:
    """A finished BenchMARL training: its folder, weights and the actor."""

    out_dir: Path
    model_path: Path
    timesteps: int
    frames: int
    wall_seconds: float
    actor: Any
    vecnormalize_path: None = None
    best_model_path: None = None

    def policy(self, name: str) -> Any:
        """The actor as a policy of the per-agent env (default observation options)."""
        from training.learners.mappo import TorchRLPolicy

        return TorchRLPolicy(self.actor, {}, name=name, source=self.model_path)


class _BudgetSpent(Exception):
    """Raised by :class:`_Budget` to end BenchMARL's collection loop."""


class _WallTimeBudget(_Callback):  # type: ignore[misc, valid-type]
    """A BenchMARL callback that ends the collection loop at the first batch past
    ``deadline`` (``time.perf_counter`` seconds); module-level, as BenchMARL pickles
    its callbacks."""

    def __init__(self, deadline: float) -> None:
        super().__init__()
        self.deadline = deadline

    def on_batch_collected(self, batch: Any) -> None:
        if time.perf_counter() > self.deadline:
            raise _BudgetSpent


def _shrink(cfg: Any, policy: str, frames: int) -> tuple[int, int]:
    """Cap the ``policy``-policy collection batch at ``frames`` (a multiple of the
    envs per worker); ``(default batch, batch)``."""
    n_envs = getattr(cfg, f"{policy}_policy_n_envs_per_worker")
    default = getattr(cfg, f"{policy}_policy_collected_frames_per_batch")
    batch = max(n_envs, min(default, frames) // n_envs * n_envs)
    setattr(cfg, f"{policy}_policy_collected_frames_per_batch", batch)
    return default, batch


def _config(request: Any, frames: int) -> Any:
    from benchmarl.experiment import ExperimentConfig

    cfg = ExperimentConfig.get_from_yaml()
    cfg.save_folder = str(request.out_dir / "benchmarl")
    cfg.loggers, cfg.create_json, cfg.render, cfg.evaluation = [], False, False, False
    cfg.checkpoint_interval, cfg.checkpoint_at_end = 0, False
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_frames, cfg.max_n_iters = frames, None
    on = _shrink(cfg, "on", frames)
    # The same sample reuse as BenchMARL's defaults on a smaller batch: minibatch
    # passes and optimiser steps scale with the batch.
    cfg.on_policy_minibatch_size = min(cfg.on_policy_minibatch_size, on[1])
    cfg.on_policy_n_minibatch_iters = max(1, -(-cfg.on_policy_n_minibatch_iters * on[1] // on[0]))
    off = _shrink(cfg, "off", frames)
    cfg.off_policy_train_batch_size = min(cfg.off_policy_train_batch_size, off[1])
    cfg.off_policy_n_optimizer_steps = max(
        1, -(-cfg.off_policy_n_optimizer_steps * off[1] // off[0])
    )
    return cfg


def train_benchmarl(algorithm: str, request: Any) -> BenchMARLResult:
    """Train BenchMARL's ``algorithm`` on ``request`` (module docstring).

    Raises
    ------
    ValueError
        Unknown ``algorithm``, or BenchMARL is not installed.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {sorted(ALGORITHMS)}, found {algorithm!r}")
    try:
        import benchmarl.algorithms as algorithms
        from benchmarl.experiment import Experiment
        from benchmarl.models.mlp import MlpConfig
    except ImportError:
        raise ValueError("BenchMARL is not installed: pip install --no-deps benchmarl") from None
    import torch

    from training.benchmarl_task import NoisyConsensusClass
    from training.outputs import atomic_save, record_output

    sc = request.scenario
    steps = request.timesteps
    frames = -(-steps // sc.num_agents) if steps else 10**9
    out = Path(request.out_dir)
    record_output(out / "benchmarl", is_dir=True, patterns=BENCHMARL_FILES)  # before BenchMARL
    (out / "benchmarl").mkdir(parents=True, exist_ok=True)
    deadline = time.perf_counter() + request.budget_seconds
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        exp = Experiment(
            task=NoisyConsensusClass(name="NOISY_CONSENSUS", config={"scenario": sc}),
            algorithm_config=getattr(algorithms, ALGORITHMS[algorithm]).get_from_yaml(),
            model_config=MlpConfig.get_from_yaml(),
            critic_model_config=MlpConfig.get_from_yaml(),
            seed=request.seed,
            config=_config(request, frames),
            callbacks=[_WallTimeBudget(deadline)],
        )
        try:
            exp.run()
        except _BudgetSpent:
            exp.close()
    finally:
        torch.set_num_threads(threads)
    wall = time.perf_counter() - t0
    actor = exp.policy
    model_path = atomic_save(out / "policy.pt", lambda tmp: torch.save(actor.state_dict(), tmp))
    total = int(exp.total_frames)
    return BenchMARLResult(out, model_path, total * sc.num_agents, total, wall, actor)
