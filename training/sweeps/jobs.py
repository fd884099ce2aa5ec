"""The jobs a sweep runs: one function per run kind, and the task wrapper around them.

:func:`execute_run` is what a Ray task (or the serial executor) calls.  It
runs the job in a fresh temporary folder, never raises, and returns a
:class:`RunOutcome`: the metrics, the status (``"ok"`` or ``"failed"``, with
the error message and traceback), and the bytes of every file the job
wrote.  The driver writes those files into ``<out>/<run_id>/`` -- so the
workers need no shared file system with the driver, which is what makes
``--address`` work on a cluster whose nodes do not share a disk.

Metrics are flat mappings of scalars (numbers, strings, booleans, ``None``).
"""

from __future__ import annotations

import os
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["JOBS", "RunOutcome", "execute_run", "job_montecarlo", "job_train_eval", "job_verify"]

#: Files larger than this are not sent back to the driver (listed in ``skipped_files``).
MAX_FILE_BYTES = 64 * 1024 * 1024


@dataclass
class RunOutcome:
    """What one run sends back to the driver.

    Attributes
    ----------
    run_id : str
        The run.
    status : {"ok", "failed"}
        Whether the job returned.
    metrics : dict
        Scalars (empty when failed).
    error : str or None
        ``"<ExceptionType>: <message>"`` when failed.
    traceback : str or None
        The formatted traceback when failed.
    files : dict of str -> bytes
        Files written by the job, by path relative to the run folder.
    wall_seconds : float
        Wall time of the job in the worker.
    cpu_seconds : float
        CPU time of the worker process during the job (``time.process_time``).
    host : str
        Node that ran it.
    """

    run_id: str
    status: str
    metrics: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    traceback: str | None = None
    files: dict[str, bytes] = field(default_factory=dict)
    wall_seconds: float = 0.0
    cpu_seconds: float = 0.0
    host: str = ""
    skipped_files: list[str] = field(default_factory=list)


def _scenario(spec: Any, sigma: float | None) -> Any:
    from training.env_factory import resolve_scenario

    sc = resolve_scenario(spec)
    return sc if sigma is None else sc.replace(sigma=float(sigma))


def job_montecarlo(params: dict[str, Any], out: Path) -> dict[str, Any]:
    """Monte Carlo of the closed loop (:func:`consensus_env.sim.dynamics.simulate`).

    Parameters
    ----------
    params : dict
        ``scenario``, ``sigma``, ``gain``, ``paths``, ``horizon``, ``dt``, ``seed``.
    out : Path
        Run folder: ``disagreement.png`` is written there.

    Returns
    -------
    dict
        ``k_star``, ``gain``, ``gain_over_k_star``, ``sigma_bar``, ``lambda2``,
        ``msd_final_relative`` (``E||delta(T)||^2 / E||delta(0)||^2``),
        ``msd_log_slope`` (least-squares slope of its log: the m.s. rate),
        ``drift_ms_final``, ``diverged_fraction``, ``sim_seconds``.
    """
    from training.simulate import monte_carlo_summary, plot_disagreement

    sc = _scenario(params["scenario"], params["sigma"])
    summary, res = monte_carlo_summary(
        sc,
        params["gain"],
        paths=int(params["paths"]),
        horizon=float(params["horizon"]),
        dt=float(params["dt"]),
        seed=int(params["seed"]),
    )
    plot_disagreement(res, summary, out / "disagreement.png")
    summary["sim_seconds"] = summary.pop("wall_seconds")
    return summary


def job_train_eval(params: dict[str, Any], out: Path) -> dict[str, Any]:
    """Train with :func:`training.learners.sb3.train`, then evaluate against k*.

    The trained policy (``best_model.zip`` when the EvalCallback kept one,
    else ``model.zip``) and the baselines run on the same
    common-random-number episodes (seeds ``evaluation.seed + j``, far from
    the training seeds); the paired difference of returns against k* is the
    headline metric.

    Parameters
    ----------
    params : dict
        TrainConfig fields, ``sigma`` and ``evaluation`` (see
        :mod:`training.sweeps.spec`).
    out : Path
        Run folder: ``train/`` (model, TensorBoard logs) and ``eval/``
        (``table.md``, ``results.csv/json``, plots).

    Returns
    -------
    dict
        ``rl_mean_return``, ``rl_return_ci``, ``k_star_mean_return``,
        ``paired_diff`` and ``paired_ci`` (RL minus k*), ``rl_better``
        (the CI excludes zero and the difference is positive),
        ``rl_diverged_fraction``, ``rl_mean_gain``, ``train_timesteps``,
        ``train_seconds``, ``eval_seconds``.
    """
    from agents.baselines import k_star_policy, policy_expected_return
    from training.compare.run import baselines, is_multi_agent, load_rl_policy
    from training.env_factory import GAIN_TUNING_ID, NOISY_CONSENSUS_ID
    from training.evaluate import evaluate
    from training.learners.sb3 import train
    from training.learners.sb3_policy import vecnormalize_for

    sc = _scenario(params["scenario"], params["sigma"])
    multi = is_multi_agent(sc)
    env_id = params["env_id"] or (NOISY_CONSENSUS_ID if multi else GAIN_TUNING_ID)
    ev = params["evaluation"]
    cfg = _train_config(params, sc, env_id, out / "train")
    if params["algo"] != "ppo":
        raise ValueError(
            f"train_eval evaluates PPO models only (load_rl_policy); found algo {params['algo']!r}"
        )
    res = train(cfg)
    model_path = res.best_model_path or res.model_path
    stats = vecnormalize_for(model_path, res.vecnormalize_path)
    rl = load_rl_policy(model_path, stats, sc, name="RL")
    base = baselines(sc) if ev["baselines"] == "all" else [k_star_policy(sc, multi_agent=multi)]

    t0 = time.perf_counter()
    report = evaluate(
        [*base, rl],
        sc,
        episodes=int(ev["episodes"]),
        seed=int(ev["seed"]),
        epsilon=float(ev["epsilon"]),
        reference=base[0].name,
        multi_agent=multi,
        exact_return=lambda p: policy_expected_return(sc, p),
    )
    t_eval = time.perf_counter() - t0
    report.write(out / "eval")
    metrics = _train_eval_metrics(report.rows, base[0].name, res, t_eval)
    return {"scenario": sc.name, "env_id": env_id, **metrics}


