"""A decentralised gain law trained across the benchmark's training split.

:class:`LocalEstimateLaw` is a per-agent feedback law on the agent's own
noise estimate and degree: agent ``i`` plays

    log k_i(t) = theta_0 + theta_1 log khat_i(t) + theta_2 t / T + theta_3 log d_i
                 + theta_4 log(sigma_hat_max,i^2(t) / sigma_hat_i^2(t)),
    khat_i(t) = N / (2 (N - 1) sigma_hat_i^2(t)),

capped at the per-agent small-gain bound ``N / ((N - 1) sigma_hat_max,i^2)``
of the agent's noisiest link, clipped to the gain range and rising at most
``max_rise`` per step, with
``d_i`` the agent's number of neighbours, ``sigma_hat_i^2`` the
upper-confidence (``z = 2``) estimate from the agent's own links and
``sigma_hat_max,i^2`` the largest of its links' own estimates (a running link
statistic: how much noisier its worst link is than its links together)
(:class:`agents.adaptive.NoiseEstimator`, ``scope="local"`` of
:class:`agents.adaptive.AdaptiveKStar`).  While that estimate is
undetermined (fewer than 10 link-intervals, or a standard error too large)
the law uses the prior ``sigma_prior^2`` in its place (default ``1.5^2``,
the noisiest link the benchmark's family draws: a conservative start).
``theta = (0, 1, 0, 0, 0)`` without a prior and without the cap is adaptive k*
(local).  Two optional parameters learn the warm-up: ``theta_5`` scales the
prior, ``sigma_prior^2 = 1.5^2 exp(theta_5)`` (``prior_sigma2 exp(theta_5)``),
and ``theta_6`` sets the rise limit, ``max_rise = 1 + 0.5 exp(theta_6)``
(``theta_5 = theta_6 = 0``: the fixed warm-up above).  The return of the
mean-square reward is dominated by the first steps, so how fast the gains
may leave the prior matters as much as where they settle.  The law reads only
the agent's own link measurements, its degree, ``N`` and the clock, so one
``theta`` plays any graph of any size.

Safety layer: with a ``certificate`` (:class:`agents.certificate.ClosedLoopCertificate`
of the scenario, which the benchmark builds from the model, as the safety
layer of ``compare`` does) every gain vector is projected onto the certified
set ``C_alpha(P)`` after the cap and the rise limit, so every switching
sequence the law plays keeps ``E[delta^T P delta]`` decaying.  The law itself
never reads ``sigma``; the layer knows the model.

:func:`train_transfer_law` fits ``theta`` by CMA-ES (``cmaes``) on the
training draws only.  The normalised score of a candidate on training draw
``d`` is estimated on the generation's common-random-number episodes,

    s_d(theta) = (mean R_theta - mean R_k*) / (R_opt,d - R_k*,d),

(paired against k* on the same episodes; the denominator is the exact gap
between the exact per-agent optimum and k* of draw ``d``), and the fitness
is ``mean_d s_d + min(0, min_d s_d)``: the mean, with a draw that loses to
k* counted twice.  The learner never sees a held-out draw.  With ``certify``
(the default) it trains the law under the safety layer that it plays under.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.adaptive import AdaptiveKStar
from agents.base import Policy, StepContext
from agents.certificate import ClosedLoopCertificate
from consensus_env.scenario.spec import Scenario
from training.learners.cmaes import append_curve_row, crn_returns, new_curve_file

__all__ = ["LocalEstimateLaw", "TransferResult", "train_transfer_law"]

#: Search box of ``theta`` (the last two rows: the warm-up parameters).
THETA_BOUNDS = np.array(
    [[-3.0, 3.0], [0.0, 2.0], [-3.0, 3.0], [-2.0, 2.0], [-2.0, 2.0], [-3.0, 1.0], [-2.0, 3.0]]
)
#: ``theta`` of adaptive k* (local), the search's start.
THETA_KSTAR = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
#: ``sigma^2`` assumed while an estimate is undetermined (the family's noisiest link).
PRIOR_SIGMA2 = 1.5**2
#: Cap the estimator reports for an undetermined estimate.
_CAP = 1e6


class LocalEstimateLaw(AdaptiveKStar):
    """``log k_i = theta_0 + theta_1 log khat_i + theta_2 t/T + theta_3 log d_i
    + theta_4 log(sigma_hat_max,i^2 / sigma_hat_i^2)`` (module docstring).

    Parameters
    ----------
    scenario : Scenario
        A per-agent scenario (``action_mode="gain"``) with scalar noise on
        independent channels (as :class:`~agents.adaptive.AdaptiveKStar`).
    theta : array_like, shape (4,), (5,) or (7,)
        Finite parameters (four: ``theta_4 = 0``; seven: also the warm-up
        ``theta_5``, ``theta_6`` of the module docstring: ``prior_sigma2`` is
        scaled by ``exp(theta_5)`` and the rise limit set from ``theta_6``).
    prior_sigma2 : float or None
        ``sigma^2`` used while an agent's estimate is undetermined; ``None``:
        the estimator's cap (a gain at the bottom of the range, as adaptive k*).
    cap_links : bool
        Never above ``N / ((N - 1) sigma_hat_max,i^2)``, the per-agent
        small-gain bound at the noisiest of the agent's links (each link's
        upper-confidence estimate, the prior while undetermined), the bound
        :class:`~agents.adaptive.AdaptiveExact` also keeps.
    certificate : ClosedLoopCertificate, optional
        Project every gain vector onto its certified set (module docstring).
    """

    def __init__(
        self,
        scenario: Scenario,
        theta: Sequence[float],
        *,
        prior_sigma2: float | None = PRIOR_SIGMA2,
        cap_links: bool = True,
        certificate: ClosedLoopCertificate | None = None,
        name: str = "learned local law",
    ) -> None:
        super().__init__(scenario, multi_agent=True, scope="local", name=name)
        th = np.asarray(theta, dtype=np.float64).reshape(-1)
        if th.shape not in ((4,), (5,), (7,)) or not np.all(np.isfinite(th)):
            raise ValueError(f"theta must be 4, 5 or 7 finite numbers, found {theta!r}")
        if th.shape == (4,):
            th = np.append(th, 0.0)
        if prior_sigma2 is not None and not (
            isinstance(prior_sigma2, int | float) and 0 < prior_sigma2 < _CAP
        ):
            raise ValueError(f"prior_sigma2 must be a number in (0, {_CAP:g}) or None")
        if th.shape == (7,):
            if prior_sigma2 is not None:
                scaled = prior_sigma2 * float(np.exp(np.clip(th[5], -20.0, 5.0)))
                prior_sigma2 = min(scaled, 0.5 * _CAP)
            self.max_rise = 1.0 + 0.5 * float(np.exp(np.clip(th[6], -20.0, 20.0)))
            th = th[:5]
        if not isinstance(cap_links, bool):
            raise ValueError(f"cap_links must be a bool, found {cap_links!r}")
        if certificate is not None and not isinstance(certificate, ClosedLoopCertificate):
            raise TypeError(
                f"certificate must be a ClosedLoopCertificate, found {type(certificate).__name__}"
            )
        self.certificate = certificate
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
        log_s2 = np.log(np.maximum(s2, 1e-300))
        frac = (np.asarray(ctx.step, dtype=np.float64) / self.scenario.max_steps)[:, None]
        a, b, c, d, e = self.theta
        z = a + b * (np.log(self._kstar_factor) - log_s2) + c * frac + d * self._log_degree
        worst = self._worst_link() if (self.cap_links or e) else None
        if e:
            z = z + e * np.clip(np.log(np.maximum(worst, 1e-300)) - log_s2, -10.0, 10.0)
        k = np.exp(np.clip(z, -50.0, 50.0))
        if self.cap_links:
            k = np.minimum(k, 2.0 * self._kstar_factor / np.maximum(worst, 1e-300))
        k = self._limit(self._clip(k), ctx)
        if self.certificate is not None:  # after the rise limit: it may leave the set
            k = self.certificate.project(k)
        return k

    def _worst_link(self) -> np.ndarray:
        """``max_l sigma_hat_l^2`` over agent ``i``'s links ``l`` (upper-confidence link
        estimates, the prior while undetermined), shape (B, N)."""
        link = self.estimator.link_sigma2(self.confidence_z, cap=_CAP)  # (B, L)
        if self.prior_sigma2 is not None:
            link = np.where(link >= _CAP, self.prior_sigma2, link)
        return np.where(self._own[None], link[:, None, :], 0.0).max(axis=-1)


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
    certify: bool = True,
    warmup: bool = False,
) -> TransferResult:
    """Fit ``theta`` of :class:`LocalEstimateLaw` on training draws (module docstring).

    Parameters
    ----------
    anchors : sequence of (Scenario, Policy, float)
        Per training draw: the scenario, its k* policy and the exact gap
        ``R_opt - R_k*`` (> 0).
    budget_seconds, max_generations : float, int or None
        Wall time, checked after each generation; stop after this many generations.
    episodes_per_generation : int
        Common episodes per draw and generation (seeded ``seed * 10^6 + g E``,
        far from the evaluation seeds).
    seed, sigma0 : int, float
        Seeds CMA-ES and the episodes; the initial CMA-ES step.
    out_dir : path, optional
        Where to write ``learning_curve.csv`` (generation, wall seconds, mean
        training score of the CMA-ES mean, its worst draw).
    certify : bool
        Train the law under each draw's closed-loop certificate (the safety
        layer it plays under in the benchmark); ``False``: train the law as it
        would play without the layer (its own caps only).
    warmup : bool
        Also learn the warm-up ``theta_5``, ``theta_6`` (seven parameters
        instead of five).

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
    _check_anchors(anchors, budget_seconds)
    certs = [certificate_for(sc) if certify else None for sc, _, _ in anchors]
    dim = 7 if warmup else 5
    opt = CMA(
        mean=THETA_KSTAR[:dim].copy(),
        sigma=float(sigma0),
        bounds=THETA_BOUNDS[:dim],
        seed=int(seed),
    )
    curve = new_curve_file(out_dir, ("generation", "wall_seconds", "mean_score", "worst_score"))
    t0 = time.perf_counter()
    gen = episodes = 0
    n_ep = episodes_per_generation
    while True:
        ep_seed = int(seed) * 1_000_000 + gen * n_ep
        refs = [crn_returns(kstar, sc, n_ep, ep_seed).mean() for sc, kstar, _ in anchors]

        def scores(theta: np.ndarray, refs: list = refs, ep_seed: int = ep_seed) -> list:
            return _training_scores(theta, anchors, certs, refs, n_ep, ep_seed)

        sols = []
        for _ in range(opt.population_size):
            x = opt.ask()
            sc_x = scores(x)
            value = -float(np.mean(sc_x) + min(0.0, min(sc_x)))
            sols.append((x, value if np.isfinite(value) else 1e300))
        mean_scores = scores(opt.mean)
        opt.tell(sols)
        gen += 1
        episodes += n_ep * len(anchors) * (opt.population_size + 2)
        wall = time.perf_counter() - t0
        append_curve_row(curve, (gen, wall, float(np.mean(mean_scores)), float(min(mean_scores))))
        if wall > budget_seconds or (max_generations is not None and gen >= max_generations):
            break
    return TransferResult(
        theta=np.asarray(opt.mean, dtype=np.float64).copy(),
        generations=gen,
        episodes=episodes,
        wall_seconds=time.perf_counter() - t0,
        curve_path=curve,
    )


