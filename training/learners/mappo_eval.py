"""MAPPO's evaluation during training: common random numbers, best-actor selection, curves.

Every evaluation plays the deterministic actor (the mean action) on the same
episodes, seeded ``seed + j`` for ``j < eval_episodes`` -- common random
numbers, so two evaluations differ only by the weights -- and counts each
episode's team return up to its first end.  :class:`BestActor` keeps the
weights of the best mean team return (``best_mappo.pt``) and records each
evaluation in the learning curve (:mod:`training.learners.selection`'s
format); :class:`EpisodeReturns` collects the returns of the (stochastic)
training episodes that end in a batch, for ``train_returns.csv``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from training.learners.selection import append_learning_curve, start_learning_curve
from training.outputs import atomic_save

__all__ = ["BestActor", "Curve", "EpisodeReturns", "team_returns"]


def team_returns(actor: Any, env: Any, seed: int) -> np.ndarray:
    """Team returns of the deterministic actor on the env's episodes seeded ``seed + j``."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env.set_seed(seed)
    steps = env.scenario.max_steps
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        data = env.rollout(steps, actor, break_when_any_done=False)
    team = data.get(("next", "team_reward"))[..., 0].numpy().astype(np.float64)
    done = data.get(("next", "done"))[..., 0].numpy()
    # Count each episode up to its first end (a diverged episode is reset and replayed).
    before = np.cumsum(done, axis=1) - done
    return (team * (before == 0)).sum(axis=1)


class Curve:
    """A learning curve file: agent-steps, wall seconds, mean, median, CVaR95."""

    def __init__(self, path: Path) -> None:
        self.path = path
        start_learning_curve(path)

    def add(self, agent_steps: int, wall: float, returns: np.ndarray) -> None:
        """Append the statistics of ``returns``."""
        append_learning_curve(self.path, agent_steps, wall, returns)


class BestActor:
    """Evaluate on common random numbers, record the curve, keep the best weights.

    Parameters
    ----------
    actor, critic : TensorDictModule
        The networks being trained (both are saved with the best actor).
    env : NoisyConsensusTorchRLEnv
        The evaluation env (one episode per batch row), reseeded to ``seed`` each time.
    seed : int
        Seed of the evaluation episodes.
    curve : Curve
        Where each evaluation is recorded.
    path : path
        The best weights' file.
    """

    def __init__(
        self, actor: Any, critic: Any, env: Any, seed: int, curve: Curve, path: Path
    ) -> None:
        self.actor, self.critic, self.env, self.seed = actor, critic, env, seed
        self.curve, self.path = curve, path
        self.best = -np.inf

    def __call__(self, agent_steps: int, t0: float) -> None:
        """Evaluate the current weights (``t0``: the run's start on ``perf_counter``)."""
        import torch

        rets = team_returns(self.actor, self.env, self.seed)
        self.curve.add(agent_steps, time.perf_counter() - t0, rets)
        if rets.mean() > self.best:
            self.best = float(rets.mean())
            weights = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict()}
            atomic_save(self.path, lambda tmp: torch.save(weights, tmp))


class EpisodeReturns:
    """Team returns of the training episodes, which may span batches (``[B, T]`` data)."""

    def __init__(self, num_envs: int) -> None:
        self.running = np.zeros(num_envs)

    def ended(self, data: Any) -> list[float]:
        """Add a batch's team rewards; the returns of the episodes that ended in it."""
        team = data.get(("next", "team_reward"))[..., 0].numpy().astype(np.float64)
        done = data.get(("next", "done"))[..., 0].numpy()
        rets: list[float] = []
        for t in range(team.shape[1]):
            self.running += team[:, t]
            if done[:, t].any():
                rets.extend(self.running[done[:, t]].tolist())
                self.running[done[:, t]] = 0.0
        return rets
