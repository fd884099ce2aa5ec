"""``consensus-env sweep``: grids of train/evaluate, Monte Carlo and verification runs on Ray Tune.

A sweep file (YAML, see :mod:`training.sweeps.spec`) expands into runs with
deterministic ids.  :func:`run_sweep` hands the runs that are not yet
complete to :class:`ray.tune.Tuner` -- one trial per run, the runs as a
``tune.grid_search`` over their parameters, each trial with its declared
``num_cpus`` / ``num_gpus`` (``tune.with_resources``) -- so scheduling,
cluster placement, retries (``--max-failures``: Tune's ``FailureConfig``),
experiment state and ``--resume`` (``Tuner.restore``, failed trials
restarted) are Ray Tune's.  ``--search optuna`` samples the grid with
``OptunaSearch`` (the grid's lists become ``tune.choice`` spaces) instead of
running all of it, for ``--num-samples`` trials, optimising ``--metric`` in
``--mode``; the trials' table is ``ResultGrid.get_dataframe``
(``search.csv``).

What Tune lacks and this module keeps:

* the safe YAML schema and the run kinds (:mod:`training.sweeps.spec`,
  :mod:`training.sweeps.jobs`);
* a results folder a person reads: each trial writes
  ``<out>/<run_id>/`` (the job's files, ``traceback.txt`` on failure) and
  ``<out>/<run_id>/metrics.json`` *last*, atomically -- a folder with a
  complete ``metrics.json`` is a complete run, whatever happens to the
  driver; the driver writes ``<out>/results.csv``, ``<out>/results.md`` and
  ``<out>/plots/<metric>.png`` (one per numeric metric that varies).
  Tune's own experiment (state, per-trial logs) is under ``<out>/tune*/``.

``--resume`` restores the Tune experiment (finished trials are kept, failed
ones restarted, interrupted ones run again) and then runs, in a new Tune
experiment, any run whose ``metrics.json`` is still missing or incomplete
(a deleted folder, a changed sweep file); complete runs are never touched.
As with Ray Tune's ``storage_path``, a multi-node cluster (``--address``)
needs ``--out`` on storage that every node sees.

The results folder is claimed like every run folder
(:func:`training.rundir.claim_run_folder`, kind ``"sweep"``): a non-empty
folder needs ``--resume`` (same sweep ``name``, ``search``, ``metric`` and
``mode``) or ``--overwrite``, and the driver holds the folder's lock until it
has written the tables and plots, so a second sweep into the same folder --
concurrent, or a later one without ``--resume`` -- is refused instead of
mixing its runs and tables with the first one's.

``executor="serial"`` runs the same jobs in this process without Ray (for
debugging and as the benchmark's anchor).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from training.outputs import atomic_save, atomic_write_text, record_output
from training.rundir import claim_run_folder, path_component
from training.sweeps.records import (
    METRICS,
    TUNE_KEY,
    atomic_write,
    experiments,
    list_run_files,
    load_metrics,
    record_run,
    sweep_progress,
)
from training.sweeps.session import SEARCHES, SweepOptions
from training.sweeps.spec import Run, SweepSpec, load_sweep

__all__ = [
    "RAY_INSTALL_HINT",
    "SEARCHES",
    "SweepResult",
    "aggregate",
    "experiments",
    "load_metrics",
    "plot_metrics",
    "record_run",
    "require_ray",
    "run_sweep",
]

RAY_INSTALL_HINT = (
    "the sweep command runs on Ray Tune, which is not installed; install the optional extra "
    'with\n    pip install -e ".[ray]"\n(or pip install "consensus-env[ray]")'
)

#: Columns of every row of the aggregated table, before params and metrics.
BASE_COLUMNS = ("run_id", "kind", "status", "attempt", "wall_seconds", "error")


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    out_dir : Path
        Results folder.
    records : dict of str -> dict
        ``metrics.json`` content per run id, in sweep order.
    executed, skipped, failed : list of str
        Run ids run now, skipped as complete (``--resume``), and failed.
    wall_seconds : float
        Wall time of the driver.
    plot_seconds : float
        Of which drawing the plots at the end.
    best : dict, optional
        With a search: the best trial's run id, metric value and point.
    tune_results : ray.tune.ResultGrid, optional
        The trials of the last Tune experiment this call ran (``None`` with
        the serial executor or when nothing ran).
    """

    out_dir: Path
    records: dict[str, dict[str, Any]] = field(default_factory=dict)
    executed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    wall_seconds: float = 0.0
    plot_seconds: float = 0.0
    best: dict[str, Any] | None = None
    tune_results: Any = None


