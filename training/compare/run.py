"""``consensus-env compare``: the paper's k* against learned gains, fairly.

On a scenario it (1) computes the analytic and exact-optimal baselines
(:mod:`training.compare.roster`), (2) trains the learner of ``algo`` (an entry
of :data:`training.learners.registry.REGISTRY`) within a wall-time budget,
and the searches of ``also``, (3) evaluates everything on the same
common-random-number episodes (seeds from :data:`EVAL_SEED`, far from the
training seeds) and (4) writes a results folder: ``table.md``,
``results.csv``, ``results.json``, ``summary.json`` (the targets of the
comparison, with paired CIs: :mod:`training.compare.summary`), plots
(:mod:`training.compare.plots`), and the trained model under ``train/``.

The scenario is resolved once, here, and the object is handed to every
step; it is written out only into the run folder's ``run.json``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from agents.base import AgentGains, Policy
from agents.baselines import policy_expected_return
from agents.safety import SafetyLayer
from consensus_env.scenario.spec import Scenario
from training.compare.plots import compare_plots, plot_learning_curves
from training.compare.roster import (
    ALIASES,
    EVAL_SEED,
    adaptive_baselines,
    baselines,
    compare_scenario,
    is_multi_agent,
    learner_env,
    load_rl_policy,
)
from training.compare.summary import format_summary, summarize
from training.env_factory import GAIN_TUNING_ID, NOISY_CONSENSUS_ID
from training.evaluate import EvaluationReport, evaluate
from training.learners.registry import Learner, LearnRequest, get_learner, learner_names
from training.learners.sb3 import TrainResult
from training.learners.selection import CURVE_FILE
from training.outputs import atomic_write_text, list_new_outputs, record_output
from training.rundir import claim_run_folder, path_component, strict_json_dumps

__all__ = [
    "ALIASES",
    "EVAL_SEED",
    "CompareResult",
    "CompareSettings",
    "adaptive_baselines",
    "baselines",
    "compare",
    "format_summary",
    "is_multi_agent",
    "learner_env",
    "load_rl_policy",
    "plot_learning_curves",
    "safety_row",
]


@dataclass
class CompareResult:
    """What ``compare`` produced."""

    report: EvaluationReport
    summary: dict[str, Any]
    out_dir: Path


@dataclass(frozen=True)
class CompareSettings:
    """The settings of one comparison (the keywords of :func:`compare`).

    Attributes
    ----------
    budget : float
        Wall-time budget of the learner, and of each search, in seconds
        (training stops at the first step past it).
    episodes : int
        Common-random-number evaluation episodes (seeds ``EVAL_SEED + j``).
    seed : int
        Training seed.
    out_dir : path
        Results folder (a subfolder per scenario is created).
    timesteps : int, optional
        Cap on the learner's environment steps (default: the budget decides).
    progress_bar : bool
        Show progress bars.
    segments : int
        Segments of the exact-optimal schedules.
    hyperparams : path, optional
        The learner's hyperparameter file (default: the scaled PPO settings for
        a central learner of per-agent gains, :mod:`training.scaled_hyperparams`,
        written to ``ppo_scaled.yml``; else the learner's bundled file).
    algo : str
        The learner: a ``"learner"`` entry of the registry (``ppo``,
        ``recurrent_ppo``, ``sac``, ``td3``, ``mappo``, ``benchmarl:mappo``,
        ``benchmarl:ippo``, ``benchmarl:maddpg``).
    also : tuple of str
        Searches with their own ``budget`` (``"search"`` entries: ``cmaes``).
    overwrite : bool
        Replace an earlier comparison in ``out_dir/<scenario name>`` (only the
        files it wrote are deleted, :func:`~training.rundir.claim_run_folder`).
    env : str, optional
        Env id the learner trains on (:func:`learner_env`).  Default: on a
        per-agent scenario with ``action_mode="gain"`` and a learner that can,
        ``"consensus_env/GainTuning-v0"``: one central policy of all ``N``
        gains (row ``"<learner> (central)"``); the per-agent learners (MAPPO,
        BenchMARL) train ``"consensus_env/NoisyConsensus-v0"``; elsewhere the
        scenario's own env.
    resume : bool
        Continue an interrupted comparison with the same settings: a model whose
        training finished there is reused (not retrained); baselines, searches
        and the evaluation are redone.
    """

    budget: float = 300.0
    episodes: int = 1000
    seed: int = 0
    out_dir: Path = Path("results/compare")
    timesteps: int | None = None
    progress_bar: bool = True
    segments: int = 10
    hyperparams: Path | None = None
    algo: str = "ppo"
    also: tuple[str, ...] = field(default_factory=tuple)
    overwrite: bool = False
    env: str | None = None
    resume: bool = False

    def __post_init__(self) -> None:
        """Refuse settings of the wrong type or out of range (``ValueError``/``TypeError``
        naming the field), before any folder is claimed or any learner built."""

        def number(v: Any) -> bool:
            real = int | float | np.integer | np.floating
            return not isinstance(v, bool) and isinstance(v, real)

        def integer(name: str, low: int, none_ok: bool = False) -> None:
            v = getattr(self, name)
            if none_ok and v is None:
                return
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise TypeError(f"{name} must be an integer >= {low}, found {v!r}")
            if v < low:
                raise ValueError(f"{name} must be an integer >= {low}, found {v!r}")

        if not number(self.budget):
            raise TypeError(f"budget must be a number of seconds > 0, found {self.budget!r}")
        if not (np.isfinite(self.budget) and self.budget > 0):
            raise ValueError(
                f"budget must be a finite number of seconds > 0, found {self.budget!r}"
            )
        integer("episodes", 2)
        integer("seed", 0)
        integer("timesteps", 1, none_ok=True)
        integer("segments", 1)
        for name in ("progress_bar", "overwrite", "resume"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be a bool, found {getattr(self, name)!r}")
        if not isinstance(self.algo, str):
            raise TypeError(f"algo must be a learner name (str), found {self.algo!r}")
        if isinstance(self.also, str) or not isinstance(self.also, tuple | list):
            raise TypeError(
                f"also must be a tuple of search names (e.g. ('cmaes',)), found {self.also!r}"
            )
        if len(set(self.also)) != len(self.also):
            raise ValueError(f"also must name each search once, found {list(self.also)!r}")


def compare(scenario: Any = "ring10", **settings: Any) -> CompareResult:
    """Run the comparison on ``scenario``; see the module docstring.

    The comparison runs BLAS on one thread (``threadpoolctl``): its matrices
    are small (moment operators of a few hundred rows), where a second thread
    only adds hand-offs (on a loaded 2-core machine a 100 x 100
    ``matrix_power`` took 0.3-0.45 s on one thread against 6.6-20 s on two),
    and its exact numbers then do not depend on the machine's thread count.

    Parameters
    ----------
    scenario : str, Scenario, dict or path
        Preset name or letter (:data:`ALIASES`), Scenario, dict or YAML/JSON file.
    **settings
        The fields of :class:`CompareSettings` (``budget``, ``episodes``, ``seed``,
        ``out_dir``, ``timesteps``, ``algo``, ``also``, ``env``, ...).

    Raises
    ------
    ValueError
        Bad settings, an unknown or unavailable learner (BenchMARL not
        installed), an env the learner cannot train, or a folder in use.
    """
    cfg = CompareSettings(**settings)
    sc = compare_scenario(scenario)
    if cfg.budget <= 0:
        raise ValueError(f"budget must be > 0 seconds, found {cfg.budget}")
    if cfg.episodes < 2:
        raise ValueError(f"episodes must be >= 2 for confidence intervals, found {cfg.episodes}")
    if cfg.hyperparams is not None and not Path(cfg.hyperparams).is_file():
        raise ValueError(f"hyperparams must be an existing file, found {str(cfg.hyperparams)!r}")
    learner = get_learner(cfg.algo)
    env_id = _learner_env(sc, learner, cfg.env)
    options = {"budget": cfg.budget, "seed": cfg.seed, "hyperparams": cfg.hyperparams}
    learner.check(sc, env_id, options)
    for extra in cfg.also:
        get_learner(extra, "search").check(sc, env_id, options)
    out = Path(cfg.out_dir) / path_component(sc.name, what="scenario name")
    ident = {"scenario": sc.to_dict(), "budget": cfg.budget, "episodes": cfg.episodes}
    ident["seed"] = cfg.seed
    if cfg.algo != "ppo" or cfg.also:
        ident.update(algo=cfg.algo, also=list(cfg.also))
    if cfg.env is not None:
        ident.update(env=env_id)
    with (
        claim_run_folder(
            out, kind="compare", identity=ident, overwrite=cfg.overwrite, resume=cfg.resume
        ) as folder,
        threadpool_limits(limits=1, user_api="blas"),
    ):
        return _compare_in(sc, out, cfg, learner, env_id, folder.resumed)


def _learner_env(sc: Scenario, learner: Learner, env: str | None) -> str:
    """The env ``learner`` trains on (``env``, or its default for ``sc``), checked."""
    if env is None and learner.envs == (NOISY_CONSENSUS_ID,):
        env = NOISY_CONSENSUS_ID  # a per-agent learner
    env_id = learner_env(sc, env)
    if env is None and sc.action_mode == "gain" and GAIN_TUNING_ID in learner.envs:
        env_id = GAIN_TUNING_ID  # the default learner of per-agent gains: central
    if env_id not in learner.envs:
        raise ValueError(
            f"algo={learner.name!r} trains on {' or '.join(map(repr, learner.envs))}, "
            f"found env {env_id!r}"
        )
    return env_id


@dataclass
class _Rows:
    """The learned rows of a comparison and what their training left."""

    name: str
    policies: list[Policy]
    curves: dict[str, Path]
    training: Any
    info: dict[str, Any]
    seconds: float


def _compare_in(
    sc: Scenario,
    out: Path,
    cfg: CompareSettings,
    learner: Learner,
    env_id: str,
    resumed: bool,
) -> CompareResult:
    multi = is_multi_agent(sc)
    scaled = _scaled_hyperparams(sc, out, cfg, env_id)
    t0 = time.perf_counter()
    base = baselines(sc, segments=cfg.segments)
    t_base = time.perf_counter() - t0
    main = _train_main(sc, out, cfg, learner, env_id, resumed, scaled)
    learned = list(main.policies)
    try:
        # Named by the layer: "+ safety layer" only where the closed loop is certified.
        learned.append(safety_row(learned[0], sc, base))
    except ValueError as err:  # matrix or control actions, redrawn graphs, no certified gain
        print(f"no safety-layer row: {err}", file=sys.stderr)
    searches = [_search(sc, out, cfg, env_id, name) for name in cfg.also]
    for found in searches:
        learned.extend(found.policies)
    t2 = time.perf_counter()
    report = evaluate(
        [*base, *learned],
        sc,
        episodes=cfg.episodes,
        seed=EVAL_SEED,
        reference=base[0].name,
        multi_agent=multi,
        exact_return=lambda p: _exact_return(sc, p),
        progress=cfg.progress_bar,
    )
    t_eval = time.perf_counter() - t2
    curves = dict(main.curves)
    for found in searches:
        curves.update(found.curves)
    files = report.write(out) + compare_plots(report, sc, curves, out)
    files += [scaled] if scaled is not None else []
    for f in files:
        record_output(f)
    summary = summarize(report, sc, [p.name for p in learned])
    timings = {"baselines": t_base, "training": main.seconds}
    timings.update(search=sum(s.seconds for s in searches), evaluation=t_eval)
    # The evaluation's wall time row by row (episodes and exact return of each policy).
    timings["evaluation_rows"] = {n: ro.wall_seconds for n, ro in report.rollouts.items()}
    res = main.training
    model_path = res.best_model_path or res.model_path
    summary.update(timings_seconds=timings, train_timesteps=res.timesteps, train_env=env_id)
    for name in learner_names("search"):
        summary[name] = next((s.info for s in searches if s.name == name), None)
    if main.info:
        summary["learner"] = main.info
    # Relative to the results folder, so the folder can move (and be committed)
    # without naming the machine that wrote it.
    summary.update(model=_relative(model_path, out), files=[_relative(f, out) for f in files])
    atomic_write_text(out / "summary.json", strict_json_dumps(summary, indent=2))
    return CompareResult(report=report, summary=summary, out_dir=out)


def safety_row(rl: Policy, sc: Scenario, base: list[Policy]) -> SafetyLayer:
    """The learned policy ``rl`` under the safety layer, its certificate also anchored at
    the constant per-agent gains among the baselines ``base`` (the exact per-agent
    optimum), so that the certified set ``C_alpha(P)`` holds that optimum wherever a
    common Lyapunov function certifies it with ``k*``: a policy near it is then not
    projected toward a common gain.

    Raises
    ------
    ValueError
        Where the layer does not apply (:class:`~agents.safety.SafetyLayer`).
    """
    anchors = [p.values for p in base if isinstance(p, AgentGains) and not p.oracle]
    return SafetyLayer(rl, sc, multi_agent=rl.multi_agent, anchors=anchors)


def _scaled_hyperparams(sc: Scenario, out: Path, cfg: CompareSettings, env_id: str) -> Path | None:
    """``ppo_scaled.yml``: the settings of a central PPO of per-agent gains (none given)."""
    if cfg.hyperparams is not None or cfg.algo != "ppo" or not is_multi_agent(sc):
        return None
    if env_id == NOISY_CONSENSUS_ID:
        return None
    from training.scaled_hyperparams import write_scaled_hyperparams

    return write_scaled_hyperparams(sc, out / "ppo_scaled.yml")


def _declare_outputs(learner: Learner, folder: Path) -> None:
    """List the files ``learner``'s library writes itself, before it writes them
    (so ``--overwrite`` removes them even after a crash)."""
    for rel in learner.outputs:
        record_output(folder / rel, is_dir=rel.endswith("/"))


def _request(
    sc: Scenario, cfg: CompareSettings, env_id: str, folder: Path, **fields: Any
) -> LearnRequest:
    """A learner's request: the comparison's scenario, env, budget, seed and progress."""
    return LearnRequest(
        scenario=sc,
        env_id=env_id,
        out_dir=folder,
        budget_seconds=cfg.budget,
        seed=cfg.seed,
        progress=cfg.progress_bar,
        **fields,
    )


def _train_main(
    sc: Scenario,
    out: Path,
    cfg: CompareSettings,
    learner: Learner,
    env_id: str,
    resumed: bool,
    scaled: Path | None,
) -> _Rows:
    """Train (or, resumed, reuse) the learner; its rows."""
    agent_env = env_id == NOISY_CONSENSUS_ID
    multi = is_multi_agent(sc)
    label = learner.label + (" (central)" if multi and not agent_env else "")
    request = _request(
        sc,
        cfg,
        env_id,
        out / "train",
        timesteps=cfg.timesteps,
        hyperparams=scaled or cfg.hyperparams,
        # Per-agent envs count agent-steps and one row per agent: evaluate every
        # 200,000 agent-steps on 128 whole episodes (N rows each).  A central
        # learner of N gains: every 200,000 steps on 512 episodes (its heavier
        # tails need more of them to select on).
        eval_every=20_000 if agent_env else (200_000 if multi else 50_000),
        eval_episodes=128 * sc.num_agents if agent_env else (512 if multi else 256),
    )
    t1 = time.perf_counter()
    res = _finished_training(out) if resumed and learner.resumable else None
    if res is None:
        # A resumed comparison whose training did not finish trains afresh.
        _declare_outputs(learner, request.out_dir)
        # The folder is this comparison's: what an earlier run left there is its
        # own (cleared by --overwrite, or unfinished when resumed), or a user's file
        # that --overwrite kept and the learner's claim keeps again.
        res = learner.train(request, overwrite=True)
        list_new_outputs()  # what the learner's library wrote into its folders
        if learner.resumable:
            _record_training(out, res)
    policies = learner.rows(res, request, label)
    seconds = time.perf_counter() - t1
    curves = {label: Path(res.out_dir) / CURVE_FILE}
    return _Rows(learner.name, policies, curves, res, learner.info(res) or {}, seconds)


def _search(sc: Scenario, out: Path, cfg: CompareSettings, env_id: str, name: str) -> _Rows:
    """Run the search ``name`` of ``--also`` in ``out/<name>``; its rows."""
    learner = get_learner(name, "search")
    request = _request(sc, cfg, env_id, out / name)
    t3 = time.perf_counter()
    _declare_outputs(learner, request.out_dir)
    found = learner.train(request)
    list_new_outputs()
    seconds = time.perf_counter() - t3
    curves = {learner.label: request.out_dir / CURVE_FILE}
    rows = learner.rows(found, request, learner.label)
    return _Rows(name, rows, curves, found, learner.info(found) or {}, seconds)


#: The record of a finished training inside a comparison's folder (for ``resume``).
TRAINED = "trained.json"


def _record_training(out: Path, res: TrainResult) -> None:
    """Write :data:`TRAINED` (paths relative to ``out``) once training has finished."""
    rec = {
        "out_dir": _relative(res.out_dir, out),
        "model_path": _relative(res.model_path, out),
        "vecnormalize_path": res.vecnormalize_path and _relative(res.vecnormalize_path, out),
        "best_model_path": res.best_model_path and _relative(res.best_model_path, out),
        "timesteps": int(res.timesteps),
        "wall_seconds": float(res.wall_seconds),
    }
    tmp = out / f".{TRAINED}.tmp"
    tmp.write_text(strict_json_dumps(rec, indent=2))
    os.replace(tmp, out / TRAINED)
    record_output(out / TRAINED)


def _finished_training(out: Path) -> TrainResult | None:
    """The training an earlier run of this comparison finished, if its files are all there."""
    path = out / TRAINED
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text())
        paths = {
            k: (None if rec[k] is None else out / rec[k])
            for k in ("out_dir", "model_path", "vecnormalize_path", "best_model_path")
        }
        res = TrainResult(
            **paths, timesteps=int(rec["timesteps"]), wall_seconds=float(rec["wall_seconds"])
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"--resume: {path} is not a training record ({exc})") from None
    if any(p is not None and not p.exists() for p in paths.values()):
        return None
    return res


def _exact_return(sc: Scenario, policy: Policy) -> float | None:
    """Exact expected return of an open-loop policy; with a redrawn ``sigma`` only the
    ``sigma``-averaged optimisers know theirs (``exact_value``)."""
    if sc.sigma_range is not None:
        return policy.exact_value if policy.open_loop else None
    return policy_expected_return(sc, policy)


def _relative(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` (POSIX separators)."""
    return Path(os.path.relpath(Path(path).resolve(), Path(root).resolve())).as_posix()
