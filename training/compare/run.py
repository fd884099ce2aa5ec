"""``consensus-env compare``: the paper's k* against RL-tuned gains, fairly.

On a scenario it (1) computes the analytic and exact-optimal baselines, (2)
trains PPO within a wall-time budget, (3) evaluates everything on the same
common-random-number episodes (seeds far from the training seeds) and (4)
writes a results folder: ``table.md``, ``results.csv``, ``results.json``,
``summary.json`` (the targets of the comparison, with paired CIs), plots, and
the trained model under ``train/``.

Scenarios (presets, also named by the letters a-d):

``a`` / ``ring10``
    Homogeneous ring, the paper's setting.  Baselines: k*, the small-gain
    choice, the exact-optimal constant gain and open-loop schedule.
``b`` / ``hetero_ring10``
    Heterogeneous ``sigma_ji``; per-agent gains, learned by default by one
    central PPO policy that outputs all ``N`` gains (``GainTuning-v0``, the
    scenario's ``action_mode="gain"``) with settings scaled from ``N`` and
    the horizon (:mod:`training.scaled_hyperparams`); the decentralised
    learners are options: shared-parameter PPO through the ParallelEnv
    (``env="consensus_env/NoisyConsensus-v0"``) and MAPPO (``algo="mappo"``).
    Baselines: k* at ``sigma_bar``, the exact-optimal
    common gain and the exact-optimal per-agent gains.
``c`` / ``unknown_sigma``
    ``sigma`` redrawn each episode from a range and never observed; ``log``
    reward.  Baselines: k* at the nominal ``sigma`` and the oracle k* at the
    true ``sigma``.
``d`` / ``speed_vs_error``
    Disagreement weighed against the drift of the network average.
    Baselines: k*, the exact-optimal constant and open-loop schedule.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Policy, SB3Policy
from agents.baselines import (
    exact_optimal_agent_gains,
    exact_optimal_constant,
    exact_optimal_schedule,
    k_star_policy,
    oracle_k_star_policy,
    policy_expected_return,
    small_gain_policy,
)
from agents.safety import SafetyLayer
from consensus_env.plotting import label_axes, save_figure
from consensus_env.scenario.open_problem_fields import has_open_problem_fields
from consensus_env.scenario.returns import supports_exact_return
from consensus_env.scenario.spec import Scenario
from training.env_factory import ENV_IDS, GAIN_TUNING_ID, NOISY_CONSENSUS_ID, resolve_scenario
from training.evaluate import EvaluationReport, evaluate, mean_ci
from training.learners.sb3 import TrainConfig, TrainResult, load_checkpoint_model, train
from training.learners.selection import CURVE_FILE, TAIL_MODEL, read_learning_curve
from training.outputs import atomic_write_text
from training.rundir import claim_run_folder, path_component, strict_json_dumps
from training.stats import bootstrap_ci

__all__ = [
    "ALIASES",
    "CompareResult",
    "baselines",
    "compare",
    "is_multi_agent",
    "learner_env",
    "load_rl_policy",
]

ALIASES = {"a": "ring10", "b": "hetero_ring10", "c": "unknown_sigma", "d": "speed_vs_error"}

#: Evaluation episodes are seeded from here on (training uses small seeds).
EVAL_SEED = 1_000_000


@dataclass
class CompareResult:
    """What ``compare`` produced."""

    report: EvaluationReport
    summary: dict[str, Any]
    out_dir: Path


def _scenario(spec: Any) -> Scenario:
    if isinstance(spec, str) and spec in ALIASES:
        spec = ALIASES[spec]
    return resolve_scenario(spec)


def is_multi_agent(sc: Scenario) -> bool:
    """Whether the scenario's agents choose their own gains (the ParallelEnv)."""
    return sc.action_mode in ("gain", "control")


