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
from consensus_env.scenario.spec import Scenario
from training.evaluate import rollout
from training.outputs import record_output

__all__ = [
    "TAIL_BLENDS",
    "SearchResult",
    "append_curve_row",
    "check_search",
    "crn_returns",
    "first_safe",
    "new_curve_file",
    "search",
    "search_agent_gains",
    "search_feedback",
]


@dataclass(frozen=True)
class SearchResult:
    """What :func:`search_agent_gains` found."""

    policy: Policy
    generations: int
    episodes: int
    agent_steps: int
    wall_seconds: float
    curve_path: Path | None


@dataclass(frozen=True)
class _Loop:
    """The options of the CMA-ES loop both searches share (checked by :func:`_check_options`)."""

    budget_seconds: float
    episodes_per_generation: int
    seed: int
    max_generations: int | None
    out_dir: Path | None
    name: str
    progress: bool


def crn_returns(
    policy: Policy, scenario: Scenario, episodes: int, seed: int, *, multi_agent: bool = True
) -> np.ndarray:
    """Returns of ``policy`` on the common-random-number episodes ``seed, ..., seed +
    episodes - 1`` (one vector env of ``episodes`` copies: every policy played with the
    same ``seed`` sees the same Brownian increments)."""
    return rollout(
        policy, scenario, episodes=episodes, seed=seed, num_envs=episodes, multi_agent=multi_agent
    ).returns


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
    start: str = "range",
    select_episodes: int = 0,
    certify: bool = False,
    select_tail: bool = False,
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
        Where to write ``learning_curve.csv`` (:mod:`training.learners.selection`'s
        columns: the CMA-ES mean's returns on each generation's episodes).
    name, progress : str, bool
        The result's policy name; draw a ``search (budget)`` bar on stderr.
    start : {"range", "kstar"}
        Centre: the middle of the gain range in ``log k``, or ``log k*`` at the
        nominal ``sigma_bar`` (the k* baseline's gain; no channel's ``sigma``).
    select_episodes : int
        ``> 0``: the mean and k* (every agent at the paper's gain) play this many
        *fresh* common-random-number episodes (seeds no generation used); k* is the
        result unless the mean's paired mean return is higher (a choice not made on
        the episodes the search ranked on).
    select_tail : bool
        With ``select_episodes``, the selection also guards the tail: a candidate
        is kept only if its paired mean return beats k*'s *and* its episode
        CVaR95 (mean of the worst 5 % of the fresh episodes' returns) is at
        least k*'s.  The candidates, in order: the CMA-ES mean ``z``, then the
        log-gain blends ``w z + (1 - w) log k*`` for ``w`` in
        :data:`TAIL_BLENDS` (under the layer too); the first kept one is the
        result, else k* (:func:`first_safe`).
    certify : bool
        Search under the safety layer: every candidate, and the result, is projected
        onto the scenario's :class:`~agents.certificate.ClosedLoopCertificate`
        (built from the model, as the safety layer of ``compare`` builds it), so
        every gain vector played lies in the certified set.

    Raises
    ------
    ValueError
        A scenario without per-agent gains; a budget that is not a number > 0
        (or ``inf`` without ``max_generations``); ``episodes_per_generation``
        (>= 2), ``population`` (>= 4), ``max_generations`` (>= 1), ``select_episodes``
        or ``seed`` (>= 0) not such an integer; ``sigma0`` not finite and > 0; a bad
        ``start``; or ``cmaes`` missing (the message names the extra).
    agents.certificate.NoCertifiedGain
        With ``certify``, a scenario whose action range holds no certified gain.
    """
    loop = _Loop(
        budget_seconds, episodes_per_generation, seed, max_generations, out_dir, name, progress
    )
    cma = _prepare(
        scenario, "gain", "per-agent gain search", loop, sigma0, population, select_episodes
    )
    if not isinstance(certify, bool | np.bool_):
        raise TypeError(f"certify must be a bool, found {certify!r}")
    opt = _start(cma, scenario, start, float(sigma0), int(seed), population)
    cert = _certificate(scenario) if certify else None

    def make(z: np.ndarray, label: str) -> AgentGains:
        k = np.exp(z) if cert is None else cert.project(np.exp(z)[None])[0]
        return AgentGains(scenario, k, name=label)

    if not isinstance(select_tail, bool | np.bool_):
        raise TypeError(f"select_tail must be a bool, found {select_tail!r}")
    if select_tail and not select_episodes:
        raise ValueError("select_tail guards the selection: it needs select_episodes > 0")
    found = _run_cma(opt, make, scenario, loop, multi_agent=True)
    if not select_episodes:
        return found
    return _select(scenario, found, make, loop, select_episodes, bool(select_tail))


def _certificate(scenario: Scenario) -> Any:
    from agents.certificate import ClosedLoopCertificate

    return ClosedLoopCertificate.for_scenario(scenario, per_agent=True)


def _start(
    cma: Any, scenario: Scenario, start: str, sigma0: float, seed: int, population: int | None
) -> Any:
    """The CMA-ES optimiser over ``log k`` in the gain range, centred at ``start`` of
    :func:`search_agent_gains`."""
    lo, hi = scenario.gain_range
    box = np.array([np.log(max(lo, 1e-6)), np.log(hi)])
    if start == "range":
        centre = np.full(scenario.num_agents, box.mean())
    elif start == "kstar":
        from agents.baselines import k_star_policy

        k = k_star_policy(scenario).gain
        centre = np.full(scenario.num_agents, np.clip(np.log(k), box[0], box[1]))
    else:
        raise ValueError(f"start must be 'range' or 'kstar', found {start!r}")
    bounds = np.tile(box, (scenario.num_agents, 1))
    return cma(mean=centre, sigma=sigma0, bounds=bounds, seed=seed, population_size=population)


#: Log-gain weights of the CMA-ES mean in the fallbacks of ``select_tail``.
TAIL_BLENDS = (0.75, 0.5, 0.25)


def first_safe(candidates: list[np.ndarray], ref: np.ndarray, tail: bool) -> int | None:
    """Index of the first candidate's returns (paired with ``ref``, k*'s, on the same
    episodes) whose mean difference is ``> 0`` and, with ``tail``, whose CVaR95 is
    ``>= cvar95(ref)``; ``None`` if none is."""
    from training.stats import cvar

    ref_tail = cvar(ref, 0.95)
    for i, ret in enumerate(candidates):
        if float(np.mean(ret - ref)) > 0 and (not tail or cvar(ret, 0.95) >= ref_tail):
            return i
    return None


def _select(
    scenario: Scenario,
    found: SearchResult,
    make: Callable[[np.ndarray, str], AgentGains],
    loop: _Loop,
    episodes: int,
    tail: bool = False,
) -> SearchResult:
    """``select_episodes`` (and ``select_tail``) of :func:`search_agent_gains`: the
    CMA-ES mean ``found`` (with ``tail`` also its blends toward k*) against k*
    (``make`` at ``log k*``: under the layer too) on fresh episodes."""
    from agents.baselines import k_star_policy

    z_k = np.full(scenario.num_agents, np.log(k_star_policy(scenario).gain))
    start = make(z_k, loop.name)
    # Fresh episodes: past every generation's seeds (seed * 10^6 + g E, g < 10^6 / E).
    fresh = int(loop.seed) * 1_000_000 + 500_000
    ref = crn_returns(start, scenario, episodes, fresh)
    cands = [found.policy]
    if tail:
        z = np.log(np.asarray(found.policy.values))
        cands += [make(w * z + (1.0 - w) * z_k, loop.name) for w in TAIL_BLENDS]
    pick, played = start, 0
    for c in cands:  # play only as many as needed: the first kept one wins
        played += 1
        if first_safe([crn_returns(c, scenario, episodes, fresh)], ref, tail) == 0:
            pick = c
            break
    n_ep = (1 + played) * episodes
    return SearchResult(
        policy=pick,
        generations=found.generations,
        episodes=found.episodes + n_ep,
        agent_steps=found.agent_steps + n_ep * scenario.max_steps * scenario.num_agents,
        wall_seconds=found.wall_seconds,
        curve_path=found.curve_path,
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
    loop = _Loop(
        budget_seconds, episodes_per_generation, seed, max_generations, out_dir, name, progress
    )
    cma = _prepare(scenario, "scalar", "feedback search (a central scalar gain)", loop, sigma0)
    n = scenario.num_agents
    start = np.array([np.log(n / (2.0 * (n - 1))), 1.0, 0.0])
    bounds = np.array([[-10.0, 10.0], [0.0, 3.0], [-5.0, 5.0]])
    opt = cma(mean=start, sigma=float(sigma0), bounds=bounds, seed=int(seed))
    return _run_cma(
        opt,
        lambda th, label: EstimateFeedback(scenario, th, name=label),
        scenario,
        loop,
        multi_agent=False,
    )


def _prepare(
    scenario: Scenario,
    action_mode: str,
    what: str,
    loop: _Loop,
    sigma0: Any,
    population: Any = None,
    select_episodes: Any = 0,
) -> Any:
    """The ``cmaes.CMA`` class, after the checks both searches share: the
    scenario's action mode and :func:`_check_options`."""
    try:
        from cmaes import CMA
    except ImportError:
        raise ValueError(
            'the CMA-ES learner needs the cmaes package: pip install -e ".[search]"'
        ) from None
    if scenario.action_mode != action_mode:
        raise ValueError(
            f"{what} needs action_mode={action_mode!r}, found {scenario.action_mode!r}"
        )
    _check_options(
        **_as_options(loop), sigma0=sigma0, population=population, select_episodes=select_episodes
    )
    return CMA


