"""``consensus-env benchmark``: normalised scores on held-out random networks.

For each held-out draw of the family (:mod:`training.benchmark.family`) and
each row (baseline, adaptive baseline or learner) the benchmark reports the
normalised score

    score = (R_row - R_k*) / (R_opt - R_k*),

0 for the paper's k* (at the draw's ``sigma_bar``, played by every agent)
and 1 for the exact-optimal constant per-agent gains, with ``R_k*`` and
``R_opt`` the exact expected returns of the moment engine
(:func:`agents.baselines.policy_expected_return`).  ``R_row`` is

* for an open-loop row (constant gains): its exact expected return, so k*
  scores 0 and the exact optimum 1 by construction;
* for a closed-loop row: ``R_k* + mean(R_row,j - R_k*,j)``, the paired
  difference against k* on the same common-random-number episodes ``j``
  (a control-variate estimate of its expected return), with the 95 % CI of
  the paired mean divided by the gap.

Every row is also played on the same episodes (seeds ``EVAL_SEED + j``),
which gives each row's Monte Carlo score (open-loop rows: a check of the
exact one), divergence rate and tail score ``(CVaR95_row - CVaR95_k*) /
gap`` (CVaR95: mean of the worst 5 % of episode returns).  Across draws:
mean, median, range and CVaR95 of the scores (the mean of the worst 5 % of
draws, at least the worst one).

Rows
----
``k* (paper)``, ``exact-optimal per-agent`` (the anchors);
``best common gain`` (exact-optimal common gain); ``CMA-ES per-agent``
(:func:`training.learners.cmaes.search_agent_gains`, a small fixed number of
generations on each held-out draw: a learner that trains on the draw);
``adaptive k* (local σ̂_i)`` and, optionally, ``adaptive exact-optimal
(σ̂)`` (:mod:`agents.adaptive`); ``learned local law (transfer)``
(:mod:`training.benchmark.transfer`, trained on the training split only and
played zero-shot on the held-out draws); optionally ``PPO (central, per
draw)``, the default learner of ``compare`` trained on each held-out draw
(``ppo_budget``).  A larger suite runs its held-out
draws on Ray Tune, one trial per draw (``ray=True``).

Threads: the exact optimum of an ``N = 16`` draw is a few thousand dense
``256 x 256`` products; on a shared machine run with ``OMP_NUM_THREADS=1``
(BLAS threads fighting over two cores made it ten times slower).
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.adaptive import AdaptiveExact, AdaptiveKStar, ExactAgentReturn
from agents.base import AgentGains, Policy
from agents.baselines import exact_optimal_constant, k_star_policy, policy_expected_return
from consensus_env.scenario.spec import Scenario
from training.benchmark.family import Draw, describe, draw_scenario, draw_split
from training.benchmark.transfer import LocalEstimateLaw, train_transfer_law
from training.evaluate import mean_ci, rollout
from training.rundir import claim_run_folder, strict_json_dumps
from training.stats import cvar

__all__ = [
    "EVAL_SEED",
    "BenchmarkConfig",
    "BenchmarkResult",
    "exact_anchors",
    "normalised_score",
    "run_benchmark",
]

#: Evaluation episodes are seeded from here on (training and search use small seeds).
EVAL_SEED = 1_000_000
KSTAR, OPT, COMMON, CMAES = (
    "k* (paper)",
    "exact-optimal per-agent",
    "best common gain",
    "CMA-ES per-agent",
)
ADAPT_KSTAR, ADAPT_EXACT, TRANSFER, PPO = (
    "adaptive k* (local σ̂_i)",
    "adaptive exact-optimal (σ̂)",
    "learned local law (transfer)",
    "PPO (central, per draw)",
)
#: Row kinds: the targets apply to "learned" and "adaptive" rows.
ROW_KIND = {
    KSTAR: "anchor",
    OPT: "anchor",
    COMMON: "baseline",
    CMAES: "learned",
    ADAPT_KSTAR: "adaptive",
    ADAPT_EXACT: "adaptive",
    TRANSFER: "learned",
    PPO: "learned",
}


@dataclass(frozen=True)
class BenchmarkConfig:
    """Settings of one benchmark run (the small default suite).

    Parameters
    ----------
    seed : int
        Family seed (draws) and learner seed.
    train_draws, heldout_draws : int
        Sizes of the splits (``heldout_draws >= 1``).
    episodes : int
        Common-random-number evaluation episodes per draw (``>= 2``).
    cmaes_generations, cmaes_episodes : int
        CMA-ES per held-out draw: generations, episodes per generation (0
        generations: no CMA-ES row).
    transfer_budget : float
        Cap in seconds on the CMA-ES of the transfer law on the training split
        (0: no transfer row; needs ``train_draws >= 1``).
    transfer_generations : int, optional
        Generations of the transfer law (default 20: a fixed count, so the
        result does not depend on the machine's load; ``None``: the budget
        alone decides).
    transfer_episodes : int
        Episodes per training draw and generation of the transfer law.
    adaptive_exact : bool
        Add the adaptive exact-optimal row (an L-BFGS-B solve per episode at
        two refreshes: slow for large ``N``).
    ppo_budget : float
        Seconds of PPO training on each held-out draw for the row of the
        default learner of ``compare`` (central PPO of all ``N`` gains with
        the settings of :mod:`training.scaled_hyperparams`; its best
        checkpoint of a 512-episode evaluation every 200,000 steps); 0: no row.
    """

    seed: int = 0
    train_draws: int = 5
    heldout_draws: int = 6
    episodes: int = 500
    cmaes_generations: int = 12
    cmaes_episodes: int = 32
    transfer_budget: float = 600.0
    transfer_generations: int | None = 20
    transfer_episodes: int = 32
    adaptive_exact: bool = False
    ppo_budget: float = 0.0

    def validate(self) -> None:
        """Refuse bad settings (ValueError naming the field)."""

        def integer(name: str, low: int, none_ok: bool = False) -> None:
            v = getattr(self, name)
            if none_ok and v is None:
                return
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, found {v!r}")

        integer("seed", 0)
        integer("train_draws", 0)
        integer("heldout_draws", 1)
        integer("episodes", 2)
        integer("cmaes_generations", 0)
        integer("cmaes_episodes", 2)
        integer("transfer_generations", 1, none_ok=True)
        integer("transfer_episodes", 2)
        for name in ("transfer_budget", "ppo_budget"):
            b = getattr(self, name)
            if isinstance(b, bool) or not isinstance(b, int | float) or not (0 <= b < 1e9):
                raise ValueError(f"{name} must be a number of seconds >= 0, found {b!r}")
        b = self.transfer_budget
        if b > 0 and self.train_draws == 0:
            raise ValueError("transfer_budget > 0 needs train_draws >= 1 (it trains on them)")
        if not isinstance(self.adaptive_exact, bool):
            raise ValueError(f"adaptive_exact must be a bool, found {self.adaptive_exact!r}")


@dataclass
class BenchmarkResult:
    """What :func:`run_benchmark` produced."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    out_dir: Path


