"""Helpers shared by the simulator tests."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from consensus_env.sim.dynamics import SimulationResult, simulate

#: Steps between the records of :func:`_monte_carlo_z`.
EVERY = 10


def _monte_carlo_z(
    net: Any,
    noise: Any,
    k: float,
    exact_msd: np.ndarray,
    *,
    n: int,
    x0: np.ndarray,
    h: float,
    steps: int,
    paths: int,
    **kw: Any,
) -> tuple[SimulationResult, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Monte Carlo from ``x0`` recorded every :data:`EVERY` steps (seed 2) against an
    exact ``E||delta_k||^2`` sequence: ``(result, record steps, z-scores of the msd,
    per-path squared drift of the average, its standard error per record)``."""
    res = simulate(
        net,
        noise,
        k,
        state_dim=n,
        x0=x0,
        paths=paths,
        horizon=h * steps,
        dt=h,
        record_every=EVERY,
        seed=2,
        **kw,
    )
    idx = np.arange(0, steps + 1, EVERY)
    z = (res.msd - exact_msd[idx]) / np.maximum(res.msd_se, 1e-300)
    drift = (res.average_drift**2).sum(-1)
    se = drift.std(axis=0, ddof=1) / np.sqrt(paths)
    return res, idx, z, drift, se


@pytest.fixture
def monte_carlo_z() -> Callable[..., Any]:
    """:func:`_monte_carlo_z`: a Monte Carlo run z-tested against exact moments."""
    return _monte_carlo_z
