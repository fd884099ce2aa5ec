"""The Ray Tune side of :mod:`training.sweeps.run`: the trainable, its resources,
the progress callback and the Tuner (fresh, or restored for ``--resume``).

Imported only when Ray is installed (``pip install -e ".[ray]"``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ray import tune

from training.outputs import record_output
from training.run_manifest import RAY_TUNE_FILES
from training.sweeps.records import (
    METRICS,
    TUNE_KEY,
    experiments,
    load_metrics,
    record_run,
    sweep_progress,
)
from training.sweeps.session import SweepOptions, quiet_tune, start_ray
from training.sweeps.spec import Run, SweepSpec

__all__ = ["RunFailed", "progress_callback", "tune_execute"]


class RunFailed(RuntimeError):
    """A run's job raised: the trial errors, so Tune's FailureConfig applies."""


def _tune_report(rec: dict[str, Any]) -> dict[str, Any]:
    """The flat result a trial reports to Tune: its metrics plus ``sweep_*`` keys."""
    report = {k: v for k, v in rec["metrics"].items() if not k.startswith(TUNE_KEY)}
    report.update(
        {
            f"{TUNE_KEY}run_id": rec["run_id"],
            f"{TUNE_KEY}status": rec["status"],
            f"{TUNE_KEY}attempt": rec["attempt"],
            f"{TUNE_KEY}wall_seconds": rec["wall_seconds"],
        }
    )
    return report


def _tune_trainable(config: dict[str, Any]) -> None:
    """One trial: one run (grid) or one sampled grid point (search)."""
    out = Path(config["out"])
    if "point" in config:
        spec = SweepSpec(name=config["name"], runs=(), source=config["source"])
        run = spec.point_run(config["point"])
        done = load_metrics(out / run.run_id)
        # A search may sample a point twice: the runs are deterministic, so a
        # complete record of the same parameters is the answer.
        if done is not None and done["status"] == "ok" and done["params"] == run.params:
            tune.report(_tune_report(done))
            return
    else:
        run = Run.from_dict(config["run"])
    rec = record_run(run, out, Path(config["cwd"]))
    tune.report(_tune_report(rec))
    if rec["status"] != "ok":
        raise RunFailed(f"run {run.run_id} failed: {rec['error']}")


def _raise_unknown_metric(exc: BaseException, metric: str | None, out: Path) -> None:
    """Tune stops a search whose ``metric`` no trial reports with a ``TuneError`` that
    holds the whole result dict; say instead which metrics the runs do report."""
    text = str(exc)
    cause = exc.__cause__ or exc.__context__
    while cause is not None:
        text += str(cause)
        cause = cause.__cause__ or cause.__context__
    if "did not include the specified metric" not in text:
        return
    reported: set[str] = set()
    for path in Path(out).glob(f"*/{METRICS}"):
        rec = load_metrics(path.parent)
        if rec is not None:
            reported |= {k for k, v in rec["metrics"].items() if isinstance(v, int | float)}
    raise ValueError(
        f"--metric {metric!r} is not a metric of the sampled runs; they report "
        f"{sorted(reported) or 'none (no run completed)'}"
    ) from None


def _resources(config: dict[str, Any]) -> dict[str, float]:
    if "point" in config:
        spec = SweepSpec(name=config["name"], runs=(), source=config["source"])
        run = spec.point_run(config["point"])
    else:
        run = Run.from_dict(config["run"])
    return {"cpu": run.num_cpus, "gpu": run.num_gpus}


def _trial_name(trial: Any) -> str:
    cfg = trial.config
    rid = cfg["run"]["run_id"] if "run" in cfg else "point"
    return f"{rid[:80]}_{trial.trial_id}"


def progress_callback(total: int, initial: int, enabled: bool) -> Any:
    """A Tune callback ticking the sweep's bar (Tune saves it with the experiment)."""
    return SweepProgress(total, initial, enabled)