def _channel_sigma2(sc: Scenario) -> np.ndarray:
    net = sc.build_network()
    return np.asarray(sc.build_noise(net).bind(net, sc.state_dim).sigma, dtype=np.float64) ** 2


def exact_anchors(sc: Scenario) -> tuple[Policy, AgentGains, float, float]:
    """k*, the exact-optimal per-agent gains and their exact expected returns.

    The optimum: L-BFGS-B over ``log k`` of the exact return
    (:class:`agents.adaptive.ExactAgentReturn` at the true ``sigma_e^2``)
    from the exact-optimal common gain, up to 200 iterations; its value is
    then recomputed by :func:`agents.baselines.policy_expected_return` (the
    moment engine), as is k*'s.

    Returns
    -------
    (kstar, optimum, R_kstar, R_opt)
    """
    kstar = k_star_policy(sc, multi_agent=True)
    ex = ExactAgentReturn(sc)
    s2 = _channel_sigma2(sc)
    k0, _ = ex.optimal_common_gain(s2)
    gains, _ = ex.optimal_gains(s2, np.full(sc.num_agents, k0), maxiter=200)
    opt = AgentGains(sc, gains, name=OPT)
    r_k = policy_expected_return(sc, kstar)
    r_o = policy_expected_return(sc, opt)
    return kstar, opt, float(r_k), float(r_o)


def normalised_score(value: float, r_kstar: float, r_opt: float) -> float:
    """``(value - R_k*) / (R_opt - R_k*)`` (``nan`` if the gap is not > 0)."""
    gap = r_opt - r_kstar
    if not (np.isfinite(gap) and gap > 0):
        return float("nan")
    if value == -np.inf:
        return -np.inf
    return float((value - r_kstar) / gap)


