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
    Heterogeneous ``sigma_ji``; per-agent gains through the ParallelEnv
    (shared-parameter PPO).  Baselines: k* at ``sigma_bar``, the exact-optimal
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
from consensus_env.extensions.episodes import has_open_problem_fields
from consensus_env.extensions.returns import supports_exact_return
from consensus_env.scenarios import Scenario
from training.envs import GAIN_TUNING_ID, NOISY_CONSENSUS_ID, resolve_scenario
from training.evaluate import EvaluationReport, evaluate, mean_ci
from training.rundir import claim_run_folder, path_component, strict_json_dumps
from training.train import TrainConfig, load_checkpoint_model, train

__all__ = ["ALIASES", "CompareResult", "baselines", "compare", "is_multi_agent", "load_rl_policy"]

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


def baselines(sc: Scenario, *, segments: int = 10) -> list[Policy]:
    """The baselines that apply to ``sc`` (see the module docstring)."""
    multi = is_multi_agent(sc)
    out: list[Policy] = [k_star_policy(sc, multi_agent=multi)]
    exact = sc.reward == "ms" and sc.reward_clip is None and not sc.resample_graph
    if sc.sigma_range is not None:
        out.append(oracle_k_star_policy(sc, multi_agent=multi))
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
    return out


def load_rl_policy(
    model_path: Path, vecnormalize_path: Path | None, sc: Scenario, *, name: str = "PPO"
) -> SB3Policy:
    """A trained model (and its VecNormalize statistics) as a policy.

    Model and statistics files are pickles: load only trusted files.
    """
    import pickle

    multi = is_multi_agent(sc)
    model = load_checkpoint_model("ppo", Path(model_path))
    obs_rms, clip, eps = None, 10.0, 1e-8
    meta_path = Path(model_path).parent / "policy.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    if vecnormalize_path is not None and Path(vecnormalize_path).exists():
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
    _check_model_fits(model, sc, multi, int(frame_stack), Path(model_path))
    return SB3Policy(
        model,
        obs_rms=obs_rms,
        clip_obs=clip,
        epsilon=eps,
        multi_agent=multi,
        frame_stack=frame_stack,
        name=name,
    )


def _check_model_fits(model: Any, sc: Scenario, multi: bool, stack: int, path: Path) -> None:
    """Refuse a model whose spaces do not match the scenario's env (a clear error,
    not a broadcast error deep inside the rollout)."""
    if multi:
        from consensus_env.envs.parallel import NoisyConsensusParallelEnv

        env = NoisyConsensusParallelEnv(sc)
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
    overwrite: bool = False,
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
        RL Zoo-format PPO file (default: the bundled one, ``training.hyperparams.default_file``).
    overwrite : bool
        Replace an earlier comparison in ``out_dir/<scenario name>`` (deleted
        first, trained model included); without it a non-empty folder is
        refused (:func:`~training.rundir.claim_run_folder`). The scenario's
        name becomes one path component (:func:`~training.rundir.path_component`).
    """
    sc = _scenario(scenario)
    if budget <= 0:
        raise ValueError(f"budget must be > 0 seconds, found {budget}")
    if episodes < 2:
        raise ValueError(f"episodes must be >= 2 for confidence intervals, found {episodes}")
    out = Path(out_dir) / path_component(sc.name, what="scenario name")
    ident = {"scenario": sc.to_dict(), "budget": budget, "episodes": episodes, "seed": seed}
    with claim_run_folder(out, kind="compare", identity=ident, overwrite=overwrite):
        return _compare_in(
            sc, out, budget, episodes, seed, timesteps, progress_bar, segments, hyperparams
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
) -> CompareResult:
    multi = is_multi_agent(sc)
    t0 = time.perf_counter()
    base = baselines(sc, segments=segments)
    t_base = time.perf_counter() - t0
    cfg = TrainConfig(
        algo="ppo",
        env_id=NOISY_CONSENSUS_ID if multi else GAIN_TUNING_ID,
        scenario=sc.to_dict(),
        out_dir=out / "train",
        # The wall-time budget ends training unless a step cap is given.
        total_timesteps=timesteps or 10**9,
        budget_seconds=budget,
        seed=seed,
        eval_every=50_000,
        eval_episodes=256,
        checkpoint_every=10**12,
        progress_bar=progress_bar,
        hyperparams=hyperparams,
    )
    t1 = time.perf_counter()
    res = train(cfg)
    t_train = time.perf_counter() - t1
    model_path = res.best_model_path or res.model_path
    rl = load_rl_policy(model_path, res.vecnormalize_path, sc, name="PPO")
    policies = [*base, rl]

    t2 = time.perf_counter()
    report = evaluate(
        policies,
        sc,
        episodes=episodes,
        seed=EVAL_SEED,
        reference=base[0].name,
        multi_agent=multi,
        exact_return=lambda p: policy_expected_return(sc, p),
    )
    t_eval = time.perf_counter() - t2
    files = report.write(out)
    summary = _summary(report, sc, res, rl.name)
    summary.update(
        {
            "timings_seconds": {
                "baselines": t_base,
                "training": t_train,
                "evaluation": t_eval,
            },
            "train_timesteps": res.timesteps,
            # Relative to the results folder, so the folder can move (and be
            # committed) without naming the machine that wrote it.
            "model": _relative(model_path, out),
            "files": [_relative(f, out) for f in files],
        }
    )
    (out / "summary.json").write_text(strict_json_dumps(summary, indent=2))
    return CompareResult(report=report, summary=summary, out_dir=out)


def _relative(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` (POSIX separators)."""
    return Path(os.path.relpath(Path(path).resolve(), Path(root).resolve())).as_posix()


def _paired(report: EvaluationReport, a: str, b: str) -> dict[str, float]:
    ra, rb = report.rollouts[a].returns, report.rollouts[b].returns
    diff, ci = mean_ci(ra - rb)
    ref = float(np.mean(rb))
    return {
        "policy": a,
        "against": b,
        "mean_diff": diff,
        "ci95": ci,
        "relative_gap": diff / abs(ref) if ref else float("nan"),
        "relative_ci95": ci / abs(ref) if ref else float("nan"),
        "excludes_zero": bool(abs(diff) > ci),
    }


def _summary(report: EvaluationReport, sc: Scenario, res: Any, rl: str) -> dict[str, Any]:
    names = list(report.rollouts)
    ref = report.reference
    out: dict[str, Any] = {
        "scenario": sc.name,
        "episodes": report.episodes,
        "reference": ref,
        "comparisons": [_paired(report, rl, ref)],
    }
    for target in ("exact-optimal constant", "exact-optimal schedule", "exact-optimal per-agent"):
        if target in names:
            out["comparisons"].append(_paired(report, rl, target))
    if "oracle k*(true σ)" in names:
        out["comparisons"].append(_paired(report, rl, "oracle k*(true σ)"))
    return out


def format_summary(summary: dict[str, Any]) -> str:
    """Human-readable lines for the paired comparisons."""
    lines = []
    for c in summary["comparisons"]:
        verdict = "better" if c["mean_diff"] > 0 else "worse"
        sig = "significant" if c["excludes_zero"] else "not significant"
        lines.append(
            f"{c['policy']} vs {c['against']}: {c['mean_diff']:+.4f} ± {c['ci95']:.4f} "
            f"({100 * c['relative_gap']:+.2f}% ± {100 * c['relative_ci95']:.2f}%; "
            f"{verdict}, {sig})"
        )
    return "\n".join(lines)