def learner_env(sc: Scenario, env: str | None = None) -> str:
    """The env id the learner of ``compare`` trains on.

    Default: ``NoisyConsensus-v0`` (one shared policy per agent) for per-agent
    scenarios, ``GainTuning-v0`` (one central tuner) otherwise.  A per-agent
    scenario with ``action_mode="gain"`` may also be learned centrally on
    ``GainTuning-v0``: one policy sees the network-level features and outputs
    all ``N`` gains ``k_i = map(a_i)``; it is evaluated on the central env,
    whose episodes of a given seed are the per-agent env's (same initial
    states and Brownian increments), so its row is paired with every other.

    Raises
    ------
    ValueError
        Unknown env id; ``GainTuning-v0`` for ``action_mode="control"`` (no
        central counterpart); ``NoisyConsensus-v0`` for a scenario with one
        central gain (``action_mode`` ``"scalar"`` or ``"matrix"``).
    """
    multi = is_multi_agent(sc)
    if env is None:
        return NOISY_CONSENSUS_ID if multi else GAIN_TUNING_ID
    if env not in ENV_IDS:
        raise ValueError(f"env must be one of {sorted(ENV_IDS)}, found {env!r}")
    if env == GAIN_TUNING_ID and sc.action_mode == "control":
        raise ValueError(
            f"env {GAIN_TUNING_ID!r} cannot learn scenario {sc.name!r}: its action_mode "
            f"'control' (direct control inputs) exists on {NOISY_CONSENSUS_ID!r} only"
        )
    if env == NOISY_CONSENSUS_ID and not multi:
        raise ValueError(
            f"env {NOISY_CONSENSUS_ID!r} needs per-agent actions (action_mode 'gain' or "
            f"'control'); scenario {sc.name!r} has action_mode {sc.action_mode!r}, a central "
            f"gain: use {GAIN_TUNING_ID!r}"
        )
    return env


def baselines(sc: Scenario, *, segments: int = 10) -> list[Policy]:
    """The baselines that apply to ``sc`` (see the module docstring)."""
    multi = is_multi_agent(sc)
    out: list[Policy] = [k_star_policy(sc, multi_agent=multi)]
    exact = sc.reward == "ms" and sc.reward_clip is None and not sc.resample_graph
    if sc.sigma_range is not None:
        out.append(oracle_k_star_policy(sc, multi_agent=multi))
        if sc.reward == "ms" and sc.reward_clip is None and not multi:
            from agents.robust import exact_optimal_averaged_schedule

            out.extend(exact_optimal_averaged_schedule(sc, segments=segments))
    elif not multi:
        out.append(small_gain_policy(sc))
    if has_open_problem_fields(sc):  # exact returns of common gains only
        if supports_exact_return(sc):
            out.append(exact_optimal_constant(sc, multi_agent=multi))
            # schedules need one interval operator per distinct gain: not for link
            # failures, whose operators average over all 2^M link states
            if not multi and not sc.link_failure:
                out.append(exact_optimal_schedule(sc, segments=segments))
        return out
    if exact and sc.sigma_range is None:
        out.append(exact_optimal_constant(sc, multi_agent=multi))
        if multi:
            out.append(exact_optimal_agent_gains(sc))
        else:
            out.append(exact_optimal_schedule(sc, segments=segments))
    out.extend(adaptive_baselines(sc))
    return out


def adaptive_baselines(sc: Scenario) -> list[Policy]:
    """The adaptive baselines (estimate sigma online) that apply to ``sc``.

    Heterogeneous per-agent scenarios get ``adaptive k*`` at each agent's local
    estimate and the adaptive exact-optimal per-agent gains; scenarios with an
    unknown ``sigma`` get ``adaptive k*`` and the adaptive exact-optimal gain at
    the pooled estimate.  Each is preceded by the certified adaptive ``k*``
    (:class:`~agents.adaptive_certified.CertifiedAdaptiveKStar`: it moves from
    the conservative ``k*`` only as the estimate's confidence allows, inside the
    closed-loop certificate) where it applies.  None where the estimator does
    not apply (symmetric coupling, nonlinear or matrix noise, redrawn graphs).
    """
    from agents.adaptive import AdaptiveExact, AdaptiveKStar
    from agents.adaptive_certified import CertifiedAdaptiveKStar

    multi = is_multi_agent(sc)
    hetero = multi and sc.noise == "channel"
    if not (hetero or sc.sigma_range is not None):
        return []
    scope = "local" if hetero else "central"
    try:
        certified = [CertifiedAdaptiveKStar(sc, multi_agent=multi, scope=scope)]
    except ValueError:
        certified = []
    try:
        if multi:
            return [
                *certified,
                AdaptiveKStar(sc, multi_agent=True, scope=scope),
                AdaptiveExact(sc, multi_agent=True),
            ]
        return [*certified, AdaptiveKStar(sc), AdaptiveExact(sc)]
    except ValueError:
        return certified