def _draw_rows(
    draw: Draw,
    cfg: BenchmarkConfig,
    theta: np.ndarray | None,
    out: Path,
) -> tuple[list[dict[str, Any]], dict[str, float]]:
    """Score every row on one held-out draw."""
    sc = draw.scenario
    t0 = time.perf_counter()
    kstar, opt, r_k, r_o = exact_anchors(sc)
    policies: list[Policy] = [kstar, opt]
    common = exact_optimal_constant(sc, multi_agent=True)
    common.name = COMMON
    policies.append(common)
    t_anchor = time.perf_counter() - t0
    t1 = time.perf_counter()
    if cfg.cmaes_generations:
        from training.learners.cmaes import search_agent_gains

        found = search_agent_gains(
            sc,
            budget_seconds=float("inf"),
            max_generations=cfg.cmaes_generations,
            episodes_per_generation=cfg.cmaes_episodes,
            seed=cfg.seed,
            out_dir=out / "cmaes" / sc.name,
            name=CMAES,
        )
        policies.append(found.policy)
    t_search = time.perf_counter() - t1
    policies.append(AdaptiveKStar(sc, multi_agent=True, scope="local", name=ADAPT_KSTAR))
    if cfg.adaptive_exact:
        policies.append(AdaptiveExact(sc, multi_agent=True, name=ADAPT_EXACT))
    if theta is not None:
        policies.append(LocalEstimateLaw(sc, theta, name=TRANSFER))
    t3 = time.perf_counter()
    if cfg.ppo_budget > 0:
        policies.append(_train_ppo(sc, cfg, out / "ppo" / sc.name))
    t_ppo = time.perf_counter() - t3
    t2 = time.perf_counter()
    runs = {
        p.name: rollout(
            p,
            sc,
            episodes=cfg.episodes,
            seed=EVAL_SEED,
            num_envs=250,
            # a central model of all N gains plays the central twin (same episodes)
            multi_agent=getattr(p, "multi_agent", True),
        )
        for p in policies
    }
    t_eval = time.perf_counter() - t2
    gap = r_o - r_k
    ref = runs[KSTAR].returns
    ref_cvar = cvar(ref, 0.95)
    rows = []
    for p in policies:
        ret = runs[p.name].returns
        diff, ci = mean_ci(ret - ref)
        exact = policy_expected_return(sc, p) if p.open_loop else None
        mc_value = r_k + diff
        value = exact if exact is not None else mc_value
        rows.append(
            {
                "draw": sc.name,
                "kind": draw.kind,
                "num_agents": sc.num_agents,
                "policy": p.name,
                "row_kind": ROW_KIND.get(p.name, "learned"),
                "open_loop": bool(p.open_loop),
                "score": normalised_score(value, r_k, r_o),
                "score_ci95": 0.0 if exact is not None else float(ci / gap),
                "score_mc": normalised_score(mc_value, r_k, r_o),
                "score_mc_ci95": float(ci / gap),
                "tail_score": float((cvar(ret, 0.95) - ref_cvar) / gap),
                "exact_return": exact,
                "mean_return": float(np.mean(ret)),
                "return_cvar95": cvar(ret, 0.95),
                "diverged_fraction": float(runs[p.name].diverged.mean()),
                "exact_kstar": r_k,
                "exact_opt": r_o,
            }
        )
    timing = {"anchors": t_anchor, "cmaes": t_search, "ppo": t_ppo, "evaluation": t_eval}
    return rows, timing


def _train_ppo(sc: Scenario, cfg: BenchmarkConfig, folder: Path) -> Policy:
    """The default learner of ``compare`` on per-agent gains, trained on ``sc``."""
    from training.compare.run import load_rl_policy
    from training.env_factory import GAIN_TUNING_ID
    from training.learners.sb3 import TrainConfig, train
    from training.scaled_hyperparams import write_scaled_hyperparams

    hp = write_scaled_hyperparams(sc, folder / "ppo_scaled.yml")
    res = train(
        TrainConfig(
            algo="ppo",
            env_id=GAIN_TUNING_ID,
            scenario=sc.to_dict(),
            out_dir=folder / "train",
            total_timesteps=10**9,
            budget_seconds=cfg.ppo_budget,
            seed=cfg.seed,
            hyperparams=hp,
            eval_every=200_000,
            eval_episodes=512,
            checkpoint_every=10**12,
            progress_bar=False,
        )
    )
    return load_rl_policy(
        res.best_model_path or res.model_path, res.vecnormalize_path, sc, name=PPO
    )


