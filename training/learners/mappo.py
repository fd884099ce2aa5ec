"""MAPPO on ``NoisyConsensus-v0`` with TorchRL: shared actor, centralised critic.

The learner is assembled from TorchRL's multi-agent components (not
home-made): the batched TorchRL env
:class:`~consensus_env.envs.torchrl_env.NoisyConsensusTorchRLEnv`
(``num_envs`` episodes in one integrator call per step), a
:class:`~torchrl.modules.MultiAgentMLP` actor with shared parameters that sees
one agent's observation (decentralised execution; with ``actor="gnn"`` a
graph actor that also reads learned messages from its neighbours,
:mod:`training.learners.gnn`), a centralised critic (centralised training) that sees
every agent's observation
(``critic_input="observations"``, a centralised
:class:`~torchrl.modules.MultiAgentMLP`) or the env's global ``state``
(``critic_input="state"``, an MLP with one output per agent), TorchRL's
:class:`~torchrl.objectives.ClipPPOLoss` and
:class:`~torchrl.objectives.value.GAE`, and a
:class:`~torchrl.collectors.Collector`.  This is the MAPPO recipe of
TorchRL's multi-agent PPO tutorial and of BenchMARL (which is not used: it
pulls torchvision).  What TorchRL lacks for this task is only the glue: the
wall-time budget, the common-random-number evaluation during training with
best-model selection, and the playback as an :class:`~agents.base.Policy`
for the evaluation harness (:class:`TorchRLPolicy`).

With the team reward (``reward_scope="team"``) every agent's value is the same
function of the joint observation, so the observation critic shares its
parameters; with ``reward_scope="local"`` each agent has its own critic head.

Evaluation (``eval_every`` env frames, 0 = never): the deterministic actor
(the mean action) plays ``eval_episodes`` episodes seeded ``seed + 10_000 + j``
-- the same episodes every time -- and the run keeps the actor with the best
mean team return as ``best_mappo.pt``; ``learning_curve.csv`` records agent-steps,
wall seconds, mean, median and CVaR95 of each evaluation, ``train_returns.csv``
the same of the (stochastic) training episodes that ended in each batch
(without evaluation they are the learning curve).

Files: ``<out>/mappo.pt`` (final actor and critic weights), ``best_mappo.pt``
(with evaluation) and ``<out>/policy.json`` (``algo``, ``env_kwargs``,
network sizes, ``obs_scale``), plus ``learning_curve.csv``.  ``.pt`` files are
loaded with ``weights_only=True``.  A run is reproducible bit for bit from
its seed (one torch thread pool, a seeded env and ``torch.manual_seed``).
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Policy, StepContext
from consensus_env.scenario.spec import Scenario, resolve_scenario
from training.outputs import atomic_save, atomic_write_text

__all__ = [
    "MAPPOConfig",
    "MAPPOResult",
    "TorchRLPolicy",
    "load_mappo_policy",
    "mappo_config",
    "train_mappo",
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
    from training.hyperparams import read_settings

    p, block = read_settings("mappo", NOISY_CONSENSUS_ID, path)
    block = {**block, **overrides}
    known = set(MAPPOConfig.__annotations__)
    unknown = sorted(set(block) - known)
    if unknown:
        raise ValueError(
            f"unknown MAPPO settings {unknown} in {p}; expected some of {sorted(known)}"
        )
    return MAPPOConfig(**block)


def _require_torchrl() -> None:
    try:
        import tensordict  # noqa: F401
        import torchrl  # noqa: F401
    except ImportError:
        raise ValueError(
            'the MAPPO learner needs torchrl and tensordict: pip install -e ".[marl]"'
        ) from None


def _make_env(sc: Scenario, env_kwargs: dict[str, Any], num_envs: int, seed: int) -> Any:
    from consensus_env.envs.torchrl_env import NoisyConsensusTorchRLEnv

    return NoisyConsensusTorchRLEnv(sc, num_envs, seed=seed, **env_kwargs)


def _networks(
    obs_dim: int,
    act_dim: int,
    n_agents: int,
    cfg: MAPPOConfig,
    state_dim: int = 0,
    neighbours: Any = None,
) -> tuple[Any, Any]:
    import torch
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.modules import MLP, MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator

    class Scale(nn.Module):
        """``inner((x - shift) / scale)``; shift and scale are buffers (saved with the weights)."""

        def __init__(self, inner: nn.Module, scale: float, dim: int) -> None:
            super().__init__()
            self.inner = inner
            self.register_buffer("shift", torch.zeros(dim))
            self.register_buffer("scale", torch.full((dim,), float(scale)))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.inner((x - self.shift) / self.scale)

    class PerAgent(nn.Module):
        """(..., N) outputs of a state MLP as (..., N, 1) per-agent values."""

        def __init__(self, inner: nn.Module) -> None:
            super().__init__()
            self.inner = inner

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.inner(x).unsqueeze(-1)

    if cfg.actor == "gnn":
        from training.learners.gnn import GraphActorNet

        body: nn.Module = GraphActorNet(
            obs_dim, 2 * act_dim, neighbours, hidden=cfg.hidden, rounds=cfg.gnn_rounds
        )
    else:
        body = MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=2 * act_dim,
            n_agents=n_agents,
            centralised=False,
            share_params=True,
            depth=cfg.depth,
            num_cells=cfg.hidden,
            activation_class=nn.Tanh,
        )
    actor_net = nn.Sequential(
        Scale(body, cfg.obs_scale, obs_dim),
        NormalParamExtractor(scale_mapping=f"biased_softplus_{cfg.init_scale}"),
    )
    actor_module = TensorDictModule(
        actor_net,
        in_keys=[("agent", "observation")],
        out_keys=[("agent", "loc"), ("agent", "scale")],
    )
    actor = ProbabilisticActor(
        module=actor_module,
        in_keys=[("agent", "loc"), ("agent", "scale")],
        out_keys=[("agent", "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
        log_prob_key=("agent", "sample_log_prob"),
    )
    if cfg.critic_input == "state":
        critic_net = Scale(
            PerAgent(
                MLP(
                    in_features=state_dim,
                    out_features=n_agents,
                    depth=cfg.depth,
                    num_cells=cfg.hidden,
                    activation_class=nn.Tanh,
                )
            ),
            cfg.obs_scale,
            state_dim,
        )
        in_keys = ["state"]
    else:
        critic_net = Scale(
            MultiAgentMLP(
                n_agent_inputs=obs_dim,
                n_agent_outputs=1,
                n_agents=n_agents,
                centralised=True,
                share_params=cfg.env_kwargs.get("reward_scope", "team") == "team",
                depth=cfg.depth,
                num_cells=cfg.hidden,
                activation_class=nn.Tanh,
            ),
            cfg.obs_scale,
            obs_dim,
        )
        in_keys = [("agent", "observation")]
    critic = ValueOperator(module=critic_net, in_keys=in_keys, out_keys=[("agent", "state_value")])
    return actor, critic


def _standardise(actor: Any, critic: Any, env: Any) -> None:
    """Set the networks' input shift and scale to the mean and standard deviation of
    each feature over one batch of episodes of the initial actor (fixed afterwards;
    constant features keep scale 1)."""
    import torch

    with torch.no_grad():
        data = env.rollout(env.scenario.max_steps, actor, break_when_any_done=False)
    feats = {"agent": data.get(("agent", "observation")).flatten(0, -2)}
    feats["state"] = data.get("state").flatten(0, -2)
    for net, inputs in ((actor, "agent"), (critic, critic.in_keys[0])):
        x = feats["state" if inputs == "state" else "agent"]
        scale = next(m for m in net.modules() if type(m).__name__ == "Scale")
        std = x.std(0)
        scale.shift.copy_(x.mean(0))
        scale.scale.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)))


def _evaluate(actor: Any, env: Any, seed: int) -> np.ndarray:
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


class _Curve:
    """``learning_curve.csv``: agent-steps, wall seconds, mean, median, CVaR95."""

    def __init__(self, path: Path) -> None:
        self.path = path
        with open(path, "w", newline="") as fh:
            csv.writer(fh).writerow(("timesteps", "wall_seconds", "mean", "median", "cvar95"))

    def add(self, agent_steps: int, wall: float, returns: np.ndarray) -> None:
        from training.stats import cvar

        with open(self.path, "a", newline="") as fh:
            csv.writer(fh).writerow(
                (
                    agent_steps,
                    wall,
                    float(returns.mean()),
                    float(np.median(returns)),
                    cvar(returns, 0.95),
                )
            )


def train_mappo(cfg: MAPPOConfig) -> MAPPOResult:
    """Train MAPPO (module docstring); returns where the weights are.

    Raises
    ------
    ValueError
        Bad settings, or torchrl missing (names the extra).
    """
    _require_torchrl()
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


def _train(cfg: MAPPOConfig) -> MAPPOResult:
    import torch
    from torchrl.collectors import Collector
    from torchrl.data.replay_buffers import ReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.data.replay_buffers.storages import LazyTensorStorage
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    torch.manual_seed(cfg.seed)
    sc = resolve_scenario(cfg.scenario)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = _make_env(sc, cfg.env_kwargs, cfg.num_envs, cfg.seed)
    n_agents = sc.num_agents
    obs_dim = env.observation_spec["agent", "observation"].shape[-1]
    state_dim = env.observation_spec["state"].shape[-1]
    act_dim = env.full_action_spec["agent", "action"].shape[-1]
    neighbours = None
    if cfg.actor == "gnn":
        if sc.resample_graph:
            raise ValueError(
                f"actor='gnn' needs a fixed graph; scenario {sc.name!r} redraws it per episode"
            )
        neighbours = env.agent_batch.neighbours(0)
    actor, critic = _networks(obs_dim, act_dim, n_agents, cfg, state_dim, neighbours)
    if cfg.obs_norm:
        _standardise(actor, critic, _make_env(sc, cfg.env_kwargs, cfg.num_envs, cfg.seed + 20_000))
    eval_env = (
        _make_env(sc, cfg.env_kwargs, cfg.eval_episodes, cfg.seed + EVAL_OFFSET)
        if cfg.eval_every
        else None
    )
    collector = Collector(
        env,
        actor,
        frames_per_batch=cfg.frames_per_batch,
        total_frames=-(-cfg.total_frames // cfg.frames_per_batch) * cfg.frames_per_batch,
    )
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(cfg.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=cfg.minibatch_size,
    )
    loss = ClipPPOLoss(
        actor_network=actor,
        critic_network=critic,
        clip_epsilon=cfg.clip_epsilon,
        entropy_coeff=cfg.entropy_coef,
        normalize_advantage=cfg.normalize_advantage,
    )
    loss.set_keys(
        reward=("agent", "reward"),
        action=("agent", "action"),
        value=("agent", "state_value"),
        done=("agent", "done"),
        terminated=("agent", "terminated"),
        sample_log_prob=("agent", "sample_log_prob"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.lmbda)
    optim = torch.optim.Adam(loss.parameters(), cfg.learning_rate)
    curve = _Curve(out / "learning_curve.csv")
    train_curve = _Curve(out / "train_returns.csv")
    best_path = out / "best_mappo.pt"
    best = -np.inf
    t0 = time.perf_counter()
    frames = 0
    next_eval = 0
    ep_return = np.zeros(cfg.num_envs)

    def evaluate_now() -> None:
        nonlocal best
        rets = _evaluate(actor, eval_env, cfg.seed + EVAL_OFFSET)
        curve.add(frames * n_agents, time.perf_counter() - t0, rets)
        if rets.mean() > best:
            best = float(rets.mean())
            weights = {"actor": actor.state_dict(), "critic": critic.state_dict()}
            atomic_save(best_path, lambda tmp: torch.save(weights, tmp))

    for data in collector:
        if eval_env is not None and frames >= next_eval:
            evaluate_now()  # the weights that collected this batch
            next_eval += cfg.eval_every
        frames += int(data.numel())
        if cfg.reward_clip is not None:
            rew = data.get(("next", "agent", "reward"))
            data.set(("next", "agent", "reward"), rew.clamp(min=-cfg.reward_clip))
        with torch.no_grad():
            loss.value_estimator(
                data,
                params=loss.critic_network_params,
                target_params=loss.target_critic_network_params,
            )
        buffer.extend(data.reshape(-1))
        for _ in range(cfg.num_epochs):
            for _ in range(cfg.frames_per_batch // cfg.minibatch_size):
                sub = buffer.sample()
                parts = loss(sub)
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
                optim.zero_grad()
        collector.update_policy_weights_()
        # Training episode returns (team reward), episodes may span batches: [B, T] data.
        team = data.get(("next", "team_reward"))[..., 0].numpy().astype(np.float64)
        done = data.get(("next", "done"))[..., 0].numpy()
        rets = []
        for t in range(team.shape[1]):
            ep_return += team[:, t]
            if done[:, t].any():
                rets.extend(ep_return[done[:, t]].tolist())
                ep_return[done[:, t]] = 0.0
        if rets:
            (curve if eval_env is None else train_curve).add(
                frames * n_agents, time.perf_counter() - t0, np.asarray(rets)
            )
        if cfg.budget_seconds is not None and time.perf_counter() - t0 > cfg.budget_seconds:
            break
    collector.shutdown()
    if eval_env is not None:
        evaluate_now()  # the final weights
    wall = time.perf_counter() - t0
    model_path = out / "mappo.pt"
    weights = {"actor": actor.state_dict(), "critic": critic.state_dict()}
    atomic_save(model_path, lambda tmp: torch.save(weights, tmp))
    meta = {
        "algo": "mappo",
        "env_kwargs": cfg.env_kwargs,
        "obs_dim": int(obs_dim),
        "state_dim": int(state_dim),
        "act_dim": int(act_dim),
        "n_agents": n_agents,
        "neighbours": None if neighbours is None else np.asarray(neighbours).tolist(),
        "frames": frames,
        "agent_steps": frames * n_agents,
        "wall_seconds": wall,
        "best_eval_mean": best if eval_env is not None else None,
        "config": {k: v for k, v in asdict(cfg).items() if k not in ("out_dir", "scenario")},
    }
    atomic_write_text(out / "policy.json", json.dumps(meta, indent=2, default=str))
    chosen = best_path if eval_env is not None else model_path
    return MAPPOResult(out, chosen, frames, frames * n_agents, wall)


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
    _require_torchrl()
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
    known = MAPPOConfig.__annotations__
    try:
        cfg = MAPPOConfig(**{k: v for k, v in meta["config"].items() if k in known})
        actor, _ = _networks(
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
        "config": {k: v for k, v in asdict(cfg).items() if k not in ("out_dir", "scenario")},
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