def certificate_for(scenario: Scenario) -> ClosedLoopCertificate:
    """The closed-loop certificate the law plays under on ``scenario`` (per-agent
    anchors: k*, the rate-optimal common gain and the paper's rule per agent)."""
    return ClosedLoopCertificate.for_scenario(scenario, per_agent=True)


def _check_anchors(anchors: Sequence[tuple[Scenario, Policy, float]], budget: float) -> None:
    if not anchors:
        raise ValueError("train_transfer_law needs at least one training draw, found none")
    for sc, _, gap in anchors:
        if not (np.isfinite(gap) and gap > 0):
            raise ValueError(f"training draw {sc.name!r}: exact gap must be > 0, found {gap!r}")
    if not (budget > 0):
        raise ValueError(f"budget_seconds must be > 0, found {budget!r}")


def _training_scores(
    theta: np.ndarray,
    anchors: Sequence[tuple[Scenario, Policy, float]],
    certs: Sequence[ClosedLoopCertificate | None],
    refs: Sequence[float],
    episodes: int,
    ep_seed: int,
) -> list[float]:
    """``s_d(theta)`` of the module docstring on each training draw's common episodes."""
    out = []
    for (sc, _, gap), cert, ref in zip(anchors, certs, refs, strict=True):
        law = LocalEstimateLaw(sc, theta, certificate=cert)
        r = crn_returns(law, sc, episodes, ep_seed).mean()
        out.append((r - ref) / gap if np.isfinite(r) else -1e300)
    return out