def load_rl_policy(
    model_path: Path,
    vecnormalize_path: Path | None,
    sc: Scenario,
    *,
    name: str = "PPO",
    trust_pickles: bool = False,
) -> SB3Policy:
    """A trained model (and its VecNormalize statistics) as a policy.

    Model and statistics files are pickles: load only trusted files.  The
    statistics (a plain pickle) are unpickled only when the ``run.json`` of
    the run that wrote them lists their SHA-256, or ``trust_pickles``
    (``--trust-pickles``) is set (:func:`training.outputs.check_pickle_trusted`).
    """
    import pickle

    from training.learners.registry import is_recurrent

    meta_file = Path(model_path).parent / "policy.json"
    meta = json.loads(meta_file.read_text()) if meta_file.exists() else {}
    algo = meta.get("algo", "ppo")
    # A central model of a per-agent scenario (GainTuning-v0, action_mode "gain")
    # plays on the central env; older runs without env_id are the scenario's default.
    multi = is_multi_agent(sc) and meta.get("env_id") != GAIN_TUNING_ID
    model = load_checkpoint_model(algo, Path(model_path))
    obs_rms, clip, eps = None, 10.0, 1e-8
    meta_path = Path(model_path).parent / "policy.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    if vecnormalize_path is not None and Path(vecnormalize_path).exists():
        from training.outputs import check_pickle_trusted

        check_pickle_trusted(vecnormalize_path, trust=trust_pickles)
        try:
            with open(vecnormalize_path, "rb") as fh:
                vn = pickle.load(fh)
            obs_rms = vn.obs_rms if vn.norm_obs else None
            clip, eps = vn.clip_obs, vn.epsilon
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
            raise ValueError(
                f"normalisation statistics {vecnormalize_path} are corrupt or not a "
                f"VecNormalize file: {exc}"
            ) from None
    elif meta.get("normalize"):
        raise ValueError(
            f"model {model_path} was trained with normalised observations but its "
            f"statistics {vecnormalize_path} are missing; copy vecnormalize.pkl beside it"
        )
    frame_stack = meta.get("frame_stack", 1)
    options = dict(meta.get("env_kwargs") or {})
    _check_model_fits(model, sc, multi, int(frame_stack), Path(model_path), options)
    policy = SB3Policy(
        model,
        obs_rms=obs_rms,
        clip_obs=clip,
        epsilon=eps,
        multi_agent=multi,
        frame_stack=frame_stack,
        name=name,
        recurrent=is_recurrent(algo),
    )
    # The observation options it was trained with (NoisyConsensus-v0 env_kwargs).
    policy.observation_options = options
    return policy


def _check_model_fits(
    model: Any,
    sc: Scenario,
    multi: bool,
    stack: int,
    path: Path,
    options: dict[str, Any] | None = None,
) -> None:
    """Refuse a model whose spaces do not match the scenario's env (a clear error,
    not a broadcast error deep inside the rollout); ``options`` are the observation
    options it was trained with (``policy.json``'s ``env_kwargs``)."""
    if multi:
        from consensus_env.envs.parallel import NoisyConsensusParallelEnv

        env = NoisyConsensusParallelEnv(sc, **(options or {}))
        obs_space = env.observation_space(env.possible_agents[0])
        act_space = env.action_space(env.possible_agents[0])
    else:
        from consensus_env.envs.gain_tuning import GainTuningEnv

        env = GainTuningEnv(sc)
        obs_space, act_space = env.observation_space, env.action_space
    want_obs = (obs_space.shape[0] * stack, *obs_space.shape[1:])
    got_obs, got_act = model.observation_space.shape, model.action_space.shape
    if tuple(got_obs) != want_obs or tuple(got_act) != tuple(act_space.shape):
        raise ValueError(
            f"model {path} was trained for observations {tuple(got_obs)} and actions "
            f"{tuple(got_act)}; scenario {sc.name!r} gives {want_obs} and "
            f"{tuple(act_space.shape)} -- evaluate it on the scenario it was trained on"
        )


