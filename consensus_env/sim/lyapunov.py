"""Sample (almost-sure) Lyapunov exponents ``lim (1/t) log||delta(t)||``.

For linear noise the disagreement ``delta`` obeys a closed linear SDE (Lemma
A.3; also for per-agent gains) that ignores the network average, and
``log||delta||`` is additive over renormalisations.  The estimator runs the
one integrator (:meth:`~consensus_env.sim.dynamics.ConsensusSDE.step`) on
``delta`` itself in intervals of length ``interval``; after each interval it
records ``log||delta||``, removes the average and rescales ``delta`` to unit
norm (renormalising the disagreement, not the full state, so no cancellation
between a large average and a small ``delta`` occurs).  A path's estimate is
``(sum of logs after burn-in) / (horizon - burn_in)``; the confidence interval
is over independent paths.  The step-size check reruns at ``dt / 2``: the
Euler-Maruyama bias of the exponent is ``O(dt)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus_env.model.gains import parse_gain
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.sim.results import disagreement
from consensus_env.sim.sde import ConsensusSDE

__all__ = ["LyapunovEstimate", "sample_lyapunov_exponent"]


@dataclass(frozen=True)
class LyapunovEstimate:
    """Estimate of the sample Lyapunov exponent of ``delta``.

    Attributes
    ----------
    exponent : float
        Mean over paths of the per-path exponents.
    se : float
        Standard error over paths.
    ci : tuple of float
        ``exponent +- z se`` (``z = 1.96`` by default).
    per_path : ndarray, shape (paths,)
        Per-path exponents.
    dt, horizon, burn_in : float
        Euler-Maruyama step, run length and discarded transient.
    half_step : LyapunovEstimate or None
        The same estimate at ``dt / 2`` (step-size check).
    """

    exponent: float
    se: float
    ci: tuple[float, float]
    per_path: np.ndarray
    dt: float
    horizon: float
    burn_in: float
    half_step: LyapunovEstimate | None = None

    @property
    def step_difference(self) -> float | None:
        """``exponent(dt) - exponent(dt/2)`` (``None`` without the check)."""
        return None if self.half_step is None else self.exponent - self.half_step.exponent

    @property
    def extrapolated(self) -> tuple[float, float]:
        """Richardson extrapolation ``2 ell(dt/2) - ell(dt)`` to ``dt -> 0`` and its s.e.

        The Euler-Maruyama bias of the exponent is ``c dt + O(dt^2)``; without
        the step check this is ``(exponent, se)``.
        """
        if self.half_step is None:
            return self.exponent, self.se
        h = self.half_step
        return 2 * h.exponent - self.exponent, float(np.hypot(2 * h.se, self.se))


def sample_lyapunov_exponent(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: Any = None,
    *,
    gain_matrix: Any = None,
    state_dim: int = 1,
    paths: int = 200,
    horizon: float = 50.0,
    dt: float = 1e-2,
    interval: float = 0.5,
    burn_in: float | None = None,
    seed: int = 0,
    z: float = 1.96,
    check_step: bool = True,
) -> LyapunovEstimate:
    """Estimate ``lim (1/t) log||delta(t)||`` by long renormalised simulation.

    Parameters
    ----------
    gain, gain_matrix :
        One system's gain, shared by every path: a scalar ``k``, per agent
        ``(N,)``, ``K`` as ``(n, n)`` or per agent ``(N, n, n)`` (the no-batch
        reading of :func:`consensus_env.model.gains.parse_gain`).
    paths, horizon, dt :
        Independent paths, run length and Euler-Maruyama step.
    interval : float
        Renormalisation interval (a multiple of ``dt`` after rounding).
    burn_in : float, optional
        Initial time excluded from the average (default ``horizon / 10``).
    seed : int
        Seeds the initial directions and the Brownian increments.
    check_step : bool
        Also estimate at ``dt / 2`` with an independent seed.

    Notes
    -----
    Valid for linear noise (the renormalisation uses the homogeneity of the
    ``delta`` dynamics).  A nonlinear intensity function is rejected.
    """
    sde = ConsensusSDE(network, noise, state_dim)
    if not sde.noise.is_linear:
        raise TypeError(
            "renormalisation needs linear noise f_ji(x) = Sigma_ji x (the delta dynamics "
            "must be homogeneous); found a nonlinear intensity function"
        )
    substeps, h, n_int, n_burn, burn = _schedule(horizon, dt, interval, burn_in)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    g, gm = _system_gain(network, state_dim, gain, gain_matrix)
    logs = _renormalised_logs(sde, rng, paths, interval, substeps, n_int, n_burn, g, gm)
    per_path = logs / ((n_int - n_burn) * interval)
    est = float(per_path.mean())
    se = float(per_path.std(ddof=1) / np.sqrt(paths)) if paths > 1 else np.inf
    half = None
    if check_step:
        half = sample_lyapunov_exponent(
            network,
            sde.noise,
            gain,
            gain_matrix=gain_matrix,
            state_dim=state_dim,
            paths=paths,
            horizon=horizon,
            dt=h / 2,
            interval=interval,
            burn_in=burn,
            seed=seed + 1,
            z=z,
            check_step=False,
        )
    return LyapunovEstimate(
        exponent=est,
        se=se,
        ci=(est - z * se, est + z * se),
        per_path=per_path,
        dt=h,
        horizon=n_int * interval,
        burn_in=n_burn * interval,
        half_step=half,
    )


def _schedule(
    horizon: float, dt: float, interval: float, burn_in: float | None
) -> tuple[int, float, int, int, float]:
    """``(substeps, h, intervals, burn-in intervals, burn_in)`` of a run, checked."""
    if not (horizon > 0 and dt > 0 and interval >= dt):
        raise ValueError("need horizon > 0, dt > 0 and interval >= dt")
    burn = horizon / 10 if burn_in is None else float(burn_in)
    if not 0 <= burn < horizon:
        raise ValueError(f"burn_in must lie in [0, horizon), found {burn}")
    substeps = max(1, round(interval / dt))
    h = interval / substeps
    n_int = max(1, round(horizon / interval))
    n_burn = round(burn / interval)
    if n_burn >= n_int:
        raise ValueError(
            f"burn_in = {burn} rounds to {n_burn} renormalisation intervals of {interval}, "
            f"which leaves none of the {n_int} in horizon = {horizon} to average; lower "
            "burn_in or lengthen the horizon"
        )
    return substeps, h, n_int, n_burn, burn


def _system_gain(network: Network, state_dim: int, gain: Any, gain_matrix: Any) -> tuple[Any, Any]:
    """One system's gain for the batched integrator: ``(N,)`` / ``(N, n, n)`` are per
    agent here (no batch axis, :mod:`consensus_env.model.gains`' shape rule), handed
    on as ``(1, N)`` / ``(1, N, n, n)``."""
    form, value = parse_gain(gain, gain_matrix, num_agents=network.num_agents, state_dim=state_dim)
    g, gm = (value, None) if gain is not None else (None, value)
    if form == "agent":
        g = value[None]
    elif form == "agent_matrix":
        gm = value[None]
    return g, gm


def _renormalised_logs(
    sde: ConsensusSDE,
    rng: np.random.Generator,
    paths: int,
    interval: float,
    substeps: int,
    n_int: int,
    n_burn: int,
    g: Any,
    gm: Any,
) -> np.ndarray:
    """``sum log||delta||`` per path over the intervals after burn-in, ``delta``
    renormalised to unit norm (average removed) after every interval."""
    net, n = sde.network, sde.state_dim
    x = disagreement(rng.standard_normal((paths, net.num_agents, n)))
    x /= np.sqrt((x**2).sum(axis=(1, 2)))[:, None, None]
    logs = np.zeros(paths)
    for it in range(n_int):
        res = sde.step(x, interval, substeps, rng, gain=g, gain_matrix=gm)
        if res.diverged.any():
            raise FloatingPointError(
                "a path overflowed within one renormalisation interval; reduce interval"
            )
        d = disagreement(res.state)
        norm = np.sqrt((d**2).sum(axis=(1, 2)))
        if it >= n_burn:
            logs += np.log(norm)
        x = d / norm[:, None, None]
    return logs
