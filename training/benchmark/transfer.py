"""A decentralised gain law trained across the benchmark's training split.

:class:`LocalEstimateLaw` is a per-agent feedback law on the agent's own
noise estimate and degree: agent ``i`` plays

    log k_i(t) = theta_0 + theta_1 log khat_i(t) + theta_2 t / T + theta_3 log d_i,
    khat_i(t) = N / (2 (N - 1) sigma_hat_i^2(t)),

capped at the per-agent small-gain bound ``N / ((N - 1) sigma_hat_max,i^2)``
of the agent's noisiest link, clipped to the gain range and rising at most
``max_rise`` per step, with
``d_i`` the agent's number of neighbours and ``sigma_hat_i^2`` the
upper-confidence (``z = 2``) estimate from the agent's own links
(:class:`agents.adaptive.NoiseEstimator`, ``scope="local"`` of
:class:`agents.adaptive.AdaptiveKStar`).  While that estimate is
undetermined (fewer than 10 link-intervals, or a standard error too large)
the law uses the prior ``sigma_prior^2`` in its place (default ``1.5^2``,
the noisiest link the benchmark's family draws: a conservative start).
``theta = (0, 1, 0, 0)`` without a prior and without the cap is adaptive k*
(local).  The law reads only the agent's own link measurements, its degree,
``N`` and the clock, so one ``theta`` plays any
graph of any size.

:func:`train_transfer_law` fits ``theta`` by CMA-ES (``cmaes``) on the
training draws only.  The normalised score of a candidate on training draw
``d`` is estimated on the generation's common-random-number episodes,

    s_d(theta) = (mean R_theta - mean R_k*) / (R_opt,d - R_k*,d),

(paired against k* on the same episodes; the denominator is the exact gap
between the exact per-agent optimum and k* of draw ``d``), and the fitness
is ``mean_d s_d + min(0, min_d s_d)``: the mean, with a draw that loses to
k* counted twice.  The learner never sees a held-out draw.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.adaptive import AdaptiveKStar
from agents.base import Policy, StepContext
from consensus_env.scenario.spec import Scenario
from training.evaluate import rollout

__all__ = ["LocalEstimateLaw", "TransferResult", "train_transfer_law"]

#: Search box of ``theta``.
THETA_BOUNDS = np.array([[-3.0, 3.0], [0.0, 2.0], [-3.0, 3.0], [-2.0, 2.0]])
#: ``theta`` of adaptive k* (local), the search's start.
THETA_KSTAR = np.array([0.0, 1.0, 0.0, 0.0])
#: ``sigma^2`` assumed while an estimate is undetermined (the family's noisiest link).
PRIOR_SIGMA2 = 1.5**2
#: Cap the estimator reports for an undetermined estimate.
_CAP = 1e6


class LocalEstimateLaw(AdaptiveKStar):
    """``log k_i = theta_0 + theta_1 log khat_i + theta_2 t/T + theta_3 log d_i`` (module
    docstring).

    Parameters
    ----------
    scenario : Scenario
        A per-agent scenario (``action_mode="gain"``) with scalar noise on
        independent channels (as :class:`~agents.adaptive.AdaptiveKStar`).
    theta : array_like, shape (4,)
        Finite parameters.
    prior_sigma2 : float or None
        ``sigma^2`` used while an agent's estimate is undetermined; ``None``:
        the estimator's cap (a gain at the bottom of the range, as adaptive k*).
    cap_links : bool
        Never above ``N / ((N - 1) sigma_hat_max,i^2)``, the per-agent
        small-gain bound at the noisiest of the agent's links (each link's
        upper-confidence estimate, the prior while undetermined), the bound
        :class:`~agents.adaptive.AdaptiveExact` also keeps.
    """

    def __init__(
        self,
        scenario: Scenario,
        theta: Sequence[float],
        *,
        prior_sigma2: float | None = PRIOR_SIGMA2,
        cap_links: bool = True,
        name: str = "learned local law",
    ) -> None:
        super().__init__(scenario, multi_agent=True, scope="local", name=name)
        th = np.asarray(theta, dtype=np.float64).reshape(-1)
        if th.shape != (4,) or not np.all(np.isfinite(th)):
            raise ValueError(f"theta must be 4 finite numbers, found {theta!r}")
        if prior_sigma2 is not None and not (
            isinstance(prior_sigma2, int | float) and 0 < prior_sigma2 < _CAP
        ):
            raise ValueError(f"prior_sigma2 must be a number in (0, {_CAP:g}) or None")
        if not isinstance(cap_links, bool):
            raise ValueError(f"cap_links must be a bool, found {cap_links!r}")
        self.theta = th
        self.prior_sigma2 = prior_sigma2
        self.cap_links = cap_links
        self._log_degree = np.log(np.maximum(self.network.neighbor_counts, 1))
        inc = np.asarray(self.estimator._incidence)
        self._own = inc > 0  # (N, L): agent i's links

    def gains(self, ctx: StepContext) -> np.ndarray:
        self._observe(ctx)
        s2 = self.estimator.agent_sigma2(self.confidence_z, cap=_CAP, min_units=self.min_units)
        if self.prior_sigma2 is not None:
            s2 = np.where(s2 >= _CAP, self.prior_sigma2, s2)
        log_khat = np.log(self._kstar_factor) - np.log(np.maximum(s2, 1e-300))
        frac = (np.asarray(ctx.step, dtype=np.float64) / self.scenario.max_steps)[:, None]
        a, b, c, d = self.theta
        k = np.exp(np.clip(a + b * log_khat + c * frac + d * self._log_degree, -50.0, 50.0))
        if self.cap_links:
            k = np.minimum(k, self._link_cap())
        return self._limit(self._clip(k), ctx)

    def _link_cap(self) -> np.ndarray:
        """``N / ((N - 1) max_l sigma_hat_l^2)`` over agent ``i``'s links ``l``, shape (B, N)."""
        link = self.estimator.link_sigma2(self.confidence_z, cap=_CAP)  # (B, L)
        if self.prior_sigma2 is not None:
            link = np.where(link >= _CAP, self.prior_sigma2, link)
        worst = np.where(self._own[None], link[:, None, :], 0.0).max(axis=-1)
        return 2.0 * self._kstar_factor / np.maximum(worst, 1e-300)