def compare(
    scenario: Any = "ring10",
    *,
    budget: float = 300.0,
    episodes: int = 1000,
    seed: int = 0,
    out_dir: Path = Path("results/compare"),
    timesteps: int | None = None,
    progress_bar: bool = True,
    segments: int = 10,
    hyperparams: Path | None = None,
    algo: str = "ppo",
    also: tuple[str, ...] = (),
    overwrite: bool = False,
    env: str | None = None,
    resume: bool = False,
) -> CompareResult:
    """Run the comparison; see the module docstring.

    Parameters
    ----------
    scenario : str, Scenario, dict or path
        Preset name or letter, Scenario, dict or YAML/JSON file.
    budget : float
        PPO wall-time budget in seconds (training stops at the first step past it).
    episodes : int
        Common-random-number evaluation episodes (seeds ``EVAL_SEED + j``).
    seed : int
        Training seed.
    out_dir : path
        Results folder (a subfolder per scenario is created).
    timesteps : int, optional
        Cap on PPO environment steps (default: the wall-time budget decides).
    hyperparams : path, optional
        RL Zoo-format PPO file (default: the scaled settings for a central learner of
        per-agent gains, see ``env``; else the bundled file,
        ``training.hyperparams.default_file``).
    algo : str
        Learner (:mod:`training.learners.registry`): ``ppo`` (default), ``recurrent_ppo``,
        or, on the central env, ``sac``/``td3``.
    also : tuple of str
        Further learners with their own ``budget``: ``"cmaes"`` -- CMA-ES from
        simulated returns (:mod:`training.learners.cmaes`): per-agent gains on
        per-agent scenarios, a feedback law on the online sigma estimate on
        central ones.
    overwrite : bool
        Replace an earlier comparison in ``out_dir/<scenario name>`` (deleted
        first, trained model included); without it a non-empty folder is
        refused (:func:`~training.rundir.claim_run_folder`). The scenario's
        name becomes one path component (:func:`~training.rundir.path_component`).
    env : str, optional
        Env id the learner trains on (:func:`learner_env`).  Default: on a
        per-agent scenario with ``action_mode="gain"`` (and ``algo`` not
        ``"mappo"``), ``"consensus_env/GainTuning-v0"``: one central policy of
        all ``N`` gains (row ``"<learner> (central)"``; PPO with the settings
        of :mod:`training.scaled_hyperparams` unless ``hyperparams`` is given,
        written to ``ppo_scaled.yml``); elsewhere the scenario's own env.
        ``"consensus_env/NoisyConsensus-v0"`` trains the decentralised shared
        policy instead.
    resume : bool
        Continue an interrupted comparison in ``out_dir/<scenario name>`` with
        the same settings: a model whose training finished there is reused
        (not retrained); baselines, any search and the evaluation are redone.
    """
    sc = _scenario(scenario)
    if budget <= 0:
        raise ValueError(f"budget must be > 0 seconds, found {budget}")
    if episodes < 2:
        raise ValueError(f"episodes must be >= 2 for confidence intervals, found {episodes}")
    env_id = learner_env(sc, env)
    if env is None and sc.action_mode == "gain" and algo != "mappo":
        env_id = GAIN_TUNING_ID  # the default learner of per-agent gains: central
    for extra in also:
        if extra != "cmaes":
            raise ValueError(f"unknown extra learner {extra!r}; expected 'cmaes'")
        from training.learners.cmaes import check_search

        check_search(sc, budget_seconds=budget, seed=seed)
    if algo == "mappo" and env_id != NOISY_CONSENSUS_ID:
        raise ValueError(f"algo='mappo' trains on {NOISY_CONSENSUS_ID!r}, found env {env_id!r}")
    out = Path(out_dir) / path_component(sc.name, what="scenario name")
    ident = {"scenario": sc.to_dict(), "budget": budget, "episodes": episodes, "seed": seed}
    if algo != "ppo" or also:
        ident.update(algo=algo, also=list(also))
    if env is not None:
        ident.update(env=env_id)
    with claim_run_folder(
        out, kind="compare", identity=ident, overwrite=overwrite, resume=resume
    ) as folder:
        return _compare_in(
            sc,
            out,
            budget,
            episodes,
            seed,
            timesteps,
            progress_bar,
            segments,
            hyperparams,
            algo,
            tuple(also),
            env_id,
            folder.resumed,
        )