class SweepProgress(tune.Callback):
    """Ticks the sweep's progress bar (stderr) as trials end.

    Tune saves its callbacks with the experiment; the bar itself is not
    saved, a restored experiment draws a new one.
    """

    def __init__(self, total: int, initial: int, enabled: bool) -> None:
        self.total, self.initial, self.enabled = total, initial, enabled
        self.bar: Any = None
        self.failed = 0

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "bar": None}

    def _tick(self, failed: bool) -> None:
        if self.bar is None:
            self.bar = sweep_progress(self.total, self.initial, self.enabled)
        self.failed += int(failed)
        self.bar.update(1)
        self.bar.set_postfix(failed=self.failed, refresh=False)

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._tick(False)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._tick(True)

    def on_experiment_end(self, trials: list, **info: Any) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _tuner(
    name: str, out: Path, param_space: dict[str, Any], opts: SweepOptions, progress: Any
) -> Any:
    tune_config: dict[str, Any] = {
        "trial_name_creator": _trial_name,
        "trial_dirname_creator": _trial_name,
        # A finished trial's worker takes the next trial of the same resources:
        # each worker imports numpy, scipy, torch and this package once.
        "reuse_actors": True,
    }
    if opts.search == "optuna":
        from ray.tune.search.optuna import OptunaSearch

        tune_config.update(
            search_alg=OptunaSearch(metric=opts.metric, mode=opts.mode, seed=opts.seed),
            num_samples=opts.num_samples,
            metric=opts.metric,
            mode=opts.mode,
        )
    return tune.Tuner(
        tune.with_resources(_tune_trainable, _resources),
        param_space=param_space,
        tune_config=tune.TuneConfig(**tune_config),
        run_config=tune.RunConfig(
            name=name,
            storage_path=str(out.resolve()),
            failure_config=tune.FailureConfig(max_failures=opts.max_failures),
            callbacks=[progress],
            verbose=0,
        ),
    )


def _ran(out: Path, run: Run, before: dict[str, int | None]) -> bool:
    """Whether ``run`` got a new record since the attempts ``before`` were read."""
    rec = load_metrics(out / run.run_id)
    return rec is not None and rec.get("attempt") != before.get(run.run_id)


def tune_execute(
    spec: SweepSpec,
    pending: list[Run],
    out: Path,
    before: dict[str, int | None],
    opts: SweepOptions,
    progress: Any,
) -> Any:
    """Run ``pending`` (or the search) on Ray Tune; return the last ResultGrid.

    With ``opts.resume``, the latest Tune experiment under ``out`` is restored
    first (``Tuner.restore``, errored trials restarted); ``before`` holds the
    runs' attempts found at the start, to tell which runs it ran; ``progress``
    is the Tune callback of the sweep's bar.
    """
    import ray

    from training.sweep_resources import check_cluster_fits, cluster_nodes

    started = start_ray(opts.address, opts.num_cpus)
    try:  # a request no node can satisfy would be queued forever
        check_cluster_fits(spec.runs if opts.search != "grid" else pending, cluster_nodes())
        with quiet_tune():
            previous = experiments(out)
            grid, pending = _restore(previous, out, pending, before, opts)
            if grid is not None and (opts.search != "grid" or not pending):
                return grid
            name = "tune" if not previous else f"tune-{len(previous) + 1}"
            return _new_experiment(name, spec, pending, out, opts, progress, grid)
    finally:
        if started:
            ray.shutdown()


def _restore(
    previous: list[Path],
    out: Path,
    pending: list[Run],
    before: dict[str, int | None],
    opts: SweepOptions,
) -> tuple[Any, list[Run]]:
    """With ``opts.resume``: the ResultGrid of the restored last experiment of
    ``previous`` (errored trials restarted) and the pending runs it did not run
    again; else ``(None, pending)``."""
    if not (opts.resume and previous and tune.Tuner.can_restore(str(previous[-1].resolve()))):
        return None, pending
    tuner = tune.Tuner.restore(
        str(previous[-1].resolve()),
        trainable=tune.with_resources(_tune_trainable, _resources),
        restart_errored=True,
    )
    grid = tuner.fit()
    # Runs the restored experiment did not run again (not in it, or whose
    # folder was removed after it finished) go to a new experiment.
    return grid, [r for r in pending if not _ran(out, r, before)]


def _new_experiment(
    name: str,
    spec: SweepSpec,
    pending: list[Run],
    out: Path,
    opts: SweepOptions,
    progress: Any,
    grid: Any,
) -> Any:
    """Run ``pending`` (or the search) as the new Tune experiment ``name`` under
    ``out``; ``grid`` (the restored experiment's results) when nothing is left to run."""
    common = {"out": str(out.resolve()), "cwd": os.getcwd()}
    if opts.search == "grid":
        if not pending:
            return grid
        space = {**common, "run": tune.grid_search([r.to_dict() for r in pending])}
    else:
        space = {
            **common,
            "name": spec.name,
            "source": spec.source,
            "point": {k: tune.choice(v) for k, v in spec.grid.items()},
        }
    # Ray's experiment folder, listed before Ray writes it (``--overwrite`` deletes
    # Ray's files there and keeps any other file).
    record_output(out / name, is_dir=True, patterns=RAY_TUNE_FILES)
    try:
        return _tuner(name, out, space, opts, progress).fit()
    except tune.TuneError as exc:
        _raise_unknown_metric(exc, opts.metric, out)
        raise