@dataclass(frozen=True)
class TransferResult:
    """What :func:`train_transfer_law` found."""

    theta: np.ndarray
    generations: int
    episodes: int
    wall_seconds: float
    curve_path: Path | None


def train_transfer_law(
    anchors: Sequence[tuple[Scenario, Policy, float]],
    *,
    budget_seconds: float,
    max_generations: int | None = None,
    episodes_per_generation: int = 32,
    seed: int = 0,
    sigma0: float = 0.3,
    out_dir: Path | None = None,
) -> TransferResult:
    """Fit ``theta`` of :class:`LocalEstimateLaw` on training draws (module docstring).

    Parameters
    ----------
    anchors : sequence of (Scenario, Policy, float)
        Per training draw: the scenario, its k* policy and the exact gap
        ``R_opt - R_k*`` (> 0).
    budget_seconds : float
        Wall time, checked after each generation.
    max_generations : int, optional
        Stop after this many generations.
    episodes_per_generation : int
        Common episodes per draw and generation (seeded ``seed * 10^6 + g E``,
        far from the evaluation seeds).
    seed : int
        Seeds CMA-ES and the episodes.
    sigma0 : float
        Initial CMA-ES step.
    out_dir : path, optional
        Where to write ``learning_curve.csv`` (generation, wall seconds, mean
        training score of the CMA-ES mean, its worst draw).

    Raises
    ------
    ValueError
        No anchors, a gap that is not > 0, a budget that is not > 0 or
        ``cmaes`` missing.
    """
    try:
        from cmaes import CMA
    except ImportError:
        raise ValueError(
            'the transfer learner needs the cmaes package: pip install -e ".[search]"'
        ) from None
    if not anchors:
        raise ValueError("train_transfer_law needs at least one training draw, found none")
    for sc, _, gap in anchors:
        if not (np.isfinite(gap) and gap > 0):
            raise ValueError(f"training draw {sc.name!r}: exact gap must be > 0, found {gap!r}")
    if not (budget_seconds > 0):
        raise ValueError(f"budget_seconds must be > 0, found {budget_seconds!r}")
    opt = CMA(mean=THETA_KSTAR.copy(), sigma=float(sigma0), bounds=THETA_BOUNDS, seed=int(seed))
    curve = None
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        curve = Path(out_dir) / "learning_curve.csv"
        with open(curve, "w", newline="") as fh:
            csv.writer(fh).writerow(("generation", "wall_seconds", "mean_score", "worst_score"))
    t0 = time.perf_counter()
    gen = episodes = 0
    while True:
        ep_seed = int(seed) * 1_000_000 + gen * episodes_per_generation
        refs = [
            rollout(
                kstar,
                sc,
                episodes=episodes_per_generation,
                seed=ep_seed,
                num_envs=episodes_per_generation,
                multi_agent=True,
            ).returns.mean()
            for sc, kstar, _ in anchors
        ]

        def scores(theta: np.ndarray, refs: list[float] = refs, ep_seed: int = ep_seed) -> list:
            out = []
            for (sc, _, gap), ref in zip(anchors, refs, strict=True):
                r = rollout(
                    LocalEstimateLaw(sc, theta),
                    sc,
                    episodes=episodes_per_generation,
                    seed=ep_seed,
                    num_envs=episodes_per_generation,
                    multi_agent=True,
                ).returns.mean()
                out.append((r - ref) / gap if np.isfinite(r) else -1e300)
            return out

        sols = []
        for _ in range(opt.population_size):
            x = opt.ask()
            sc_x = scores(x)
            value = -float(np.mean(sc_x) + min(0.0, min(sc_x)))
            sols.append((x, value if np.isfinite(value) else 1e300))
        mean_scores = scores(opt.mean)
        opt.tell(sols)
        gen += 1
        episodes += episodes_per_generation * len(anchors) * (opt.population_size + 2)
        wall = time.perf_counter() - t0
        if curve is not None:
            with open(curve, "a", newline="") as fh:
                csv.writer(fh).writerow(
                    (gen, wall, float(np.mean(mean_scores)), float(np.min(mean_scores)))
                )
        if wall > budget_seconds or (max_generations is not None and gen >= max_generations):
            break
    return TransferResult(
        theta=np.asarray(opt.mean, dtype=np.float64).copy(),
        generations=gen,
        episodes=episodes,
        wall_seconds=time.perf_counter() - t0,
        curve_path=curve,
    )