def _compare_in(
    sc: Scenario,
    out: Path,
    budget: float,
    episodes: int,
    seed: int,
    timesteps: int | None,
    progress_bar: bool,
    segments: int,
    hyperparams: Path | None,
    algo: str = "ppo",
    also: tuple[str, ...] = (),
    env_id: str | None = None,
    resumed: bool = False,
) -> CompareResult:
    multi = is_multi_agent(sc)
    env_id = env_id or learner_env(sc)
    # Whether the learner acts per agent (else one central policy of all gains).
    agent_env = env_id == NOISY_CONSENSUS_ID
    if hyperparams is None and algo == "ppo" and multi and not agent_env:
        from training.scaled_hyperparams import write_scaled_hyperparams

        hyperparams = scaled = write_scaled_hyperparams(sc, out / "ppo_scaled.yml")
    else:
        scaled = None
    t0 = time.perf_counter()
    base = baselines(sc, segments=segments)
    t_base = time.perf_counter() - t0
    label = {"ppo": "PPO", "recurrent_ppo": "RecurrentPPO"}.get(algo, algo.upper())
    if multi and not agent_env:
        label = f"{label} (central)"
    cfg = TrainConfig(
        algo="ppo" if algo == "mappo" else algo,
        env_id=env_id,
        scenario=sc.to_dict(),
        out_dir=out / "train",
        # The wall-time budget ends training unless a step cap is given.
        total_timesteps=timesteps or 10**9,
        budget_seconds=budget,
        seed=seed,
        # Per-agent envs count agent-steps and one row per agent: evaluate every
        # 200,000 agent-steps on 128 whole episodes (N rows each).  A central
        # learner of N gains: every 200,000 steps on 512 episodes (its heavier
        # tails need more of them to select on).
        eval_every=20_000 if agent_env else (200_000 if multi else 50_000),
        eval_episodes=128 * sc.num_agents if agent_env else (512 if multi else 256),
        checkpoint_every=10**12,
        progress_bar=progress_bar,
        hyperparams=hyperparams,
    )
    t1 = time.perf_counter()
    res = _finished_training(out) if resumed else None
    if res is None:
        # A resumed comparison whose training did not finish trains afresh.
        res = _train_learner(sc, cfg, out, seed, budget, timesteps, hyperparams, algo, resumed)
        _record_training(out, res)
    model_path = res.best_model_path or res.model_path
    if algo == "mappo":
        from training.learners.mappo import load_mappo_policy

        rl = load_mappo_policy(model_path, name="MAPPO")
        learned = [rl]
    else:
        rl = load_rl_policy(model_path, res.vecnormalize_path, sc, name=label)
        learned = [rl]
        tail_path = Path(res.out_dir) / TAIL_MODEL
        if tail_path.exists():
            learned.append(
                load_rl_policy(
                    tail_path, res.vecnormalize_path, sc, name=f"{label} (CVaR-selected)"
                )
            )
    t_train = time.perf_counter() - t1
    try:
        # Named by the layer: "+ safety layer" only where the closed loop is certified.
        learned.append(SafetyLayer(rl, sc, multi_agent=rl.multi_agent))
    except ValueError as err:  # matrix or control actions, redrawn graphs, no certified gain
        print(f"no safety-layer row: {err}", file=sys.stderr)
    t_search = 0.0
    search_info: dict[str, Any] = {}
    for extra in also:
        if extra != "cmaes":
            raise ValueError(f"unknown extra learner {extra!r}; expected 'cmaes'")
        from training.learners.cmaes import search

        t3 = time.perf_counter()
        found = search(
            sc, budget_seconds=budget, seed=seed, out_dir=out / "cmaes", progress=progress_bar
        )
        t_search += time.perf_counter() - t3
        learned.append(found.policy)
        search_info = {
            "generations": found.generations,
            "episodes": found.episodes,
            "agent_steps": found.agent_steps,
            "parameters": np.asarray(
                getattr(found.policy, "values", getattr(found.policy, "theta", []))
            ).tolist(),
        }
    policies = [*base, *learned]

    t2 = time.perf_counter()
    report = evaluate(
        policies,
        sc,
        episodes=episodes,
        seed=EVAL_SEED,
        reference=base[0].name,
        multi_agent=multi,
        exact_return=lambda p: _exact_return(sc, p),
        progress=progress_bar,
    )
    t_eval = time.perf_counter() - t2
    files = report.write(out)
    files += _extra_plots(report, sc, Path(res.out_dir), out, base, label)
    files += [scaled] if scaled is not None else []
    summary = _summary(report, sc, res, [p.name for p in learned])
    summary.update(
        {
            "timings_seconds": {
                "baselines": t_base,
                "training": t_train,
                "search": t_search,
                "evaluation": t_eval,
            },
            "train_timesteps": res.timesteps,
            "train_env": env_id,
            "cmaes": search_info or None,
            # Relative to the results folder, so the folder can move (and be
            # committed) without naming the machine that wrote it.
            "model": _relative(model_path, out),
            "files": [_relative(f, out) for f in files],
        }
    )
    atomic_write_text(out / "summary.json", strict_json_dumps(summary, indent=2))
    return CompareResult(report=report, summary=summary, out_dir=out)


