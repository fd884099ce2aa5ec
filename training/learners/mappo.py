"""MAPPO on ``NoisyConsensus-v0`` with TorchRL: the training loop, and why it is not BenchMARL's.

BenchMARL runs MAPPO, IPPO and MADDPG on this env
(:mod:`training.benchmarl_task`, ``compare --algo benchmarl:mappo``).  This
learner stays beside it for what BenchMARL lacks, each used by
``train --algo mappo`` and ``compare``:

* the graph actor (``actor="gnn"``, :mod:`training.learners.gnn`): BenchMARL's
  GNN model needs torch-geometric, which is not a dependency;
* the batched env: ``num_envs`` episodes in one integrator call per step
  (:class:`~consensus_env.envs.torchrl_env.NoisyConsensusTorchRLEnv`, partial
  resets); BenchMARL steps one PettingZoo env per episode;
* the selection of the best actor on common random numbers
  (:mod:`training.learners.mappo_eval`): BenchMARL evaluates, but keeps
  checkpoints by interval, not by evaluation return;
* a wall-time budget (``budget_seconds``; BenchMARL stops on frames or iterations);
* input standardisation from a batch of the initial actor (``obs_norm``) and
  the clipped training reward (``reward_clip``) for heavy-tailed returns;
* the run folder of this harness (scenario files, ``policy.json``, the
  common-random-number ``learning_curve.csv``) and the playback as an
  :class:`~agents.base.Policy` for ``evaluate`` and ``compare``
  (:mod:`training.learners.mappo_policy`).

The recipe is TorchRL's multi-agent PPO tutorial, from TorchRL's components:
the actor and centralised critic of :mod:`training.learners.mappo_networks`,
:class:`~torchrl.objectives.ClipPPOLoss` with :class:`~torchrl.objectives.value.GAE`,
a :class:`~torchrl.collectors.Collector` and a replay buffer sampled without
replacement; the settings are :class:`~training.learners.mappo_config.MAPPOConfig`.
Each batch of ``frames_per_batch`` env frames (one step of one episode,
``N`` agent-steps) is trained on for ``num_epochs`` passes of minibatches,
with gradients clipped to norm 1.

Evaluation (``eval_every`` env frames, 0 = never): the deterministic actor
plays ``eval_episodes`` episodes seeded ``seed + 10_000 + j`` -- the same
episodes every time -- and the run keeps the actor with the best mean team
return as ``best_mappo.pt``; ``learning_curve.csv`` records agent-steps, wall
seconds, mean, median and CVaR95 of each evaluation, ``train_returns.csv`` the
same of the (stochastic) training episodes that ended in each batch (without
evaluation they are the learning curve).

Files: ``<out>/mappo.pt`` (final actor and critic weights), ``best_mappo.pt``
(with evaluation) and ``<out>/policy.json`` (``algo``, ``env_kwargs``,
network sizes, ``obs_scale``), plus ``learning_curve.csv``.  ``.pt`` files are
loaded with ``weights_only=True``.  A run is reproducible bit for bit from
its seed (one torch thread pool, a seeded env and ``torch.manual_seed``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from consensus_env.scenario.spec import Scenario, resolve_scenario
from training.learners.mappo_config import (
    EVAL_OFFSET,
    MAPPOConfig,
    MAPPOResult,
    mappo_config,
    run_settings,
)
from training.learners.mappo_eval import BestActor, Curve, EpisodeReturns
from training.learners.mappo_networks import make_env, networks, require_torchrl, standardise
from training.learners.mappo_policy import TorchRLPolicy, load_mappo_policy
from training.outputs import atomic_save, atomic_write_text

__all__ = [
    "MAPPOConfig",
    "MAPPOResult",
    "TorchRLPolicy",
    "load_mappo_policy",
    "mappo_config",
    "run_mappo_cli",
    "train_mappo",
]


def train_mappo(cfg: MAPPOConfig) -> MAPPOResult:
    """Train MAPPO (module docstring); returns where the weights are.

    Raises
    ------
    ValueError
        Bad settings, or torchrl missing (names the extra).
    """
    require_torchrl()
    cfg.validate()
    import torch
    from tensordict.nn import set_composite_lp_aggregate

    set_composite_lp_aggregate(False).set()
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    try:
        return _train(cfg)
    finally:
        torch.set_num_threads(threads)


class _PPO:
    """TorchRL's clipped PPO objective with GAE, its optimiser and its minibatches."""

    def __init__(self, cfg: MAPPOConfig, actor: Any, critic: Any) -> None:
        import torch
        from torchrl.data.replay_buffers import ReplayBuffer
        from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
        from torchrl.data.replay_buffers.storages import LazyTensorStorage
        from torchrl.objectives import ClipPPOLoss, ValueEstimators

        self.cfg = cfg
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(cfg.frames_per_batch),
            sampler=SamplerWithoutReplacement(),
            batch_size=cfg.minibatch_size,
        )
        self.loss = ClipPPOLoss(
            actor_network=actor,
            critic_network=critic,
            clip_epsilon=cfg.clip_epsilon,
            entropy_coeff=cfg.entropy_coef,
            normalize_advantage=cfg.normalize_advantage,
        )
        self.loss.set_keys(
            reward=("agent", "reward"),
            action=("agent", "action"),
            value=("agent", "state_value"),
            done=("agent", "done"),
            terminated=("agent", "terminated"),
            sample_log_prob=("agent", "sample_log_prob"),
        )
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.lmbda)
        self.optim = torch.optim.Adam(self.loss.parameters(), cfg.learning_rate)

    def update(self, data: Any) -> None:
        """Train on one collected batch: advantages, then the epochs of minibatches."""
        import torch

        cfg, loss = self.cfg, self.loss
        if cfg.reward_clip is not None:
            rew = data.get(("next", "agent", "reward"))
            data.set(("next", "agent", "reward"), rew.clamp(min=-cfg.reward_clip))
        with torch.no_grad():
            loss.value_estimator(
                data,
                params=loss.critic_network_params,
                target_params=loss.target_critic_network_params,
            )
        self.buffer.extend(data.reshape(-1))
        for _ in range(cfg.num_epochs):
            for _ in range(cfg.frames_per_batch // cfg.minibatch_size):
                parts = loss(self.buffer.sample())
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                self.optim.step()
                self.optim.zero_grad()


def _dims(env: Any) -> dict[str, int]:
    """The sizes of one agent's observation and action, and of the global state."""
    return {
        "obs_dim": int(env.observation_spec["agent", "observation"].shape[-1]),
        "state_dim": int(env.observation_spec["state"].shape[-1]),
        "act_dim": int(env.full_action_spec["agent", "action"].shape[-1]),
    }


def _neighbours(cfg: MAPPOConfig, sc: Scenario, env: Any) -> Any:
    """The fixed graph's neighbour table for the graph actor (``None`` for the MLP)."""
    if cfg.actor != "gnn":
        return None
    if sc.resample_graph:
        raise ValueError(
            f"actor='gnn' needs a fixed graph; scenario {sc.name!r} redraws it per episode"
        )
    return env.agent_batch.neighbours(0)


def _train(cfg: MAPPOConfig) -> MAPPOResult:
    import torch
    from torchrl.collectors import Collector

    torch.manual_seed(cfg.seed)
    sc = resolve_scenario(cfg.scenario)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(sc, cfg.env_kwargs, cfg.num_envs, cfg.seed)
    n_agents, dims, neighbours = sc.num_agents, _dims(env), _neighbours(cfg, sc, env)
    actor, critic = networks(
        dims["obs_dim"], dims["act_dim"], n_agents, cfg, dims["state_dim"], neighbours
    )
    if cfg.obs_norm:
        standardise(actor, critic, make_env(sc, cfg.env_kwargs, cfg.num_envs, cfg.seed + 20_000))
    eval_env = (
        make_env(sc, cfg.env_kwargs, cfg.eval_episodes, cfg.seed + EVAL_OFFSET)
        if cfg.eval_every
        else None
    )
    batches = -(-cfg.total_frames // cfg.frames_per_batch)
    collector = Collector(
        env,
        actor,
        frames_per_batch=cfg.frames_per_batch,
        total_frames=batches * cfg.frames_per_batch,
    )
    ppo = _PPO(cfg, actor, critic)
    curve, train_curve = Curve(out / "learning_curve.csv"), Curve(out / "train_returns.csv")
    best = None
    if eval_env is not None:
        best = BestActor(
            actor, critic, eval_env, cfg.seed + EVAL_OFFSET, curve, out / "best_mappo.pt"
        )
    t0 = time.perf_counter()
    frames, next_eval, episodes = 0, 0, EpisodeReturns(cfg.num_envs)
    for data in collector:
        if best is not None and frames >= next_eval:
            best(frames * n_agents, t0)  # the weights that collected this batch
            next_eval += cfg.eval_every
        frames += int(data.numel())
        ppo.update(data)
        collector.update_policy_weights_()
        rets = episodes.ended(data)
        if rets:
            (curve if best is None else train_curve).add(
                frames * n_agents, time.perf_counter() - t0, np.asarray(rets)
            )
        if cfg.budget_seconds is not None and time.perf_counter() - t0 > cfg.budget_seconds:
            break
    collector.shutdown()
    if best is not None:
        best(frames * n_agents, t0)  # the final weights
    wall = time.perf_counter() - t0
    meta = {"n_agents": n_agents, "neighbours": neighbours, "frames": frames, "wall": wall}
    model_path = _save(cfg, out, actor, critic, dims, meta, best)
    chosen = best.path if best is not None else model_path
    return MAPPOResult(out, chosen, frames, frames * n_agents, wall)


def _save(
    cfg: MAPPOConfig,
    out: Path,
    actor: Any,
    critic: Any,
    dims: dict[str, int],
    run: dict[str, Any],
    best: BestActor | None,
) -> Path:
    """Write the final weights (``mappo.pt``) and ``policy.json``; the weights' path."""
    import torch

    model_path = out / "mappo.pt"
    weights = {"actor": actor.state_dict(), "critic": critic.state_dict()}
    atomic_save(model_path, lambda tmp: torch.save(weights, tmp))
    frames, n_agents, neighbours = run["frames"], run["n_agents"], run["neighbours"]
    meta = {
        "algo": "mappo",
        "env_kwargs": cfg.env_kwargs,
        "obs_dim": dims["obs_dim"],
        "state_dim": dims["state_dim"],
        "act_dim": dims["act_dim"],
        "n_agents": n_agents,
        "neighbours": None if neighbours is None else np.asarray(neighbours).tolist(),
        "frames": frames,
        "agent_steps": frames * n_agents,
        "wall_seconds": run["wall"],
        "best_eval_mean": best.best if best is not None else None,
        "config": run_settings(cfg),
    }
    atomic_write_text(out / "policy.json", json.dumps(meta, indent=2, default=str))
    return model_path


def run_mappo_cli(args: Any) -> int:
    """``consensus-env train --algo mappo`` (the train subcommand's arguments)."""
    from consensus_env.envs.registration import NOISY_CONSENSUS_ID

    if args.env != NOISY_CONSENSUS_ID:
        raise ValueError(f"--algo mappo trains {NOISY_CONSENSUS_ID}, found --env {args.env}")
    if args.resume:
        raise ValueError("--resume is not supported for --algo mappo (no checkpoints)")
    sc = resolve_scenario(args.scenario)
    over: dict[str, Any] = {"scenario": sc, "out_dir": args.out, "seed": args.seed}
    if args.timesteps is not None:  # agent-steps, as for shared-parameter PPO
        over["total_frames"] = max(1, -(-args.timesteps // sc.num_agents))
    if args.budget is not None:
        over["budget_seconds"] = args.budget
    cfg = mappo_config(args.hyperparams, **over)
    cfg.validate()  # before the folder is claimed: nothing is written for bad settings
    from training.rundir import claim_run_folder

    ident = {
        "algo": "mappo",
        "scenario": sc.name,
        "config": run_settings(cfg),
    }
    overwrite = bool(getattr(args, "overwrite", False))
    with claim_run_folder(
        args.out, kind="train", identity=ident, overwrite=overwrite, resumable=False
    ):
        res = train_mappo(cfg)
    print(
        f"trained {res.agent_steps} agent-steps in {res.wall_seconds:.1f} s; "
        f"model {res.model_path}"
    )
    return 0