def _train_config(params: dict[str, Any], sc: Any, env_id: str, out: Path) -> Any:
    """The :class:`~training.learners.sb3.TrainConfig` of a train_eval run's parameters."""
    from training.learners.sb3 import TrainConfig

    return TrainConfig(
        algo=params["algo"],
        env_id=env_id,
        scenario=sc.to_dict(),
        out_dir=out,
        total_timesteps=params["total_timesteps"],
        budget_seconds=params["budget_seconds"],
        seed=params["seed"],
        hyperparams=None if params["hyperparams"] is None else Path(params["hyperparams"]),
        n_envs=params["n_envs"],
        checkpoint_every=params["checkpoint_every"],
        eval_every=params["eval_every"],
        eval_episodes=params["eval_episodes"],
        progress_bar=False,
    )


def _train_eval_metrics(
    table: list[dict[str, Any]], ref: str, res: Any, t_eval: float
) -> dict[str, Any]:
    """The RL row against the reference ``ref`` (k*) and every other baseline."""
    rows = {r["policy"]: r for r in table}
    rl_row, ref_row = rows["RL"], rows[ref]
    metrics = {
        "rl_mean_return": rl_row["mean_return"],
        "rl_return_ci": rl_row["return_ci"],
        "k_star_mean_return": ref_row["mean_return"],
        "paired_diff": rl_row["paired_diff"],
        "paired_ci": rl_row["paired_ci"],
        "rl_better": bool(rl_row["paired_diff"] > rl_row["paired_ci"]),
        "rl_diverged_fraction": rl_row["diverged_fraction"],
        "rl_mean_gain": rl_row["mean_gain"],
        "k_star_exact_return": ref_row["exact_return"],
        "train_timesteps": res.timesteps,
        "train_seconds": res.wall_seconds,
        "eval_seconds": t_eval,
    }
    for name, row in rows.items():
        if name not in ("RL", ref):
            metrics[f"diff_vs_{_key(name)}"] = rl_row["mean_return"] - row["mean_return"]
    return metrics


def _key(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_").lower()


def job_verify(params: dict[str, Any], out: Path) -> dict[str, Any]:
    """The verification suite (:func:`consensus_env.verify.run_verification`).

    Returns
    -------
    dict
        ``checks``, ``holds``, ``holds_but_loose``, ``fails``, ``verify_seconds``.
    """
    from consensus_env.verify import run_verification

    report = run_verification(out / "verify", quick=bool(params["quick"]), seed=params["seed"])
    counts = report.counts()
    return {
        "checks": len(report.checks),
        "holds": counts["holds"],
        "holds_but_loose": counts["holds but loose"],
        "fails": counts["fails"],
        "verify_seconds": report.elapsed,
    }


#: Job function per run kind.
JOBS: dict[str, Callable[[dict[str, Any], Path], dict[str, Any]]] = {
    "montecarlo": job_montecarlo,
    "train_eval": job_train_eval,
    "verify": job_verify,
}


def _collect(root: Path) -> tuple[dict[str, bytes], list[str]]:
    files, skipped = {}, []
    for path in sorted(root.rglob("*")):
        if path.is_file():
            rel = path.relative_to(root).as_posix()
            if path.stat().st_size > MAX_FILE_BYTES:
                skipped.append(rel)
            else:
                files[rel] = path.read_bytes()
    return files, skipped


def execute_run(run_id: str, kind: str, params: dict[str, Any]) -> RunOutcome:
    """Run one job in a temporary folder; never raises (failures are outcomes).

    Parameters
    ----------
    run_id : str
        Id of the run (reported back).
    kind : str
        Key of :data:`JOBS`.
    params : dict
        Parameters of the job.

    Returns
    -------
    RunOutcome
    """
    import platform

    t0, c0 = time.perf_counter(), time.process_time()
    host = f"{platform.node()}:{os.getpid()}"
    with tempfile.TemporaryDirectory(prefix=f"sweep-{run_id[:20]}-") as tmp:
        root = Path(tmp)
        try:
            metrics = JOBS[kind](params, root)
            status, error, tb = "ok", None, None
        except Exception as exc:  # every failure is recorded; the sweep goes on
            metrics = {}
            status = "failed"
            error = f"{type(exc).__name__}: {exc}"
            tb = traceback.format_exc()
        files, skipped = _collect(root)
    clean = {k: _scalar(v) for k, v in metrics.items()}
    return RunOutcome(
        run_id=run_id,
        status=status,
        metrics=clean,
        error=error,
        traceback=tb,
        files=files,
        wall_seconds=time.perf_counter() - t0,
        cpu_seconds=time.process_time() - c0,
        host=host,
        skipped_files=skipped,
    )


def _scalar(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)
