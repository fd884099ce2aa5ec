"""Monte Carlo of a scenario at a constant gain, as a ``SimulationResult``.

The episodes run in :class:`~consensus_env.envs.episode_batch.EpisodeBatch` (the same
integrator call, link draws, factor laws, leader and delay handling as the
environments), path ``i`` with the generator ``default_rng([seed, i])``;
the time step is the scenario's own (``control_interval / substeps``) and the
horizon is rounded to whole control intervals.  ``consensus-env simulate``
uses it for scenarios with open-problem fields.
"""

from __future__ import annotations

import numpy as np

from consensus_env.envs.episode_batch import EpisodeBatch
from consensus_env.scenario.spec import Scenario
from consensus_env.sim.dynamics import SimulationResult

__all__ = ["simulate_scenario"]


def simulate_scenario(
    sc: Scenario, gain: float, *, paths: int = 2000, horizon: float | None = None, seed: int = 0
) -> SimulationResult:
    """``paths`` episodes of ``sc`` at the constant gain ``gain``, recorded per interval."""
    if isinstance(paths, bool) or not isinstance(paths, int) or paths < 1:
        raise ValueError(f"paths must be a positive integer, found {paths!r}")
    steps = sc.max_steps if horizon is None else max(1, round(horizon / sc.control_interval))
    batch = EpisodeBatch(sc, paths)
    batch.reset(np.arange(paths), [np.random.default_rng([seed, i]) for i in range(paths)])
    dis = np.empty((paths, steps + 1))
    avg = np.empty((paths, steps + 1, sc.state_dim))
    died = np.full(paths, np.inf)
    times = sc.control_interval * np.arange(steps + 1)

    def record(t: int) -> None:
        x = batch.state
        avg[:, t] = x.mean(axis=1)
        dis[:, t] = ((x - avg[:, t][:, None]) ** 2).sum(axis=(1, 2))

    record(0)
    for t in range(1, steps + 1):
        out = batch.step(gain=np.full(paths, float(gain)))
        record(t)
        new = out.terminated & ~np.isfinite(died)
        died[new] = times[t]
    return SimulationResult(times=times, disagreement=dis, average=avg, diverged_time=died)
