"""A graph actor for MAPPO: message passing over the communication graph, in plain torch.

TorchRL has no graph layers and torch-geometric is not a dependency (its
wheels track torch releases), so the layer here is the smallest mean-aggregation
graph network (GraphSAGE's mean aggregator, Hamilton et al. 2017) over the
padded neighbour table of :class:`~consensus_env.envs.agent_batch.AgentBatch`:

.. math::

    h_i^{(0)} = \\tanh(W_0 o_i + b_0), \\qquad
    h_i^{(r+1)} = h_i^{(r)} + \\tanh\\Big(W_r \\big[h_i^{(r)},
        \\tfrac{1}{|N_i|} \\textstyle\\sum_{j \\in N_i} h_j^{(r)}\\big] + b_r\\Big),

and the head maps :math:`h_i^{(R)}` to the agent's action parameters.  All
agents share the weights.  Executed decentrally, round :math:`r` is one
message :math:`h_j^{(r)}` from each neighbour per control interval -- the
one-message-per-link communication model of ``share_reciprocal``, with a
learned message.  The graph must be fixed (scenarios that redraw it per
episode are refused).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = ["GraphActorNet"]


class GraphActorNet(nn.Module):
    """Shared-weight graph network on ``(..., N, obs_dim)`` observations (module docstring).

    Parameters
    ----------
    obs_dim, out_dim : int
        One agent's observation and output sizes.
    neighbours : array of int, shape (N, d)
        Sender of each padded neighbour slot of every agent (``-1``: padding),
        as :meth:`AgentBatch.neighbours` returns it.
    hidden : int
        Width of the embeddings and messages.
    rounds : int
        Message-passing rounds ``R`` (each one message per link).
    """

    def __init__(
        self, obs_dim: int, out_dim: int, neighbours: Any, hidden: int = 64, rounds: int = 1
    ) -> None:
        super().__init__()
        nbr = np.asarray(neighbours)
        if nbr.ndim != 2 or not np.issubdtype(nbr.dtype, np.integer):
            raise ValueError(
                f"neighbours must be an (N, d) integer table, found shape {nbr.shape}"
            )
        n = nbr.shape[0]
        if nbr.size and (nbr.min() < -1 or nbr.max() >= n):
            raise ValueError(f"neighbours must hold agent indices in [-1, {n - 1}]")
        for name, val in (("obs_dim", obs_dim), ("out_dim", out_dim), ("hidden", hidden)):
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ValueError(f"{name} must be a positive integer, found {val!r}")
        if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 0:
            raise ValueError(f"rounds must be an integer >= 0, found {rounds!r}")
        mask = torch.as_tensor(nbr >= 0, dtype=torch.float32)
        self.register_buffer("nbr", torch.as_tensor(np.maximum(nbr, 0), dtype=torch.long))
        self.register_buffer("weight", mask / mask.sum(-1, keepdim=True).clamp(min=1.0))
        self.n_agents = n
        self.encode = nn.Linear(obs_dim, hidden)
        self.rounds = nn.ModuleList(nn.Linear(2 * hidden, hidden) for _ in range(rounds))
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, out_dim))
        # A small last layer (the PPO convention of SB3 and CleanRL): the initial
        # policy is close to the action 0 for every agent, whatever it observes.
        with torch.no_grad():
            self.head[-1].weight.mul_(0.01)
            self.head[-1].bias.zero_()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``(..., N, obs_dim) -> (..., N, out_dim)``."""
        if obs.shape[-2] != self.n_agents:
            raise ValueError(
                f"observations must have {self.n_agents} agents in dim -2, found {obs.shape}"
            )
        h = torch.tanh(self.encode(obs))
        for layer in self.rounds:
            msg = (h[..., self.nbr, :] * self.weight.unsqueeze(-1)).sum(-2)  # mean over N_i
            h = h + torch.tanh(layer(torch.cat([h, msg], dim=-1)))
        return self.head(h)