def require_ray() -> Any:
    """Import Ray Tune or raise :class:`ImportError` with the install command."""
    try:
        import ray
        from ray import tune  # noqa: F401
    except ImportError as exc:
        raise ImportError(RAY_INSTALL_HINT) from exc
    return ray


# --------------------------------------------------------------- tables
def _flat_row(rec: dict[str, Any]) -> dict[str, Any]:
    row = {k: rec.get(k) for k in BASE_COLUMNS}
    row.update({f"param.{k}": v for k, v in rec.get("label", {}).items()})
    row.update(rec.get("metrics", {}))
    return row


def aggregate(records: Iterable[dict[str, Any]], out: Path) -> tuple[Path, Path]:
    """Write ``results.csv`` (every column) and ``results.md`` (one table) of ``records``.

    Returns
    -------
    (Path, Path)
        The CSV and markdown files.
    """
    rows = [_flat_row(r) for r in records]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    csv_path, md_path = out / "results.csv", out / "results.md"
    tmp = csv_path.with_name(".results.csv.tmp")
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, csv_path)
    record_output(csv_path)
    n_ok = sum(r.get("status") == "ok" for r in rows)
    head = (
        f"# Sweep results\n\n{len(rows)} runs: {n_ok} ok, {len(rows) - n_ok} failed. "
        "Columns `param.*` are the parameters that vary across the sweep; full parameters "
        "are in each run's `metrics.json`.\n\n"
    )
    md_cols = [c for c in columns if c != "error"] + ["error"]
    lines = [
        "| " + " | ".join(md_cols) + " |",
        "|" + "---|" * len(md_cols),
        *("| " + " | ".join(_cell(row.get(c), c) for c in md_cols) + " |" for row in rows),
    ]
    atomic_write(md_path, head + "\n".join(lines) + "\n")
    return csv_path, md_path


def _cell(value: Any, column: str) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}"
    text = str(value).replace("|", "\\|").replace("\n", " ")
    return text[:80] + "…" if column == "error" and len(text) > 80 else text


def _numeric_metrics(records: list[dict[str, Any]]) -> list[str]:
    """Numeric metrics worth a chart: those that take more than one value, or
    that only one run reports.  A metric that is the same in several runs (a
    parameter echoed back, such as ``lambda2`` of a fixed graph) is left out."""
    values: dict[str, list[float]] = {}
    for rec in records:
        if rec.get("status") != "ok":
            continue
        for key, value in rec.get("metrics", {}).items():
            if isinstance(value, int | float) and not isinstance(value, bool):
                values.setdefault(key, []).append(float(value))
    return [
        n for n, v in values.items() if not n.endswith("_ci") and (len(v) == 1 or len(set(v)) > 1)
    ]