def _as_options(loop: _Loop) -> dict[str, Any]:
    """The fields of ``loop`` that :func:`_check_options` checks."""
    keys = ("budget_seconds", "episodes_per_generation", "seed", "max_generations")
    return {k: getattr(loop, k) for k in keys}


def _check_options(
    *,
    budget_seconds: Any,
    episodes_per_generation: Any,
    sigma0: Any,
    seed: Any,
    max_generations: Any,
    population: Any = None,
    select_episodes: Any = 0,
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
    integer("select_episodes", select_episodes, 0)


def _run_cma(
    opt: Any,
    make_policy: Callable[[np.ndarray, str], Policy],
    scenario: Scenario,
    loop: _Loop,
    *,
    multi_agent: bool,
) -> SearchResult:
    """The CMA-ES loop both searches share (module docstring: common episodes per
    generation, fresh seeds per generation, the CMA-ES mean as the result).

    ``make_policy(x, label)`` turns a search point into a policy; each generation
    plays every candidate and the current mean on the same episodes and appends
    the mean's returns to the learning curve.  ``loop.progress`` draws a
    ``search (budget)`` bar in seconds on stderr.
    """
    from training.progress import progress_bar
    from training.stats import cvar

    budget, n_ep = float(loop.budget_seconds), loop.episodes_per_generation
    bar = progress_bar(
        budget if np.isfinite(budget) else None,
        desc="search (budget)",
        unit="s",
        disable=not loop.progress,
        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}{postfix}]",
    )
    curve = new_curve_file(loop.out_dir)
    steps_per_episode = scenario.max_steps * (scenario.num_agents if multi_agent else 1)
    t0 = time.perf_counter()
    gen = episodes = 0
    while True:
        ep_seed = int(loop.seed) * 1_000_000 + gen * n_ep
        sols = []
        for _ in range(opt.population_size):
            x = opt.ask()
            ret = crn_returns(
                make_policy(x, "candidate"), scenario, n_ep, ep_seed, multi_agent=multi_agent
            )
            # CMA-ES minimises; a non-finite mean (overflow) ranks last.
            value = -float(np.mean(ret))
            sols.append((x, value if np.isfinite(value) else 1e300))
        # The CMA-ES mean on the same episodes: the learning curve of the result.
        mean_ret = crn_returns(
            make_policy(opt.mean, "mean"), scenario, n_ep, ep_seed, multi_agent=multi_agent
        )
        opt.tell(sols)
        gen += 1
        episodes += n_ep * (opt.population_size + 1)
        wall = time.perf_counter() - t0
        row = (float(np.mean(mean_ret)), float(np.median(mean_ret)), cvar(mean_ret, 0.95))
        append_curve_row(curve, (episodes * steps_per_episode, wall, *row))
        bar.update(min(wall, budget) - bar.n)
        bar.set_postfix_str(f"{gen} generations", refresh=False)
        if wall > budget or (loop.max_generations is not None and gen >= loop.max_generations):
            break
    bar.close()
    return SearchResult(
        policy=make_policy(opt.mean, loop.name),
        generations=gen,
        episodes=episodes,
        agent_steps=episodes * steps_per_episode,
        wall_seconds=time.perf_counter() - t0,
        curve_path=curve,
    )


def new_curve_file(
    out_dir: Path | None,
    header: tuple[str, ...] = ("timesteps", "wall_seconds", "mean", "median", "cvar95"),
) -> Path | None:
    """``out_dir/learning_curve.csv`` with its ``header`` row (``None``: no file)."""
    if out_dir is None:
        return None
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    curve = Path(out_dir) / "learning_curve.csv"
    record_output(curve)  # listed in the run folder's run.json before it is written
    with open(curve, "w", newline="") as fh:
        csv.writer(fh).writerow(header)
    return curve


def append_curve_row(curve: Path | None, row: tuple) -> None:
    """Append ``row`` to the learning curve ``curve`` (``None``: nothing)."""
    if curve is not None:
        with open(curve, "a", newline="") as fh:
            csv.writer(fh).writerow(row)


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
