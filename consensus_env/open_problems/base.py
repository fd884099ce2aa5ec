"""The one base of the open-problem models: bind, operators, simulate, moments.

Every model of this package (:mod:`~consensus_env.open_problems.delay`,
:mod:`~consensus_env.open_problems.discrete`,
:mod:`~consensus_env.open_problems.leader`,
:mod:`~consensus_env.open_problems.link_failure`) is scalar linear noise
``f_e(r) = sigma_e r`` on a connected graph, run by the one integrator
:class:`~consensus_env.sim.dynamics.ConsensusSDE` and with exact second
moments in the disagreement basis ``phi (x) I_n`` of
:mod:`~consensus_env.open_problems.operators`.  :class:`OpenProblemModel`
holds what they share:

* **bind**: :meth:`OpenProblemModel._bind` binds the noise to a connected
  network (``network``, ``noise``, ``n``);
* **operators**: :meth:`OpenProblemModel.unit_operators` and
  :meth:`OpenProblemModel.disagreement_basis`;
* **simulate**: :meth:`OpenProblemModel._start` (one generator seeded by
  ``seed``; the initial states ``(paths, N, n)`` i.i.d. standard normal, or a
  given ``x0`` broadcast; the integrator);
* **moments**: :meth:`OpenProblemModel.initial_disagreement`, ``E[delta_bar
  delta_bar^T]`` at time 0 (``I`` for i.i.d. standard normal states, else
  ``z z^T`` with ``z = (phi (x) I_n)^T vec x0``).

:func:`check_positive` is their check of a step or an interval length and
:func:`disagreement_sq` the per-path ``||delta||^2`` of a batch of states.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.open_problems.operators import UnitOperators, bind_connected, unit_operators
from consensus_env.sim.dynamics import ConsensusSDE

__all__ = ["OpenProblemModel", "check_positive", "disagreement_sq"]


def check_positive(name: str, value: Any) -> float:
    """``value`` as a finite float ``> 0``.

    Raises
    ------
    ValueError
        Naming ``name`` when ``value`` is not a finite number ``> 0``.
    """
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, found {value!r}")
    return float(value)


def disagreement_sq(x: np.ndarray) -> np.ndarray:
    """``||delta||^2 = sum_i ||x_i - avg x||^2`` per path of states ``x`` (paths, N, n)."""
    return ((x - x.mean(axis=1, keepdims=True)) ** 2).sum(axis=(1, 2))


class OpenProblemModel:
    """Base of the open-problem models (module docstring).

    Attributes
    ----------
    network : Network
        The connected graph.
    noise : BoundNoise
        Scalar linear noise bound to ``network``.
    n : int
        State dimension.
    """

    network: Network
    noise: BoundNoise
    n: int

    # --------------------------------------------------------------- bind
    def _bind(
        self, network: Network, noise: NoiseModel | BoundNoise, state_dim: int, *, model: str
    ) -> None:
        """Bind ``noise`` to the connected ``network`` (errors name ``model``)."""
        self.noise = bind_connected(network, noise, state_dim, model=model)
        self.network = network
        self.n = int(state_dim)

    # ---------------------------------------------------------- operators
    def disagreement_basis(self) -> np.ndarray:
        """``phi (x) I_n``, shape (N n, (N - 1) n): the orthonormal basis of ``1^perp``."""
        return np.kron(self.network.spectrum().phi, np.eye(self.n))

    def unit_operators(self, **kwargs: Any) -> UnitOperators:
        """:func:`~consensus_env.open_problems.operators.unit_operators` of the bound noise."""
        return unit_operators(self.network, self.noise, **kwargs)

    # --------------------------------------------------------- simulation
    def _start(
        self, paths: int, x0: np.ndarray | None, seed: int | None
    ) -> tuple[np.random.Generator, ConsensusSDE, np.ndarray]:
        """The generator, the integrator and the initial states ``(paths, N, n)``.

        The generator draws the states first (i.i.d. standard normal) unless
        ``x0`` (N, n) is given, which is broadcast to every path.
        """
        rng = np.random.default_rng(seed)
        sde = ConsensusSDE(self.network, self.noise, self.n)
        shape = (paths, self.network.num_agents, self.n)
        x = (
            rng.standard_normal(shape)
            if x0 is None
            else np.broadcast_to(np.asarray(x0, float), shape).copy()
        )
        return rng, sde, x

    # ------------------------------------------------------------ moments
    def initial_disagreement(self, x0: Any = None) -> np.ndarray:
        """``E[delta_bar delta_bar^T]`` at time 0, shape (d, d) with ``d = (N - 1) n``:
        ``I`` for i.i.d. standard normal states, else ``z z^T`` for the (N, n) state ``x0``
        (``z = (phi (x) I_n)^T vec x0``)."""
        if x0 is None:
            return np.eye((self.network.num_agents - 1) * self.n)
        basis = self.disagreement_basis()
        x = np.asarray(x0, dtype=np.float64).reshape(self.network.num_agents * self.n)
        z = basis.T @ x
        return np.outer(z, z)
