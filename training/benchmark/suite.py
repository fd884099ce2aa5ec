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
``best common gain`` (exact-optimal common gain); ``safety layer alone (top
of range)``, the control of what the layer contributes by itself: the top of
the gain range for every agent, projected once onto the draw's certified set
(:func:`layer_alone`; a constant, scored exactly; it reads no observation, but
the layer knows every channel's ``sigma``); ``CMA-ES per-agent``
(:func:`training.learners.cmaes.search_agent_gains`, a small fixed number of
generations on each held-out draw: a learner that trains on the draw);
``adaptive k* (local σ̂_i)`` and, optionally, ``adaptive exact-optimal
(σ̂)`` (:mod:`agents.adaptive`); ``learned local law (transfer)``
(:mod:`training.benchmark.transfer`, trained on the training split only and
played zero-shot on the held-out draws; with ``transfer_layer=False`` it is
trained and played without the layer, ``learned local law (transfer, no
layer)``, and played again under it); optionally ``PPO (central, per
draw)``, the default learner of ``compare`` trained on each held-out draw
(``ppo_budget``).  A larger suite runs its held-out
draws on Ray Tune, one trial per draw (``ray=True``).

Threads: the exact optimum of an ``N = 16`` draw is a few thousand dense
``256 x 256`` products; on a shared machine run with ``OMP_NUM_THREADS=1``
(BLAS threads fighting over two cores made it ten times slower).
"""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from agents.adaptive import AdaptiveExact, ExactAgentReturn
from agents.adaptive_certified import CertifiedAdaptiveKStar
from agents.base import AgentGains, Policy
from agents.baselines import exact_optimal_constant, k_star_policy, policy_expected_return
from agents.certificate import ClosedLoopCertificate
from agents.safety import SafetyLayer
from consensus_env.scenario.spec import Scenario
from training.benchmark.family import Draw, describe, draw_scenario, draw_split
from training.benchmark.report import (
    aggregate,
    per_draw_table,
    plot_scores,
    score_table,
    targets,
)
from training.benchmark.transfer import LocalEstimateLaw, certificate_for, train_transfer_law
from training.evaluate import mean_ci, rollout
from training.outputs import atomic_save, atomic_write_text
from training.rundir import claim_run_folder, strict_json_dumps
from training.stats import cvar

__all__ = [
    "EVAL_SEED",
    "BenchmarkConfig",
    "BenchmarkResult",
    "exact_anchors",
    "layer_alone",
    "normalised_score",
    "run_benchmark",
]

#: Evaluation episodes are seeded from here on (training and search use the seeds
#: ``learner_seed * 10^6 + ...``, so no learner seed below 900 reaches them).
EVAL_SEED = 900_000_000
KSTAR, OPT, COMMON, CMAES = (
    "k* (paper)",
    "exact-optimal per-agent",
    "best common gain",
    "CMA-ES per-agent",
)
ADAPT_KSTAR, ADAPT_EXACT, TRANSFER, PPO = (
    "certified adaptive k* (local σ̂_i)",
    "adaptive exact-optimal (σ̂) + safety layer",
    "learned local law (transfer)",
    "PPO (central, per draw)",
)
LAYER = "safety layer alone (top of range)"
TRANSFER_FREE = "learned local law (transfer, no layer)"

#: Row kinds: the targets apply to "learned" and "adaptive" rows.
ROW_KIND = {
    KSTAR: "anchor",
    OPT: "anchor",
    COMMON: "baseline",
    LAYER: "baseline",
    CMAES: "learned",
    ADAPT_KSTAR: "adaptive",
    ADAPT_EXACT: "adaptive",
    TRANSFER: "learned",
    TRANSFER_FREE: "learned",
    PPO: "learned",
}


@dataclass(frozen=True)
class BenchmarkConfig:
    """Settings of one benchmark run (the small default suite).

    Parameters
    ----------
    seed : int
        Family seed (the draws), and the learners' seed unless ``learner_seed``.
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
    transfer_layer : bool
        Train and play the transfer law under the closed-loop safety layer
        (default); ``False``: train it without the layer and report it without
        the layer (uncertified: the decentralised law alone) and under it.
    transfer_warmup : bool
        Also learn the law's warm-up (prior and rise limit, seven parameters;
        :mod:`training.benchmark.transfer`).
    adaptive_exact : bool
        Add the adaptive exact-optimal row (an L-BFGS-B solve per episode at
        two refreshes: slow for large ``N``).
    ppo_budget : float
        Seconds of PPO training on each held-out draw for the row of the
        default learner of ``compare`` (central PPO of all ``N`` gains with
        the settings of :mod:`training.scaled_hyperparams`; its best
        checkpoint of a 512-episode evaluation every 200,000 steps), under the
        safety layer; 0: no row.
    learner_seed : int, optional
        Seed of CMA-ES, the transfer law and PPO (default ``seed``): training
        seeds on the same draws.
    cmaes_select_episodes : int
        Fresh episodes on which CMA-ES keeps its mean or falls back to its
        start, k* (``select_episodes`` of
        :func:`~training.learners.cmaes.search_agent_gains`; 0: the mean).
    cmaes_select_tail : bool
        The selection also guards the tail (``select_tail`` of
        :func:`~training.learners.cmaes.search_agent_gains`: a kept candidate's
        episode CVaR95 on the fresh episodes is at least k*'s, else a blend
        toward k* or k* itself).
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
    transfer_layer: bool = True
    transfer_warmup: bool = False
    adaptive_exact: bool = False
    ppo_budget: float = 0.0
    learner_seed: int | None = None
    cmaes_select_episodes: int = 256
    cmaes_select_tail: bool = False

    @property
    def learners_seed(self) -> int:
        """The seed the learners use (``learner_seed``, else ``seed``)."""
        return self.seed if self.learner_seed is None else self.learner_seed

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
        integer("learner_seed", 0, none_ok=True)
        integer("cmaes_select_episodes", 0)
        if self.learners_seed >= 900:
            raise ValueError(
                f"the learner seed must be < 900 (its episodes would reach the evaluation "
                f"seeds), found {self.learners_seed}"
            )
        for name in ("transfer_budget", "ppo_budget"):
            b = getattr(self, name)
            if isinstance(b, bool) or not isinstance(b, int | float) or not (0 <= b < 1e9):
                raise ValueError(f"{name} must be a number of seconds >= 0, found {b!r}")
        b = self.transfer_budget
        if b > 0 and self.train_draws == 0:
            raise ValueError("transfer_budget > 0 needs train_draws >= 1 (it trains on them)")
        for name in ("adaptive_exact", "transfer_layer", "transfer_warmup", "cmaes_select_tail"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, found {getattr(self, name)!r}")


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


def layer_alone(sc: Scenario, cert: ClosedLoopCertificate | None = None) -> AgentGains:
    """The top of the gain range for every agent projected onto the certified set:
    ``k = k_c + t_max (hi 1 - k_c)`` (the ray projection of
    :class:`~agents.certificate.ClosedLoopCertificate`), a constant.

    It reads no observation; whatever it scores, the layer (which knows every
    channel's ``sigma``: its centre is the paper's rule at each agent's own
    channels) contributes by itself.
    """
    cert = certificate_for(sc) if cert is None else cert
    hi = sc.gain_range[1]
    gains = cert.project(np.full((1, sc.num_agents), hi))[0]
    return AgentGains(sc, gains, name=LAYER)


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
    common = exact_optimal_constant(sc, multi_agent=True)
    common.name = COMMON
    cert = certificate_for(sc)
    timing = {"anchors": time.perf_counter() - t0}
    learned, certified = _learned_rows(sc, cfg, theta, out, timing, cert)
    policies: list[Policy] = [kstar, opt, common, layer_alone(sc, cert), *learned]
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
    timing["evaluation"] = time.perf_counter() - t2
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
                "certified": certified.get(p.name),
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
    return rows, timing


def _learned_rows(
    sc: Scenario,
    cfg: BenchmarkConfig,
    theta: np.ndarray | None,
    out: Path,
    timing: dict[str, float],
    cert: ClosedLoopCertificate,
) -> tuple[list[Policy], dict[str, bool]]:
    """The learned and adaptive rows of one held-out draw, each under the closed-loop
    safety layer, and whether each is certified; adds the ``cmaes`` and ``ppo``
    timings to ``timing``."""
    seed = cfg.learners_seed
    t1 = time.perf_counter()
    rows: list[Policy] = []
    if cfg.cmaes_generations:
        from training.learners.cmaes import search_agent_gains

        found = search_agent_gains(
            sc,
            budget_seconds=float("inf"),
            max_generations=cfg.cmaes_generations,
            episodes_per_generation=cfg.cmaes_episodes,
            seed=seed,
            out_dir=out / "cmaes" / sc.name,
            name=CMAES,
            select_episodes=cfg.cmaes_select_episodes,
            certify=True,
            select_tail=cfg.cmaes_select_tail and cfg.cmaes_select_episodes > 0,
        )
        rows.append(found.policy)
    timing["cmaes"] = time.perf_counter() - t1
    adaptive = CertifiedAdaptiveKStar(sc, multi_agent=True, scope="local", name=ADAPT_KSTAR)
    rows.append(adaptive)
    certified = {p.name: True for p in rows}
    certified[ADAPT_KSTAR] = adaptive.certificate is not None
    if cfg.adaptive_exact:
        layer = SafetyLayer(AdaptiveExact(sc, multi_agent=True), sc, multi_agent=True)
        layer.name = ADAPT_EXACT
        rows.append(layer)
        certified[ADAPT_EXACT] = bool(layer.certified)
    if theta is not None:
        rows.append(LocalEstimateLaw(sc, theta, certificate=cert, name=TRANSFER))
        certified[TRANSFER] = True
        if not cfg.transfer_layer:
            rows.append(LocalEstimateLaw(sc, theta, name=TRANSFER_FREE))
            certified[TRANSFER_FREE] = False
    t3 = time.perf_counter()
    if cfg.ppo_budget > 0:
        layer = _train_ppo(sc, cfg, out / "ppo" / sc.name)
        rows.append(layer)
        certified[PPO] = bool(layer.certified)
    timing["ppo"] = time.perf_counter() - t3
    return rows, certified


def _train_ppo(sc: Scenario, cfg: BenchmarkConfig, folder: Path) -> SafetyLayer:
    """The default learner of ``compare`` on per-agent gains, trained on ``sc``, under
    the safety layer (as ``compare`` plays it)."""
    from training.compare.run import load_rl_policy
    from training.env_factory import GAIN_TUNING_ID
    from training.learners.sb3 import TrainConfig, train
    from training.learners.sb3_policy import vecnormalize_for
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
            seed=cfg.learners_seed,
            hyperparams=hp,
            eval_every=200_000,
            eval_episodes=512,
            checkpoint_every=10**12,
            progress_bar=False,
        )
    )
    model = res.best_model_path or res.model_path
    rl = load_rl_policy(model, vecnormalize_for(model, res.vecnormalize_path), sc)
    return SafetyLayer(rl, sc, multi_agent=rl.multi_agent, name=PPO)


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

    The whole run, and each Ray trial, runs BLAS on one thread
    (``threadpoolctl.threadpool_limits(1, "blas")``): a multi-threaded BLAS
    sums in another order, which moves the last bits of the exact optimiser's
    iterates and, through them, the optimum's Monte Carlo score.  With one
    thread the scores are the same bit for bit on any machine and on Ray.

    With ``ray`` the held-out draws run as Ray Tune trials, one per draw
    (:mod:`training.benchmark.ray_suite`; ``address`` joins a cluster); the
    scores are the serial run's (same seeds), the timings the trials' sums.
    """
    cfg = cfg or BenchmarkConfig()
    cfg.validate()
    out = Path(out_dir)
    with (
        claim_run_folder(out, kind="benchmark", identity=asdict(cfg), overwrite=overwrite),
        threadpool_limits(limits=1, user_api="blas"),
    ):
        return _run_in(cfg, out, ray, address)


def _run_in(
    cfg: BenchmarkConfig, out: Path, ray: bool = False, address: str | None = None
) -> BenchmarkResult:
    t_start = time.perf_counter()
    train = draw_split(cfg.train_draws, split="train", seed=cfg.seed)
    heldout = draw_split(cfg.heldout_draws, split="heldout", seed=cfg.seed)
    (out / "draws").mkdir(parents=True, exist_ok=True)
    for d in (*train, *heldout):  # each listed in run.json as it is written
        atomic_write_text(
            out / "draws" / f"{d.name}.json", json.dumps(d.scenario.to_dict(), indent=1)
        )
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
            seed=cfg.learners_seed,
            out_dir=out / "transfer",
            certify=cfg.transfer_layer,
            warmup=cfg.transfer_warmup,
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
    agg = aggregate(rows)
    wall = time.perf_counter() - t_start
    timings["total"] = wall
    buf = io.StringIO(newline="")
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out / "scores.csv", buf.getvalue())
    table = score_table(agg, cfg.heldout_draws, cfg.seed, cfg.episodes, wall)
    text = table + "\nScores per held-out draw:\n\n" + per_draw_table(rows)
    atomic_write_text(out / "table.md", text)
    atomic_save(out / "scores.png", lambda tmp: plot_scores(rows, tmp))
    summary = {
        "config": asdict(cfg),
        "eval_seed": EVAL_SEED,
        "train_draws": describe(train),
        "heldout_draws": describe(heldout),
        "transfer": transfer_info,
        "rows": agg,
        "targets": targets(agg),
        "timings_seconds": timings,
        "files": ["summary.json", "scores.csv", "table.md", "scores.png", "draws/"],
    }
    atomic_write_text(out / "summary.json", strict_json_dumps(summary, indent=2))
    return BenchmarkResult(rows=rows, summary=summary, out_dir=out)


def ray_trial(config: dict[str, Any]) -> None:
    """One held-out draw as a Ray Tune trial (:mod:`training.benchmark.ray_suite`)."""
    import tempfile

    from ray import tune

    cfg = BenchmarkConfig(**config["cfg"])
    draw = draw_scenario(int(config["index"]), split="heldout", seed=cfg.seed)
    theta = None if config["theta"] is None else np.asarray(config["theta"], dtype=np.float64)
    with tempfile.TemporaryDirectory() as tmp, threadpool_limits(limits=1, user_api="blas"):
        rows, timing = _draw_rows(draw, cfg, theta, Path(tmp))
    tune.report({"index": int(config["index"]), "rows": json.dumps(rows), **timing})
