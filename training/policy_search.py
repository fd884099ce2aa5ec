"""Derivative-free policy search: per-agent gains learned by CMA-ES from simulated returns.

A learner that needs no gradient and no model: it draws candidate per-agent
gain vectors from the CMA-ES of the ``cmaes`` library (Hansen's covariance
matrix adaptation, ``pip install -e ".[search]"``), plays each on a batch of
simulated episodes of the per-agent env (the same simulator the RL learners
train on), and feeds the mean returns back.  It never reads the moment
engine or ``sigma``: like PPO it learns from returns alone, so the exact
per-agent optimum is an independent check of it.

Variance reduction: all candidates of a generation play the *same*
episodes (common random numbers), so their ranking is a paired comparison;
each generation draws fresh episodes (seeded ``seed * 10^6 + g *
episodes``, far from the evaluation seeds of ``compare``) so the search does
not overfit a fixed set.  The search runs in ``log k`` within the scenario's
gain range; the result is the CMA-ES mean at the end (not the luckiest
sample), an open-loop :class:`~agents.base.AgentGains` policy whose exact
expected return the moment engine can compute.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.adaptive import EstimateFeedback
from agents.base import AgentGains, Policy
from consensus_env.scenarios import Scenario
from training.evaluate import rollout

__all__ = ["SearchResult", "check_search", "search", "search_agent_gains", "search_feedback"]


@dataclass(frozen=True)
class SearchResult:
    """What :func:`search_agent_gains` found."""

    policy: Policy
    generations: int
    episodes: int
    agent_steps: int
    wall_seconds: float
    curve_path: Path | None


def search_agent_gains(
    scenario: Scenario,
    *,
    budget_seconds: float = 300.0,
    episodes_per_generation: int = 64,
    population: int | None = None,
    sigma0: float = 0.5,
    seed: int = 0,
    max_generations: int | None = None,
    out_dir: Path | None = None,
    name: str = "CMA-ES per-agent gains",
    progress: bool = False,
) -> SearchResult:
    """Per-agent constant gains maximising the simulated mean return (module docstring).

    Parameters
    ----------
    scenario : Scenario
        A per-agent scenario (``action_mode`` ``"gain"``).
    budget_seconds : float
        Wall-time budget (checked after each generation).
    episodes_per_generation : int
        Common-random-number episodes every candidate of a generation plays.
    population : int, optional
        CMA-ES population (default ``4 + 3 ln N``).
    sigma0 : float
        Initial step size in ``log k``.
    seed : int
        Seeds CMA-ES and the episodes.
    max_generations : int, optional
        Stop after this many generations (exact, reproducible runs).
    out_dir : path, optional
        Where to write ``learning_curve.csv`` (columns as
        :mod:`training.selection`: agent-steps, wall seconds, mean, median and
        ``CVaR_95`` of the CMA-ES mean's returns on the generation's episodes).
    name : str
        The result's policy name.
    progress : bool
        Draw a ``search (budget)`` bar on stderr.

    Raises
    ------
    ValueError
        A scenario without per-agent gains; a budget that is not a number > 0
        (or ``inf`` without ``max_generations``); ``episodes_per_generation``
        (>= 2), ``population`` (>= 4), ``max_generations`` (>= 1) or ``seed`` (>= 0)
        that is not such an integer; ``sigma0`` not finite and > 0; or
        ``cmaes`` missing (the message names the extra).
    """
    try:
        from cmaes import CMA
    except ImportError:
        raise ValueError(
            'the CMA-ES learner needs the cmaes package: pip install -e ".[search]"'
        ) from None

    if scenario.action_mode != "gain":
        raise ValueError(
            f"per-agent gain search needs action_mode='gain', found {scenario.action_mode!r}"
        )
    _check_options(
        budget_seconds=budget_seconds,
        episodes_per_generation=episodes_per_generation,
        sigma0=sigma0,
        seed=seed,
        max_generations=max_generations,
        population=population,
    )
    n_agents = scenario.num_agents
    lo, hi = scenario.gain_range
    lo = max(lo, 1e-6)
    bounds = np.tile([np.log(lo), np.log(hi)], (n_agents, 1))
    start = np.full(n_agents, 0.5 * (np.log(lo) + np.log(hi)))
    opt = CMA(
        mean=start,
        sigma=float(sigma0),
        bounds=bounds,
        seed=int(seed),
        population_size=population,
    )
    return _run_cma(
        opt,
        lambda z, label: AgentGains(scenario, np.exp(z), name=label),
        scenario,
        multi_agent=True,
        budget_seconds=budget_seconds,
        episodes_per_generation=episodes_per_generation,
        seed=seed,
        max_generations=max_generations,
        out_dir=out_dir,
        name=name,
        progress=progress,
    )


def search_feedback(
    scenario: Scenario,
    *,
    budget_seconds: float = 300.0,
    episodes_per_generation: int = 64,
    sigma0: float = 0.3,
    seed: int = 0,
    max_generations: int | None = None,
    out_dir: Path | None = None,
    name: str = "CMA-ES feedback on σ̂",
    progress: bool = False,
) -> SearchResult:
    """Tune the closed-loop law :class:`~agents.adaptive.EstimateFeedback` by CMA-ES.

    Central scenarios (one gain).  The search starts from ``theta`` of k* at the
    point estimate and plays each candidate on the generation's common
    episodes of the central env, exactly as :func:`search_agent_gains` does for
    per-agent gains (same curve file, same seeding, same checks of the options).
    """
    try:
        from cmaes import CMA
    except ImportError:
        raise ValueError(
            'the CMA-ES learner needs the cmaes package: pip install -e ".[search]"'
        ) from None

    if scenario.action_mode != "scalar":
        raise ValueError(
            "feedback search needs a central scalar gain, found action_mode="
            f"{scenario.action_mode!r}"
        )
    _check_options(
        budget_seconds=budget_seconds,
        episodes_per_generation=episodes_per_generation,
        sigma0=sigma0,
        seed=seed,
        max_generations=max_generations,
    )
    n = scenario.num_agents
    start = np.array([np.log(n / (2.0 * (n - 1))), 1.0, 0.0])
    bounds = np.array([[-10.0, 10.0], [0.0, 3.0], [-5.0, 5.0]])
    opt = CMA(mean=start, sigma=float(sigma0), bounds=bounds, seed=int(seed))
    return _run_cma(
        opt,
        lambda th, label: EstimateFeedback(scenario, th, name=label),
        scenario,
        multi_agent=False,
        budget_seconds=budget_seconds,
        episodes_per_generation=episodes_per_generation,
        seed=seed,
        max_generations=max_generations,
        out_dir=out_dir,
        name=name,
        progress=progress,
    )


def _check_options(
    *,
    budget_seconds: Any,
    episodes_per_generation: Any,
    sigma0: Any,
    seed: Any,
    max_generations: Any,
    population: Any = None,
) -> None:
    """The options both searches share, checked before CMA-ES sees them (its own
    checks are bare ``assert``s, and a NaN budget would never stop the loop)."""

    def integer(name: str, value: Any, low: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, found {value!r}")

    def real(value: Any) -> bool:
        return not isinstance(value, bool) and isinstance(value, int | float | np.number)

    if not (real(budget_seconds) and budget_seconds > 0):
        raise ValueError(f"budget_seconds must be a number > 0, found {budget_seconds!r}")
    if not np.isfinite(budget_seconds) and max_generations is None:
        raise ValueError("budget_seconds=inf needs max_generations (else the search never stops)")
    integer("episodes_per_generation", episodes_per_generation, 2)
    if not (real(sigma0) and np.isfinite(sigma0) and sigma0 > 0):
        raise ValueError(f"sigma0 must be a finite number > 0 (in log k), found {sigma0!r}")
    integer("seed", seed, 0)
    if max_generations is not None:
        integer("max_generations", max_generations, 1)
    if population is not None:
        # Below 4 CMA-ES has one parent and divides by a zero rank-mu rate.
        integer("population", population, 4)


def _run_cma(
    opt: Any,
    make_policy: Callable[[np.ndarray, str], Policy],
    scenario: Scenario,
    *,
    multi_agent: bool,
    budget_seconds: float,
    episodes_per_generation: int,
    seed: int,
    max_generations: int | None,
    out_dir: Path | None,
    name: str,
    progress: bool = False,
) -> SearchResult:
    """The CMA-ES loop both searches share (module docstring: common episodes per
    generation, fresh seeds per generation, the CMA-ES mean as the result).

    ``make_policy(x, label)`` turns a search point into a policy; each generation
    plays every candidate and the current mean on the same episodes and appends
    the mean's returns to the learning curve.  ``progress`` draws a
    ``search (budget)`` bar in seconds on stderr.
    """
    from training.progress import progress_bar
    from training.stats import cvar

    bar = progress_bar(
        float(budget_seconds) if np.isfinite(budget_seconds) else None,
        desc="search (budget)",
        unit="s",
        disable=not progress,
        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}{postfix}]",
    )

    curve = _curve_file(out_dir)
    steps_per_episode = scenario.max_steps * (scenario.num_agents if multi_agent else 1)
    t0 = time.perf_counter()
    gen = episodes = 0

    def returns(policy: Policy, ep_seed: int) -> np.ndarray:
        return rollout(
            policy,
            scenario,
            episodes=episodes_per_generation,
            seed=ep_seed,
            num_envs=episodes_per_generation,
            multi_agent=multi_agent,
        ).returns

    while True:
        ep_seed = int(seed) * 1_000_000 + gen * episodes_per_generation
        sols = []
        for _ in range(opt.population_size):
            x = opt.ask()
            # CMA-ES minimises; a non-finite mean (overflow) ranks last.
            value = -float(np.mean(returns(make_policy(x, "candidate"), ep_seed)))
            sols.append((x, value if np.isfinite(value) else 1e300))
        # The CMA-ES mean on the same episodes: the learning curve of the result.
        mean_ret = returns(make_policy(opt.mean, "mean"), ep_seed)
        opt.tell(sols)
        gen += 1
        episodes += episodes_per_generation * (opt.population_size + 1)
        wall = time.perf_counter() - t0
        if curve is not None:
            with open(curve, "a", newline="") as fh:
                csv.writer(fh).writerow(
                    (
                        episodes * steps_per_episode,
                        wall,
                        float(np.mean(mean_ret)),
                        float(np.median(mean_ret)),
                        cvar(mean_ret, 0.95),
                    )
                )
        bar.update(min(wall, float(budget_seconds)) - bar.n)
        bar.set_postfix_str(f"{gen} generations", refresh=False)
        if wall > budget_seconds or (max_generations is not None and gen >= max_generations):
            break
    bar.close()
    return SearchResult(
        policy=make_policy(opt.mean, name),
        generations=gen,
        episodes=episodes,
        agent_steps=episodes * steps_per_episode,
        wall_seconds=time.perf_counter() - t0,
        curve_path=curve,
    )


def _curve_file(out_dir: Path | None) -> Path | None:
    if out_dir is None:
        return None
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    curve = Path(out_dir) / "learning_curve.csv"
    with open(curve, "w", newline="") as fh:
        csv.writer(fh).writerow(("timesteps", "wall_seconds", "mean", "median", "cvar95"))
    return curve


def search(scenario: Scenario, **kwargs) -> SearchResult:
    """:func:`search_agent_gains` for per-agent scenarios, :func:`search_feedback` for
    central ones."""
    if scenario.action_mode == "gain":
        return search_agent_gains(scenario, **kwargs)
    return search_feedback(scenario, **kwargs)


def check_search(scenario: Scenario, *, budget_seconds: Any, seed: Any) -> None:
    """Refuse what :func:`search` would refuse with these options, before any run.

    ``compare --also cmaes`` calls it before PPO trains, so a bad seed or budget
    or a scenario the search does not fit costs nothing.
    """
    if scenario.action_mode not in ("gain", "scalar"):
        raise ValueError(
            "CMA-ES searches per-agent gains (action_mode='gain') or a central scalar "
            f"feedback law (action_mode='scalar'), found action_mode={scenario.action_mode!r}"
        )
    _check_options(
        budget_seconds=budget_seconds,
        episodes_per_generation=64,
        sigma0=0.5,
        seed=seed,
        max_generations=None,
    )
