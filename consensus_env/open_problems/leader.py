"""Leader tracking with relative-state-dependent measurement noise.

One agent ``l`` (the leader) does not listen: it follows its own dynamics
``dx_l = v dt`` (``v = 0``: a constant reference; ``v != 0``: a ramp).  The
followers run the paper's protocol with gain ``k`` through the same noisy
relative measurements ``y_ji = x_j + sigma_ji (x_j - x_i) xi_ji``.  In the
one integrator this is the per-agent gain ``k_l = 0``, ``k_i = k`` and the
drive ``v`` on the leader.

Tracking error ``e_i = x_i - x_l`` of the followers ``i != l``.  Since every
unit operator of :mod:`consensus_env.open_problems.operators` annihilates
consensus vectors and the leader's row is zero, ``e`` obeys the affine SDE::

    de = k A_f e dt - (1 (x) v) dt + k sum_c G_{f,c} e dw_c,

with ``A_f`` and ``G_{f,c}`` the follower rows and columns of the unit
operators (``A_f = -(L_ff (x) I_n)``, ``L_ff`` the grounded Laplacian).  With
``e~ = (e, 1)`` it is linear, so ``S~ = E[e~ e~^T]`` obeys::

    dS~/dt = A~ S~ + S~ A~^T + sum_c G~_c S~ G~_c^T,                 (ct)
    S~ <- (I + h A~) S~ (I + h A~)^T + h sum_c G~_c S~ G~_c^T,        (EM)

``A~ = [[k A_f, -1 (x) v], [0, 0]]``, ``G~_c = [[k G_{f,c}, 0], [0, 0]]``.
(EM) is the exact second moment of the integrator's chain.

Threshold: the tracking error's second moment stays bounded (and tends to 0
for ``v = 0``) iff the spectral abscissa of ``k (A_f (+) A_f) + k^2 sum_c
G_{f,c} (x) G_{f,c}`` is negative; the stable gains form an interval
``(0, k_c)`` (same argument as for :mod:`consensus_env.open_problems.discrete`).
For ``v != 0`` the steady state is ``m = (k A_f)^{-1} (1 (x) v)`` and
``L_P vec S = vec((1 (x) v) m^T + m (1 (x) v)^T)``.

Closed form (checked in the tests): a star led by its centre decouples into
``de_i = -k e_i dt + k sigma e_i dw_i``, so ``k_c = 2 / sigma^2`` whatever the
coupling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla

from consensus_env.exact.bisection import stability_edge
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.open_problems.base import OpenProblemModel
from consensus_env.open_problems.operators import UnitOperators, unit_matrices
from consensus_env.open_problems.paths import mean_over_paths, se_over_paths

__all__ = ["LeaderRun", "LeaderTracking"]


@dataclass(frozen=True)
class LeaderRun:
    """Monte Carlo of leader tracking: ``times`` (T,), ``error`` (paths, T) of ``||e||^2``."""

    times: np.ndarray
    error: np.ndarray

    mse = mean_over_paths("error", "Monte Carlo ``E||e(t)||^2``.")
    mse_se = se_over_paths("error", "Its standard error.")


def _check_leader(leader: Any, num_agents: int) -> int:
    if isinstance(leader, bool) or not isinstance(leader, int | np.integer):
        raise TypeError(f"leader must be an agent index (int), found {leader!r}")
    if not 0 <= leader < num_agents:
        raise ValueError(
            f"leader must be an agent of the graph, 0 <= leader < N = {num_agents}, found {leader}"
        )
    return int(leader)


class LeaderTracking(OpenProblemModel):
    """Leader-follower tracking model (module docstring).

    Parameters
    ----------
    network : Network
        Connected communication graph.
    noise : NoiseModel or BoundNoise
        Scalar linear noise ``sigma_e x`` (homogeneous or per channel).
    leader : int
        Index of the leader agent.
    velocity : float or array_like, shape (n,)
        Leader drift ``v`` (``0``: constant reference; else a ramp).
    state_dim : int
        ``n``.
    """

    def __init__(
        self,
        network: Network,
        noise: NoiseModel | BoundNoise,
        leader: int = 0,
        *,
        velocity: Any = 0.0,
        state_dim: int = 1,
    ) -> None:
        self._bind(network, noise, state_dim, model="leader tracking")
        self.N = network.num_agents
        self.leader = _check_leader(leader, self.N)
        v = np.broadcast_to(np.asarray(velocity, dtype=np.float64), (self.n,)).copy()
        if not np.all(np.isfinite(v)):
            raise ValueError(f"velocity must be finite, found {velocity!r}")
        self.velocity = v
        a_full, g_full = unit_matrices(network, self.noise)
        f = np.array([i for i in range(self.N) if i != self.leader])
        eye = np.eye(self.n)
        self._ops = UnitOperators(
            np.kron(a_full[np.ix_(f, f)], eye),
            np.kron(g_full[:, f][:, :, f], eye[None]),
        )
        self.followers = f

    @property
    def operators(self) -> UnitOperators:
        """Unit-gain follower operators ``(A_f, G_{f,c})``."""
        return self._ops

    def agent_gains(self, k: float) -> np.ndarray:
        """Per-agent gains ``k_i`` of the integrator: ``k`` for followers, ``0`` for the leader."""
        g = np.full(self.N, float(k))
        g[self.leader] = 0.0
        return g

    # ---------------------------------------------------------- simulation
    def simulate(
        self,
        k: float,
        *,
        horizon: float,
        dt: float,
        paths: int = 2000,
        record_every: int = 10,
        x0: np.ndarray | None = None,
        seed: int | None = 0,
    ) -> LeaderRun:
        """Monte Carlo through :class:`~consensus_env.sim.dynamics.ConsensusSDE` (one generator).

        Initial states i.i.d. standard normal unless ``x0`` (N, n) is given.
        """
        rng, sde, x = self._start(paths, x0, seed)
        steps = max(1, round(horizon / dt))
        gains = np.tile(self.agent_gains(k), (paths, 1))
        drive = np.zeros((paths, self.N, self.n))
        drive[:, self.leader, :] = self.velocity
        drive_arg = drive if np.any(self.velocity) else None
        err, times, t = [self._error(x)], [0.0], 0
        while t < steps:
            m = min(record_every, steps - t)
            z = sde.draw_normals(rng, paths, m)
            x = sde.integrate(x, m * dt, z, gain=gains, drive=drive_arg).state
            t += m
            times.append(t * dt)
            err.append(self._error(x))
        return LeaderRun(times=np.asarray(times), error=np.stack(err, axis=1))

    def _error(self, x: np.ndarray) -> np.ndarray:
        e = x[:, self.followers, :] - x[:, self.leader : self.leader + 1, :]
        return (e**2).sum(axis=(1, 2))

    # -------------------------------------------------------------- moments
    def initial_moment(self, x0: Any = None) -> np.ndarray:
        """``E[e~ e~^T]`` at time 0: i.i.d. standard normal states (``I + 1 1^T`` on ``e``),
        or the given (N, n) state."""
        fn = len(self.followers) * self.n
        s = np.zeros((fn + 1, fn + 1))
        s[-1, -1] = 1.0
        if x0 is None:
            s[:fn, :fn] = np.kron(np.eye(len(self.followers)) + 1.0, np.eye(self.n))
        else:
            x = np.asarray(x0, dtype=np.float64).reshape(self.N, self.n)
            e = (x[self.followers] - x[self.leader]).ravel()
            s[:fn, :fn] = np.outer(e, e)
            s[:fn, -1] = s[-1, :fn] = e
        return s

    def _augmented(self, k: float) -> tuple[np.ndarray, np.ndarray]:
        fn = self._ops.d
        a = np.zeros((fn + 1, fn + 1))
        a[:fn, :fn] = k * self._ops.a
        a[:fn, -1] = -np.tile(self.velocity, len(self.followers))
        g = np.zeros((self._ops.g.shape[0], fn + 1, fn + 1))
        g[:, :fn, :fn] = k * self._ops.g
        return a, g

    def em_error(self, k: float, h: float, steps: int, x0: Any = None) -> np.ndarray:
        """Exact ``E||e||^2`` of the integrator's chain at steps ``0..steps`` (recursion (EM))."""
        a, g = self._augmented(k)
        phi = np.eye(a.shape[0]) + h * a
        s = self.initial_moment(x0)
        fn = self._ops.d
        out = np.empty(steps + 1)
        for t in range(steps + 1):
            out[t] = np.trace(s[:fn, :fn])
            if t < steps:
                s = phi @ s @ phi.T + h * np.einsum("cij,jk,clk->il", g, s, g)
        return out

    def error(self, k: float, times: Any, x0: Any = None) -> np.ndarray:
        """Exact continuous-time ``E||e(t)||^2`` (equation (ct), matrix exponential)."""
        a, g = self._augmented(k)
        m = a.shape[0]
        eye = np.eye(m)
        gen = np.kron(a, eye) + np.kron(eye, a)
        if g.shape[0]:
            x = g.reshape(g.shape[0], m * m)
            gen += (x.T @ x).reshape(m, m, m, m).transpose(0, 2, 1, 3).reshape(m * m, m * m)
        s0 = self.initial_moment(x0).ravel()
        fn = self._ops.d
        w = np.zeros((m, m))
        w[:fn, :fn] = np.eye(fn)
        return np.array(
            [w.ravel() @ (sla.expm(gen * float(t)) @ s0) for t in np.atleast_1d(times)]
        )

    def abscissa(self, k: float) -> float:
        """Spectral abscissa of the tracking error's second-moment generator."""
        return float(np.max(np.linalg.eigvals(self._ops.generator(k)).real))

    def rate(self, k: float) -> float:
        """Exact m.s. decay rate ``-abscissa`` of ``E||e||^2`` (for ``v = 0``)."""
        return -self.abscissa(k)

    def threshold(self, rtol: float = 1e-10) -> float:
        """Exact gain threshold ``k_c``: ``E||e||^2`` bounded iff ``0 < k < k_c``."""
        return stability_edge(lambda k: self.abscissa(k) < 0, 0.0, 1.0, rtol=rtol, limit=1e9)

    def steady_state_error(self, k: float) -> float:
        """``lim E||e(t)||^2`` for ``0 < k < k_c``: 0 for a constant leader, else the
        stationary solution of (ct)."""
        if self.abscissa(k) >= 0:
            return math.inf
        if not np.any(self.velocity):
            return 0.0
        b = np.tile(self.velocity, len(self.followers))
        m = np.linalg.solve(k * self._ops.a, b)
        rhs = np.outer(b, m) + np.outer(m, b)
        s = np.linalg.solve(self._ops.generator(k), rhs.ravel())
        return float(np.trace(s.reshape(self._ops.d, self._ops.d)))