def _aggregate(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == name]
        s = np.array([r["score"] for r in mine], dtype=np.float64)
        t = np.array([r["tail_score"] for r in mine], dtype=np.float64)
        ci = np.array([r["score_ci95"] for r in mine], dtype=np.float64)
        mc = np.array([r["score_mc"] for r in mine], dtype=np.float64)
        out[name] = {
            "row_kind": mine[0]["row_kind"],
            "draws": len(mine),
            "mean": float(np.mean(s)),
            "median": float(np.median(s)),
            "min": float(np.min(s)),
            "max": float(np.max(s)),
            "cvar95": cvar(s, 0.95),
            "median_mc": float(np.median(mc)),
            "min_mc": float(np.min(mc)),
            "draws_below_kstar": int(np.sum(s < 0)),
            "draws_below_kstar_significant": int(np.sum(s + ci < 0)),
            "worst_tail_score": float(np.min(t)),
            "draws_tail_below_kstar": int(np.sum(t < 0)),
            "max_diverged_fraction": float(max(r["diverged_fraction"] for r in mine)),
        }
    return out


def _targets(agg: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The generalisation targets, met or missed, with the rows that miss them."""
    judged = [n for n, a in agg.items() if a["row_kind"] in ("learned", "adaptive")]
    learned = [n for n, a in agg.items() if a["row_kind"] == "learned"]
    below = [n for n in judged if agg[n]["draws_below_kstar"]]
    best = max(learned, key=lambda n: agg[n]["median"]) if learned else None
    tails = [n for n in learned if agg[n]["draws_tail_below_kstar"]]
    return {
        "every_learned_and_adaptive_row_at_least_kstar_on_every_draw": {
            "met": not below,
            "rows_missing": below,
        },
        "best_learned_median_at_least_0.9": {
            "met": bool(best is not None and agg[best]["median"] >= 0.9),
            "best_row": best,
            "median": None if best is None else agg[best]["median"],
        },
        "no_learned_episode_cvar95_below_kstar_on_any_draw": {
            "met": not tails,
            "rows_missing": tails,
        },
    }


def _table(agg: dict[str, dict[str, Any]], cfg: BenchmarkConfig, wall: float) -> str:
    head = (
        f"Benchmark: {cfg.heldout_draws} held-out draws (family seed {cfg.seed}), "
        f"{cfg.episodes} common-random-number episodes each; wall time {wall:.0f} s.\n"
        "Normalised score: 0 = k*, 1 = exact per-agent optimum. Tail: (CVaR95 - "
        "CVaR95 of k*) / gap, worst draw. MC: the score from the evaluation episodes alone "
        "(open-loop rows are scored exactly; their MC score shows what the episodes saw).\n\n"
        "| row | kind | mean | median | range | CVaR95 (draws) | draws < k* | MC median | "
        "MC worst | worst tail |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = [
        f"| {n} | {a['row_kind']} | {a['mean']:.3g} | {a['median']:.3f} | "
        f"[{a['min']:.3g}, {a['max']:.3f}] | {a['cvar95']:.3g} | {a['draws_below_kstar']} | "
        f"{a['median_mc']:.3f} | {a['min_mc']:.3g} | {a['worst_tail_score']:.3g} |"
        for n, a in agg.items()
    ]
    return head + "\n".join(lines) + "\n"


def _plot(rows: list[dict[str, Any]], png: Path) -> Path:
    """Score per draw per row, with 95 % CIs (symmetric-log axis: losses can be huge)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    draws = list(dict.fromkeys(r["draw"] for r in rows))
    names = list(dict.fromkeys(r["policy"] for r in rows))
    fig = Figure(figsize=(max(6.4, 0.9 * len(draws) + 3), 4.2), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(len(names), 1)
    markers = "os^vDx+*<>ph"
    for k, name in enumerate(names):
        mine = {r["draw"]: r for r in rows if r["policy"] == name}
        x = np.array([i for i, d in enumerate(draws) if d in mine], dtype=float)
        y = np.array([mine[d]["score"] for d in draws if d in mine])
        e = np.array([mine[d]["score_ci95"] for d in draws if d in mine])
        ax.errorbar(
            x - 0.4 + (k + 0.5) * width,
            np.maximum(y, -1e6),
            yerr=e,
            fmt=markers[k % len(markers)],
            ms=5,
            capsize=2,
            label=name,
        )
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.axhline(1.0, color="black", lw=0.8, ls="--")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xticks(range(len(draws)))
    ax.set_xticklabels(draws, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("normalised score (0 = k*, 1 = exact optimum)")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(png)
    return png


def run_benchmark(
    cfg: BenchmarkConfig | None = None,
    *,
    out_dir: Path = Path("results/benchmark"),
    overwrite: bool = False,
    ray: bool = False,
    address: str | None = None,
) -> BenchmarkResult:
    """Run the benchmark (module docstring) and write its results folder.

    ``out_dir`` receives ``summary.json`` (config, draws, per-row aggregates,
    targets, timings), ``scores.csv`` (one line per draw and row),
    ``table.md``, ``scores.png``, ``draws/<name>.json`` (each draw's scenario,
    loadable with ``--scenario``), ``transfer/learning_curve.csv`` and
    ``cmaes/<draw>/learning_curve.csv``.  The folder is claimed with
    :func:`training.rundir.claim_run_folder` (kind ``"benchmark"``).

    With ``ray`` the held-out draws run as Ray Tune trials, one per draw
    (:mod:`training.benchmark.ray_suite`; ``address`` joins a cluster); the
    scores are the serial run's (same seeds), the timings the trials' sums.
    """
    cfg = cfg or BenchmarkConfig()
    cfg.validate()
    out = Path(out_dir)
    with claim_run_folder(out, kind="benchmark", identity=asdict(cfg), overwrite=overwrite):
        return _run_in(cfg, out, ray, address)


def _run_in(
    cfg: BenchmarkConfig, out: Path, ray: bool = False, address: str | None = None
) -> BenchmarkResult:
    t_start = time.perf_counter()
    train = draw_split(cfg.train_draws, split="train", seed=cfg.seed)
    heldout = draw_split(cfg.heldout_draws, split="heldout", seed=cfg.seed)
    (out / "draws").mkdir(parents=True, exist_ok=True)
    for d in (*train, *heldout):
        (out / "draws" / f"{d.name}.json").write_text(json.dumps(d.scenario.to_dict(), indent=1))
    theta = None
    transfer_info: dict[str, Any] | None = None
    t_train = 0.0
    if cfg.transfer_budget > 0:
        t0 = time.perf_counter()
        anchors = []
        for d in train:
            kstar, _, r_k, r_o = exact_anchors(d.scenario)
            anchors.append((d.scenario, kstar, r_o - r_k))
        res = train_transfer_law(
            anchors,
            budget_seconds=cfg.transfer_budget,
            max_generations=cfg.transfer_generations,
            episodes_per_generation=cfg.transfer_episodes,
            seed=cfg.seed,
            out_dir=out / "transfer",
        )
        theta = res.theta
        t_train = time.perf_counter() - t0
        transfer_info = {
            "theta": theta.tolist(),
            "generations": res.generations,
            "episodes": res.episodes,
            "wall_seconds": res.wall_seconds,
        }
    rows: list[dict[str, Any]] = []
    timings: dict[str, float] = {"transfer_training": t_train}
    if ray:
        from training.benchmark.ray_suite import score_draws_on_ray

        per_draw = score_draws_on_ray(
            [d.index for d in heldout], asdict(cfg), theta, out, trial=ray_trial, address=address
        )
    else:
        per_draw = [_draw_rows(d, cfg, theta, out) for d in heldout]
    for r, t in per_draw:
        rows.extend(r)
        for k, v in t.items():
            timings[k] = timings.get(k, 0.0) + v
    agg = _aggregate(rows)
    wall = time.perf_counter() - t_start
    timings["total"] = wall
    with open(out / "scores.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "table.md").write_text(_table(agg, cfg, wall))
    _plot(rows, out / "scores.png")
    summary = {
        "config": asdict(cfg),
        "eval_seed": EVAL_SEED,
        "train_draws": describe(train),
        "heldout_draws": describe(heldout),
        "transfer": transfer_info,
        "rows": agg,
        "targets": _targets(agg),
        "timings_seconds": timings,
        "files": ["summary.json", "scores.csv", "table.md", "scores.png", "draws/"],
    }
    (out / "summary.json").write_text(strict_json_dumps(summary, indent=2))
    return BenchmarkResult(rows=rows, summary=summary, out_dir=out)


def ray_trial(config: dict[str, Any]) -> None:
    """One held-out draw as a Ray Tune trial (:mod:`training.benchmark.ray_suite`)."""
    import tempfile

    from ray import tune

    cfg = BenchmarkConfig(**config["cfg"])
    draw = draw_scenario(int(config["index"]), split="heldout", seed=cfg.seed)
    theta = None if config["theta"] is None else np.asarray(config["theta"], dtype=np.float64)
    with tempfile.TemporaryDirectory() as tmp:
        rows, timing = _draw_rows(draw, cfg, theta, Path(tmp))
    tune.report({"index": int(config["index"]), "rows": json.dumps(rows), **timing})
