"""The open-problem scenario fields inside the environments' episode batch.

:class:`OpenProblemIntervals` advances the episodes of
:class:`~consensus_env.envs.episode_batch.EpisodeBatch` by one control interval when
the scenario sets any of

``channel_law``
    Discrete-time channel factors (:mod:`consensus_env.open_problems.discrete`):
    the integrator is fed the law's standardised factors instead of Gaussian
    normals, with step ``h = control_interval / substeps = 1``; an action's
    gain ``k`` is ``eps mu``.
``link_failure``
    ``{"p": p, "recover": r or None}``: links up or down per control interval
    (:mod:`consensus_env.open_problems.link_failure`), the integrator's
    ``channel_weight``.
``leader``
    ``{"agent": l, "velocity": v}``: agent ``l`` ignores the gain it is given
    (its gain is forced to 0) and moves at ``v``
    (:mod:`consensus_env.open_problems.leader`); the others track it.
``delay_steps``
    ``tau`` integrator steps of measurement delay
    (:mod:`consensus_env.open_problems.delay`): each substep applies the
    integrator's step to the delayed state and adds its increment to the
    current one; the measurements returned are the delayed ones the agents use.

Random draws per episode and interval, in this order and whatever the action:
``M`` link uniforms (with ``link_failure``), then the interval's factors or
normals from the episode's generator.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from consensus_env.model.network import Network
from consensus_env.open_problems.laws import ChannelLaw, make_law
from consensus_env.sim.dynamics import ConsensusSDE, IntervalResult

__all__ = ["OpenProblemIntervals"]


class OpenProblemIntervals:
    """Per-episode state (link states, delay history) and the interval step.

    Parameters
    ----------
    scenario : Scenario
        With at least one open-problem field.
    network : Network
        The episodes' graph.
    num_envs : int
        Episodes in the batch.
    """

    def __init__(self, scenario: Any, network: Network, num_envs: int) -> None:
        self.scenario = sc = scenario
        self.network = network
        self.num_envs = num_envs
        self.law: ChannelLaw | None = make_law(dict(sc.channel_law)) if sc.channel_law else None
        lf = sc.link_failure or None
        self.p_up = None if lf is None else float(lf["p"])
        recover = None if lf is None else lf.get("recover")
        if lf is not None:
            self.recover = self.p_up if recover is None else float(recover)
            self.fail = (
                (1.0 - self.p_up)
                if recover is None
                else self.recover * (1.0 - self.p_up) / self.p_up
            )
        self.iid = recover is None
        self.links = np.zeros((num_envs, network.num_links), dtype=bool)
        self.fresh = np.ones(num_envs, dtype=bool)  # next link draw is stationary
        ld = sc.leader or None
        self.leader = None if ld is None else int(ld["agent"])
        n = sc.state_dim
        v = 0.0 if ld is None else ld.get("velocity", 0.0)
        self.velocity = np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy()
        self.tau = int(sc.delay_steps)
        self.history = (
            np.zeros((num_envs, self.tau + 1, network.num_agents, n)) if self.tau else None
        )

    # ---------------------------------------------------------------- reset
    def reset(self, envs: np.ndarray, states: np.ndarray) -> None:
        """New episodes: stationary link draw next, constant delay history."""
        self.fresh[envs] = True
        if self.history is not None:
            self.history[envs] = states[:, None]

    # ------------------------------------------------------------- helpers
    def _leader_inputs(
        self, gain: Any, gain_matrix: Any, drive: Any, batch: int
    ) -> tuple[Any, Any, Any]:
        if self.leader is None:
            return gain, gain_matrix, drive
        big_n, n, lead = self.network.num_agents, self.scenario.state_dim, self.leader
        if gain_matrix is not None:
            gm = np.asarray(gain_matrix, dtype=np.float64)
            if gm.ndim == 3:  # per path (batch, n, n)
                gm = gm[:, None]
            gm = np.broadcast_to(gm, (batch, big_n, n, n)).copy()
            gm[:, lead] = 0.0
            gain_matrix = gm
        elif gain is not None:
            g = np.asarray(gain, dtype=np.float64)
            g = np.broadcast_to(g.reshape(batch, -1) if g.ndim else g, (batch, big_n)).copy()
            g[:, lead] = 0.0
            gain = g
        d = np.zeros((batch, big_n, n)) if drive is None else np.array(drive, dtype=np.float64)
        d[:, lead] = self.velocity
        return gain, gain_matrix, d

    def _link_weights(self, envs: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        m = self.network.num_links
        u = np.stack([rngs[i].random(m) for i in range(len(envs))])
        old = self.links[envs]
        stationary = u < self.p_up
        if self.iid:
            new = stationary
        else:
            markov = np.where(old, u >= self.fail, u < self.recover)
            new = np.where(self.fresh[envs][:, None], stationary, markov)
        self.links[envs] = new
        self.fresh[envs] = False
        return new[:, self.network.channel_link].astype(np.float64)

    def _normals(
        self, sde: ConsensusSDE, rngs: Sequence[np.random.Generator], substeps: int
    ) -> np.ndarray:
        if self.law is None:
            return sde.draw_normals(list(rngs), len(rngs), substeps)
        c = sde.num_brownian
        return np.concatenate(
            [self.law.standardized(r, (substeps, 1, c), sde.dtype) for r in rngs], axis=1
        )

    # ----------------------------------------------------------------- step
    def advance(
        self,
        sde: ConsensusSDE,
        x: np.ndarray,
        envs: np.ndarray,
        rngs: Sequence[np.random.Generator],
        *,
        gain: Any,
        gain_matrix: Any,
        noise_scale: np.ndarray,
        drive: Any,
    ) -> IntervalResult:
        """One control interval of episodes ``envs`` (states ``x``), with measurements."""
        sc = self.scenario
        batch = len(envs)
        gain, gain_matrix, drive = self._leader_inputs(gain, gain_matrix, drive, batch)
        weight = None if self.p_up is None else self._link_weights(envs, rngs)
        normals = self._normals(sde, rngs, sc.substeps)
        kwargs = dict(
            gain=gain,
            gain_matrix=gain_matrix,
            noise_scale=noise_scale,
            drive=drive,
            measure=True,
            channel_weight=weight,
        )
        if self.history is None:
            return sde.integrate(x, sc.control_interval, normals, **kwargs)
        h = sc.control_interval / sc.substeps
        hist = self.history[envs]
        cur = x.astype(np.float64)
        meas = np.zeros((batch, self.network.num_channels, sc.state_dim))
        diverged = np.zeros(batch, dtype=bool)
        for s in range(sc.substeps):
            old = hist[:, 0]
            res = sde.integrate(old, h, normals[s : s + 1], **kwargs)
            cur = cur + (res.state - old)
            meas += res.measurements * (h / sc.control_interval)
            diverged |= res.diverged | ~np.all(np.isfinite(cur), axis=(1, 2))
            hist = np.concatenate([hist[:, 1:], cur[:, None]], axis=1)
        # a diverged path keeps its start state, as the integrator does
        cur = np.where(diverged[:, None, None], x, cur)
        hist[diverged] = x[diverged][:, None]
        meas[diverged] = 0.0
        self.history[envs] = hist
        return IntervalResult(state=cur, measurements=meas, diverged=diverged)