def plot_metrics(records: list[dict[str, Any]], out: Path) -> list[Path]:
    """One PNG per numeric metric that varies: its value in every ok run
    (error bar: ``<metric>_ci``).

    The x axis lists the runs by their varying parameters; runs of other
    kinds or that lack the metric are left out of that plot.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    plots = out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in _numeric_metrics(records):
        xs, ys, errs = [], [], []
        for rec in records:
            m = rec.get("metrics", {})
            if rec.get("status") != "ok" or not isinstance(m.get(name), int | float):
                continue
            label = ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in rec["label"].items())
            label = label or rec["run_id"]
            xs.append(label if len(label) <= 40 else label[:39] + "…")
            ys.append(float(m[name]))
            ci = m.get(f"{name}_ci", m.get(f"{name.removesuffix('_mean_return')}_return_ci"))
            errs.append(float(ci) if isinstance(ci, int | float) and math.isfinite(ci) else 0.0)
        fig = Figure(figsize=(max(6.4, 0.5 * len(xs) + 2), 4.0), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        ax.errorbar(range(len(xs)), ys, yerr=errs, fmt="o", capsize=3)
        ax.set_xticks(range(len(xs)))
        ax.set_xticklabels(xs, rotation=45, ha="right", fontsize=7)
        ax.set_ylabel(name)
        ax.set_title(f"{name} across the sweep", fontsize=9)
        ax.grid(alpha=0.3)
        path = plots / f"{''.join(c if c.isalnum() or c in '._-' else '_' for c in name)}.png"
        atomic_save(path, lambda tmp, fig=fig: fig.savefig(tmp, bbox_inches="tight"))
        paths.append(path)
    return paths


# ----------------------------------------------------------------- driver
def run_sweep(
    spec: SweepSpec | str | Path,
    out_dir: Path | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    address: str | None = None,
    num_cpus: int | None = None,
    executor: str = "ray",
    progress: bool = True,
    max_failures: int = 0,
    search: str = "grid",
    metric: str | None = None,
    mode: str | None = None,
    num_samples: int = 8,
    seed: int = 0,
) -> SweepResult:
    """Run a sweep; see the module docstring.

    Parameters
    ----------
    spec : SweepSpec or path
        Parsed sweep or a YAML sweep file.
    out_dir : path, optional
        Results folder (default ``results/sweeps/<name>``, one path component).
    resume : bool
        Continue the sweep in ``out_dir`` (its ``run.json`` must name the same
        sweep ``name``, ``search``, ``metric`` and ``mode``): restore the Tune
        experiment, skip runs whose ``metrics.json`` is complete with ``status:
        ok``, retry failed ones, run those added to the file since.
    overwrite : bool
        Delete the earlier sweep in ``out_dir`` first (:func:`~training.rundir.claim_run_folder`).
    address, num_cpus : str, int, optional
        Ray cluster address; default: a local instance of ``num_cpus`` CPUs (default all).
    executor : {"ray", "serial"}
        Ray Tune trials, or one run after the other in this process.
    progress, max_failures : bool, int
        Show a progress bar (stderr); times Tune retries a failed trial.
    search : {"grid", "optuna"}
        The whole grid (and explicit runs), or ``OptunaSearch`` over the grid.
    metric, mode, num_samples, seed : str, str, int, int
        With a search: the metric to optimise, ``"min"`` or ``"max"``, the
        number of trials and the sampler's seed.

    Raises
    ------
    ImportError
        ``executor="ray"`` without Ray Tune installed (the message says how).
    ValueError
        Invalid sweep file, executor or search options.
    training.rundir.RunFolderError
        (a ``ValueError``) ``out_dir`` not empty without ``resume`` or
        ``overwrite``, holding another sweep, or in use (its lock is held).
    FileNotFoundError
        ``resume`` with no sweep in ``out_dir``.
    """
    t0 = time.perf_counter()
    opts = SweepOptions(
        executor=executor,
        resume=resume,
        address=address,
        num_cpus=num_cpus,
        progress=progress,
        max_failures=max_failures,
        search=search,
        metric=metric,
        mode=mode,
        num_samples=num_samples,
        seed=seed,
    )
    spec = _checked(spec, opts)
    if out_dir is not None:
        out = Path(out_dir)
    else:  # the name comes from a file: one path component, never a path
        out = Path("results/sweeps") / path_component(spec.name, what="sweep name")
    # One sweep per folder, one writer at a time: the run-folder claim and lock of
    # training.rundir (a second sweep into `out`, concurrent or not, is refused).
    ident = {"name": spec.name, "search": search, "metric": metric, "mode": mode}
    with claim_run_folder(out, kind="sweep", identity=ident, resume=resume, overwrite=overwrite):
        return _run(spec, out, opts, t0)


def _checked(spec: SweepSpec | str | Path, opts: SweepOptions) -> SweepSpec:
    """The parsed sweep, once every option is checked and Ray's cluster answers
    (before the folder is claimed: nothing is written for bad options)."""
    opts.check()
    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    if opts.search != "grid":
        opts.check_search(spec)
    if opts.executor == "ray":
        require_ray()
        from training.sweep_resources import check_address

        check_address(opts.address)
    return spec


def _run(spec: SweepSpec, out: Path, opts: SweepOptions, t0: float) -> SweepResult:
    """Run the sweep in its claimed folder ``out``; tables and plots at the end."""
    grid_search = opts.search == "grid"
    runs = list(spec.runs) if grid_search else []
    if grid_search:
        previous = {run.run_id: load_metrics(out / run.run_id) for run in runs}
    else:  # the points sampled so far
        previous = {p.parent.name: load_metrics(p.parent) for p in out.glob(f"*/{METRICS}")}
    atomic_write(
        out / "sweep.json",
        json.dumps(
            {"name": spec.name, "search": opts.search, "runs": [r.to_dict() for r in spec.runs]},
            indent=2,
        ),
    )
    for run in runs:  # listed before any trial (a Ray worker, too) writes into them
        record_output(out / run.run_id, is_dir=True)
    result = SweepResult(out_dir=out)
    pending = []
    for run in runs:
        rec = previous[run.run_id]
        if opts.resume and rec is not None and rec["status"] == "ok":
            result.skipped.append(run.run_id)
        else:
            pending.append(run)
    before = {i: (previous[i] or {}).get("attempt") for i in previous}
    total = len(runs) if grid_search else opts.num_samples
    grid = None
    try:
        grid = _execute(spec, pending, out, before, opts, total, len(result.skipped))
    finally:
        _collect_records(result, runs, out, before, opts.search)
        records = list(result.records.values())
        if records:
            aggregate(records, out)
            t_plot = time.perf_counter()
            plot_metrics(records, out)
            result.plot_seconds = time.perf_counter() - t_plot
        result.wall_seconds = time.perf_counter() - t0
    result.tune_results = grid
    if not grid_search and grid is not None:
        result.best = _write_search(grid, out, opts.metric, opts.mode)
    return result


def _execute(
    spec: SweepSpec,
    pending: list[Run],
    out: Path,
    before: dict[str, int | None],
    opts: SweepOptions,
    total: int,
    skipped: int,
) -> Any:
    """Run ``pending`` in this process, or on Ray Tune (the ResultGrid; None: serial)."""
    if opts.executor == "serial":
        bar = sweep_progress(total, skipped, opts.progress)
        try:
            for run in pending:
                rec = record_run(run, out)
                bar.update(1)
                bar.set_postfix(failed=int(rec["status"] != "ok"), refresh=False)
        finally:
            bar.close()
        return None
    if not pending and opts.search == "grid":
        return None
    from training.sweeps.tune import progress_callback, tune_execute

    bar = progress_callback(total, skipped, opts.progress)
    return tune_execute(spec, pending, out, before, opts, bar)


def _collect_records(
    result: SweepResult,
    runs: list[Run],
    out: Path,
    before: dict[str, int | None],
    search: str,
) -> None:
    """Read the runs' records back from their folders (the trials wrote them).

    A run was executed by this call when its record is new or its ``attempt``
    changed (``before``: the attempts found at the start)."""
    if search == "grid":
        ids = [r.run_id for r in runs]
    else:  # the sampled points: every run folder of this results folder
        ids = sorted(p.parent.name for p in out.glob(f"*/{METRICS}"))
    for run_id in ids:
        rec = load_metrics(out / run_id)
        if rec is None:
            continue
        list_run_files(out, rec)
        result.records[run_id] = rec
        if run_id not in before or rec.get("attempt") != before[run_id]:
            result.executed.append(run_id)
            if rec["status"] != "ok":
                result.failed.append(run_id)
    if search != "grid":
        result.skipped = [i for i in result.records if i not in result.executed]


def _write_search(grid: Any, out: Path, metric: str | None, mode: str | None) -> dict | None:
    """``search.csv`` (``ResultGrid.get_dataframe``) and the best trial."""
    frame = grid.get_dataframe()
    keep = [c for c in frame.columns if c.startswith(("config/point/", f"{TUNE_KEY}"))]
    keep += [metric] if metric in frame.columns else []
    atomic_write_text(out / "search.csv", frame[keep].to_csv(index=False))
    try:
        best = grid.get_best_result(metric=metric, mode=mode)
    except RuntimeError:  # no trial reported the metric
        return None
    return {
        "run_id": best.metrics.get(f"{TUNE_KEY}run_id"),
        "metric": metric,
        "value": best.metrics.get(metric),
        "point": best.config.get("point"),
    }
