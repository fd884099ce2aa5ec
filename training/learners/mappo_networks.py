"""MAPPO's networks from TorchRL's modules: the shared actor and the centralised critic.

The actor is a :class:`~torchrl.modules.MultiAgentMLP` with shared parameters
that sees one agent's observation (decentralised execution), or with
``actor="gnn"`` the graph actor of :mod:`training.learners.gnn`; its output
``(loc, scale)`` parametrises a :class:`~torchrl.modules.TanhNormal` on
``[-1, 1]`` whose scale is ``biased_softplus`` of ``init_scale`` (the initial
standard deviation before squashing).  The critic sees every agent's
observation (``critic_input="observations"``, a centralised
:class:`~torchrl.modules.MultiAgentMLP`, parameters shared under the team
reward) or the env's global ``state`` (``critic_input="state"``, an MLP with
one output per agent).  Every network reads ``(x - shift) / scale``
(:class:`Scale`): ``obs_scale`` at first, the batch statistics of
:func:`standardise` with ``obs_norm``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from training.learners.mappo_config import MAPPOConfig

__all__ = ["PerAgent", "Scale", "make_env", "networks", "require_torchrl", "standardise"]


def require_torchrl() -> None:
    """Raise ValueError naming the extra when torchrl or tensordict is missing."""
    try:
        import tensordict  # noqa: F401
        import torchrl  # noqa: F401
    except ImportError:
        raise ValueError(
            'the MAPPO learner needs torchrl and tensordict: pip install -e ".[marl]"'
        ) from None


def make_env(sc: Any, env_kwargs: dict[str, Any], num_envs: int, seed: int) -> Any:
    """``num_envs`` episodes of scenario ``sc`` as one batched TorchRL env."""
    from consensus_env.envs.torchrl_env import NoisyConsensusTorchRLEnv

    return NoisyConsensusTorchRLEnv(sc, num_envs, seed=seed, **env_kwargs)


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


def _actor(obs_dim: int, act_dim: int, n_agents: int, cfg: MAPPOConfig, neighbours: Any) -> Any:
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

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
    return ProbabilisticActor(
        module=actor_module,
        in_keys=[("agent", "loc"), ("agent", "scale")],
        out_keys=[("agent", "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
        log_prob_key=("agent", "sample_log_prob"),
    )


def _critic(obs_dim: int, n_agents: int, cfg: MAPPOConfig, state_dim: int) -> Any:
    from torchrl.modules import MLP, MultiAgentMLP, ValueOperator

    if cfg.critic_input == "state":
        inner: nn.Module = PerAgent(
            MLP(
                in_features=state_dim,
                out_features=n_agents,
                depth=cfg.depth,
                num_cells=cfg.hidden,
                activation_class=nn.Tanh,
            )
        )
        dim, in_keys = state_dim, ["state"]
    else:
        inner = MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=1,
            n_agents=n_agents,
            centralised=True,
            share_params=cfg.env_kwargs.get("reward_scope", "team") == "team",
            depth=cfg.depth,
            num_cells=cfg.hidden,
            activation_class=nn.Tanh,
        )
        dim, in_keys = obs_dim, [("agent", "observation")]
    return ValueOperator(
        module=Scale(inner, cfg.obs_scale, dim),
        in_keys=in_keys,
        out_keys=[("agent", "state_value")],
    )


def networks(
    obs_dim: int,
    act_dim: int,
    n_agents: int,
    cfg: MAPPOConfig,
    state_dim: int = 0,
    neighbours: Any = None,
) -> tuple[Any, Any]:
    """``(actor, critic)`` of a run (module docstring), built in this order (the order
    in which they draw their initial weights from torch's generator)."""
    actor = _actor(obs_dim, act_dim, n_agents, cfg, neighbours)
    return actor, _critic(obs_dim, n_agents, cfg, state_dim)


def standardise(actor: Any, critic: Any, env: Any) -> None:
    """Set the networks' input shift and scale to the mean and standard deviation of
    each feature over one batch of episodes of the initial actor (fixed afterwards;
    constant features keep scale 1)."""
    with torch.no_grad():
        data = env.rollout(env.scenario.max_steps, actor, break_when_any_done=False)
    feats = {"agent": data.get(("agent", "observation")).flatten(0, -2)}
    feats["state"] = data.get("state").flatten(0, -2)
    for net, inputs in ((actor, "agent"), (critic, critic.in_keys[0])):
        x = feats["state" if inputs == "state" else "agent"]
        scale = next(m for m in net.modules() if isinstance(m, Scale))
        std = x.std(0)
        scale.shift.copy_(x.mean(0))
        scale.scale.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)))