def _train_learner(
    sc: Scenario,
    cfg: TrainConfig,
    out: Path,
    seed: int,
    budget: float,
    timesteps: int | None,
    hyperparams: Path | None,
    algo: str,
    overwrite: bool,
) -> TrainResult:
    """Train the comparison's learner in ``out/train`` (SB3, or MAPPO on TorchRL).

    ``overwrite`` replaces an unfinished SB3 run left there by an interrupted
    comparison (MAPPO writes into the comparison's own claimed folder).
    """
    if algo != "mappo":
        return train(cfg, overwrite=overwrite)
    from training.learners.mappo import mappo_config, train_mappo

    if not is_multi_agent(sc):
        raise ValueError("algo='mappo' needs a per-agent scenario (NoisyConsensus-v0)")
    over: dict[str, Any] = {"scenario": sc, "out_dir": out / "train", "seed": seed}
    over["budget_seconds"] = budget
    over["total_frames"] = -(-timesteps // sc.num_agents) if timesteps else 10**9
    mres = train_mappo(mappo_config(hyperparams, **over))
    return TrainResult(
        out_dir=mres.out_dir,
        model_path=mres.model_path,
        vecnormalize_path=None,
        best_model_path=None,
        timesteps=mres.agent_steps,
        wall_seconds=mres.wall_seconds,
    )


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


def _paired(report: EvaluationReport, a: str, b: str) -> dict[str, float]:
    ra, rb = report.rollouts[a].returns, report.rollouts[b].returns
    diff, ci = mean_ci(ra - rb)
    blo, bhi = bootstrap_ci(ra, rb)
    ref = float(np.mean(rb))
    return {
        "policy": a,
        "against": b,
        "mean_diff": diff,
        "ci95": ci,
        "relative_gap": diff / abs(ref) if ref else float("nan"),
        "relative_ci95": ci / abs(ref) if ref else float("nan"),
        "excludes_zero": bool(abs(diff) > ci),
        "boot_low": blo,
        "boot_high": bhi,
        "boot_excludes_zero": bool(blo > 0 or bhi < 0),
        "significant": bool(abs(diff) > ci and (blo > 0 or bhi < 0)),
    }


def _summary(
    report: EvaluationReport, sc: Scenario, res: Any, learned: list[str]
) -> dict[str, Any]:
    names = list(report.rollouts)
    ref = report.reference
    out: dict[str, Any] = {
        "scenario": sc.name,
        "episodes": report.episodes,
        "reference": ref,
        "comparisons": [],
    }
    for rl in learned:
        out["comparisons"].extend(_targets(report, names, rl, ref))
    # The RL rows against the policy search (CMA-ES, the last learned row of --also).
    search = [n for n in learned if n.startswith("CMA-ES")]
    for rl in learned:
        if search and not rl.startswith("CMA-ES"):
            out["comparisons"].append(_paired(report, rl, search[0]))
    return out


def _targets(report: EvaluationReport, names: list[str], rl: str, ref: str) -> list[dict]:
    found = [_paired(report, rl, ref)]
    for target in (
        "exact-optimal constant",
        "exact-optimal schedule",
        "exact-optimal per-agent",
        "adaptive k* (σ̂)",
        "adaptive k* (local σ̂_i)",
        "adaptive exact-optimal (σ̂)",
        "exact-optimal constant (σ-avg)",
        "exact-optimal schedule (σ-avg)",
    ):
        if target in names:
            found.append(_paired(report, rl, target))
    if "oracle k*(true σ)" in names:
        found.append(_paired(report, rl, "oracle k*(true σ)"))
    return found


def plot_learning_curves(
    sources: dict[str, Path],
    png: Path,
    title: str,
    *,
    step_scale: dict[str, float] | None = None,
    step_label: str = "environment steps (agent-steps for per-agent envs)",
) -> Path | None:
    """Mean and CVaR95 of the evaluation return against environment steps and wall
    time, one line pair per ``learning_curve.csv`` in ``sources`` (missing or empty
    files are skipped; ``None`` if none is left).  A symmetric-log y axis: returns
    of exploding episodes span many decades.  ``step_scale`` multiplies a source's
    steps (e.g. ``N`` for a central learner of ``N`` gains, whose one env step is
    ``N`` agent-steps), so that every curve shares the x axis ``step_label``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {}
    for label, path in sources.items():
        rows = read_learning_curve(path) if Path(path).exists() else {"timesteps": []}
        if len(rows["timesteps"]):
            curves[label] = rows
    if not curves:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 3.6), dpi=100)
    scale = step_scale or {}
    for ax, key, xlabel in (
        (axes[0], "timesteps", step_label),
        (axes[1], "wall_seconds", "wall time (s)"),
    ):
        for label, rows in curves.items():
            x = rows[key] * (scale.get(label, 1.0) if key == "timesteps" else 1.0)
            ax.plot(x, rows["mean"], marker="o", ms=3, label=f"{label} mean")
            ax.plot(x, rows["cvar95"], marker="x", ms=3, label=f"{label} CVaR95")
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel("evaluation return (symlog)")
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=10.0)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def _extra_plots(
    report: EvaluationReport,
    sc: Scenario,
    run_dir: Path,
    out: Path,
    base: list[Policy],
    label: str = "RL",
) -> list[Path]:
    """``learning_curve.png`` (evaluation return against env steps and wall time) and,
    for per-agent scenarios, ``agent_gains.png`` (each policy's time-averaged gain of
    every agent against the exact-optimal per-agent gains)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    sources = {label: run_dir / CURVE_FILE, "CMA-ES": out / "cmaes" / CURVE_FILE}
    kwargs: dict[str, Any] = {}
    if is_multi_agent(sc):
        # CMA-ES and per-agent envs count agent-steps; a central learner env steps.
        kwargs["step_label"] = "agent-steps (env steps x N for a central learner)"
        if label.endswith("(central)"):
            kwargs["step_scale"] = {label: float(sc.num_agents)}
    png = plot_learning_curves(
        sources, out / "learning_curve.png", f"{sc.name}: learning curves", **kwargs
    )
    if png is not None:
        files.append(png)
    if is_multi_agent(sc):
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
        agents = np.arange(sc.num_agents)
        markers = iter("s^vDx+*<>ph" * 3)
        for name, ro in report.rollouts.items():
            g = ro.gains.reshape(ro.gains.shape[0], ro.gains.shape[1], -1)
            if g.shape[-1] != sc.num_agents:
                continue
            per_agent = g.mean(axis=(0, 1))
            if np.allclose(per_agent, per_agent[0]):
                continue  # a common gain (k*, the exact-optimal constant)
            if name.startswith("exact-optimal per-agent"):
                ax.plot(agents, per_agent, "-o", lw=2.5, ms=7, color="black", label=name)
                continue
            # A distinct marker per row, the safety-layer rows dotted: a row that
            # coincides with another (a layer that does not bind) stays visible.
            ls = ":" if name.endswith("safety layer") else "--"
            ax.plot(agents, per_agent, ls, marker=next(markers), ms=5, label=name)
        ax.set_yscale("log")
        ylabel = "gain, mean over steps and episodes"
        label_axes(ax, "agent", ylabel, f"{sc.name}: per-agent gains", title_size=9)
        files.append(save_figure(fig, out / "agent_gains.png"))
        plt.close(fig)
    return files


def format_summary(summary: dict[str, Any]) -> str:
    """Human-readable lines for the paired comparisons."""
    lines = []
    for c in summary["comparisons"]:
        verdict = "better" if c["mean_diff"] > 0 else "worse"
        sig = "significant" if c.get("significant", c["excludes_zero"]) else "not significant"
        boot = (
            f"; paired bootstrap [{c['boot_low']:+.4f}, {c['boot_high']:+.4f}]"
            if "boot_low" in c
            else ""
        )
        lines.append(
            f"{c['policy']} vs {c['against']}: {c['mean_diff']:+.4f} ± {c['ci95']:.4f} "
            f"({100 * c['relative_gap']:+.2f}% ± {100 * c['relative_ci95']:.2f}%{boot}; "
            f"{verdict}, {sig})"
        )
    return "\n".join(lines)
