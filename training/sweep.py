"""``consensus-env sweep``: grids of train/evaluate, Monte Carlo and verification runs on Ray.

A sweep file (YAML, see :mod:`training.sweep_spec`) expands into runs with
deterministic ids.  :func:`run_sweep` submits every run that is not yet
complete as a Ray task with its declared ``num_cpus`` / ``num_gpus``, and as
each task finishes, the driver

1. writes the files the job produced into ``<out>/<run_id>/`` (the worker
   sends them back, so no shared file system is needed);
2. writes ``<out>/<run_id>/metrics.json`` *last*, atomically (temporary file
   then rename) -- a run folder with a complete ``metrics.json`` is a complete
   run; a failed run also gets ``traceback.txt``;
3. rewrites the aggregated ``<out>/results.csv`` and ``<out>/results.md``.

At the end (also after Ctrl-C) it draws ``<out>/plots/<metric>.png``, one
per numeric metric across the runs.  An interrupted driver therefore loses
only the runs in flight; ``--resume`` skips every run whose ``metrics.json``
is complete with ``status: ok``.  **Failed runs are retried** on
``--resume`` (their ``attempt`` counter goes up); runs whose ``metrics.json``
is missing or unreadable are rerun.

Ray is optional (``pip install -e ".[ray]"``).  ``executor="serial"`` runs the
same jobs in this process without Ray (used by the benchmark and as a
fallback for debugging).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from training.rundir import path_component
from training.sweep_jobs import RunOutcome, execute_run
from training.sweep_spec import Run, SweepSpec, load_sweep

__all__ = [
    "RAY_INSTALL_HINT",
    "SweepResult",
    "aggregate",
    "load_metrics",
    "require_ray",
    "run_sweep",
]

RAY_INSTALL_HINT = (
    "the sweep command runs on Ray, which is not installed; install the optional extra with\n"
    '    pip install -e ".[ray]"\n'
    '(or pip install "consensus-env[ray]")'
)

#: Columns of every row of the aggregated table, before params and metrics.
BASE_COLUMNS = ("run_id", "kind", "status", "attempt", "wall_seconds", "error")

#: File name of the per-run record (written last: it marks a complete run).
METRICS = "metrics.json"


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
    """

    out_dir: Path
    records: dict[str, dict[str, Any]] = field(default_factory=dict)
    executed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    wall_seconds: float = 0.0
    plot_seconds: float = 0.0


def require_ray() -> Any:
    """Import Ray or raise :class:`ImportError` with the install command."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(RAY_INSTALL_HINT) from exc
    return ray


def load_metrics(run_dir: Path) -> dict[str, Any] | None:
    """The run's record if ``metrics.json`` is complete, else ``None``.

    Complete means: valid JSON, a mapping with ``run_id``, ``status`` and
    ``complete: true`` (written by this module as the last step of a run).
    """
    path = Path(run_dir) / METRICS
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("complete") is not True:
        return None
    if "run_id" not in data or "status" not in data:
        return None
    return data


def _atomic_write(path: Path, text: str | bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    if isinstance(text, bytes):
        tmp.write_bytes(text)
    else:
        tmp.write_text(text)
    os.replace(tmp, path)


def _record(run: Run, outcome: RunOutcome, attempt: int) -> dict[str, Any]:
    return {
        "run_id": run.run_id,
        "kind": run.kind,
        "status": outcome.status,
        "attempt": attempt,
        "error": outcome.error,
        "wall_seconds": outcome.wall_seconds,
        "cpu_seconds": outcome.cpu_seconds,
        "host": outcome.host,
        "params": run.params,
        "label": run.label,
        "resources": {"num_cpus": run.num_cpus, "num_gpus": run.num_gpus},
        "metrics": outcome.metrics,
        "files": sorted(outcome.files),
        "files_not_returned": outcome.skipped_files,
        "complete": True,
    }


def _store(out: Path, run: Run, outcome: RunOutcome, attempt: int) -> dict[str, Any]:
    """Write the run's files, its traceback if any, then ``metrics.json``."""
    run_dir = out / run.run_id
    if run_dir.exists():  # a retried run: drop what an earlier attempt left
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    for rel, data in outcome.files.items():
        target = (run_dir / rel).resolve()
        if run_dir.resolve() not in target.parents:
            raise ValueError(f"run {run.run_id} returned a file outside its folder: {rel!r}")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    if outcome.traceback:
        (run_dir / "traceback.txt").write_text(outcome.traceback)
    record = _record(run, outcome, attempt)
    _atomic_write(run_dir / METRICS, json.dumps(record, indent=2, default=str))
    return record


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
    _atomic_write(md_path, head + "\n".join(lines) + "\n")
    return csv_path, md_path


def _cell(value: Any, column: str) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}"
    text = str(value).replace("|", "\\|").replace("\n", " ")
    return text[:80] + "…" if column == "error" and len(text) > 80 else text


def _numeric_metrics(records: list[dict[str, Any]]) -> list[str]:
    names: dict[str, None] = {}
    for rec in records:
        if rec.get("status") != "ok":
            continue
        for key, value in rec.get("metrics", {}).items():
            if isinstance(value, int | float) and not isinstance(value, bool):
                names.setdefault(key)
    return [n for n in names if not n.endswith("_ci")]


def plot_metrics(records: list[dict[str, Any]], out: Path) -> list[Path]:
    """One PNG per numeric metric: its value in every ok run (error bar: ``<metric>_ci``).

    The x axis lists the runs by their varying parameters; runs of other
    kinds or that lack the metric are left out of that plot.
    """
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
        ax = fig.subplots()
        ax.errorbar(range(len(xs)), ys, yerr=errs, fmt="o", capsize=3)
        ax.set_xticks(range(len(xs)))
        ax.set_xticklabels(xs, rotation=45, ha="right", fontsize=7)
        ax.set_ylabel(name)
        ax.set_title(f"{name} across the sweep", fontsize=9)
        ax.grid(alpha=0.3)
        path = plots / f"{''.join(c if c.isalnum() or c in '._-' else '_' for c in name)}.png"
        fig.savefig(path, bbox_inches="tight")
        paths.append(path)
    return paths


def _progress(total: int, initial: int, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc="sweep", unit="run", disable=not enabled)


def _serial(pending: list[Run], on_done: Callable[[Run, RunOutcome], None]) -> None:
    for run in pending:
        on_done(run, execute_run(run.run_id, run.kind, run.params))


def _ray_execute(
    pending: list[Run],
    on_done: Callable[[Run, RunOutcome], None],
    *,
    address: str | None,
    num_cpus: int | None,
) -> None:
    ray = require_ray()
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address is None:
            kwargs["num_cpus"] = num_cpus
        else:
            kwargs["address"] = address
        ray.init(**kwargs)
        started = True
    task = ray.remote(execute_run)
    futures: dict[Any, Run] = {}
    waiting: list[Any] = []
    try:
        for run in pending:
            opts = {"num_cpus": run.num_cpus, "num_gpus": run.num_gpus, "max_retries": 0}
            futures[task.options(**opts).remote(run.run_id, run.kind, run.params)] = run
        waiting = list(futures)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            run = futures[done[0]]
            try:
                outcome = ray.get(done[0])
            except Exception as exc:  # the task itself died (worker crash, OOM kill, ...)
                outcome = RunOutcome(
                    run_id=run.run_id,
                    status="failed",
                    error=f"{type(exc).__name__}: {exc}",
                    traceback=traceback.format_exc(),
                )
            on_done(run, outcome)
    finally:
        for ref in waiting:  # interrupted: do not leave tasks running on a shared cluster
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def run_sweep(
    spec: SweepSpec | str | Path,
    out_dir: Path | None = None,
    *,
    resume: bool = False,
    address: str | None = None,
    num_cpus: int | None = None,
    executor: str = "ray",
    progress: bool = True,
) -> SweepResult:
    """Run a sweep; see the module docstring.

    Parameters
    ----------
    spec : SweepSpec or path
        Parsed sweep or a YAML sweep file.
    out_dir : path, optional
        Results folder (default ``results/sweeps/<name>``, the name made one
        path component by :func:`~training.rundir.path_component`).
    resume : bool
        Skip runs whose ``metrics.json`` is complete with ``status: ok``;
        failed runs are retried.
    address : str, optional
        Ray cluster address (passed to ``ray.init``); default: a local instance.
    num_cpus : int, optional
        CPUs of the local Ray instance (default: all); ignored with ``address``.
    executor : {"ray", "serial"}
        Ray tasks, or one after the other in this process.
    progress : bool
        Show a tqdm progress bar.

    Raises
    ------
    ImportError
        ``executor="ray"`` without Ray installed (the message says how to install it).
    ValueError
        Invalid sweep file or executor.
    FileExistsError
        ``out_dir`` holds results of runs and ``resume`` is false.
    """
    t0 = time.perf_counter()
    if executor not in ("ray", "serial"):
        raise ValueError(f"executor must be 'ray' or 'serial', found {executor!r}")
    if executor == "ray":
        require_ray()
    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    if out_dir is not None:
        out = Path(out_dir)
    else:  # the name comes from a file: one path component, never a path
        out = Path("results/sweeps") / path_component(spec.name, what="sweep name")
    previous = {run.run_id: load_metrics(out / run.run_id) for run in spec.runs}
    if not resume and any(rec is not None for rec in previous.values()):
        raise FileExistsError(
            f"{out} already holds results of this sweep; pass --resume to continue it "
            "or choose another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    _atomic_write(
        out / "sweep.json",
        json.dumps({"name": spec.name, "runs": [r.to_dict() for r in spec.runs]}, indent=2),
    )
    result = SweepResult(out_dir=out)
    pending = []
    for run in spec.runs:
        rec = previous[run.run_id]
        if resume and rec is not None and rec["status"] == "ok":
            result.records[run.run_id] = rec
            result.skipped.append(run.run_id)
        else:
            pending.append(run)
    order = [run.run_id for run in spec.runs]

    def table() -> None:
        aggregate([result.records[i] for i in order if i in result.records], out)

    bar = _progress(len(spec.runs), len(result.skipped), progress)

    def on_done(run: Run, outcome: RunOutcome) -> None:
        prev = previous[run.run_id]
        attempt = (int(prev.get("attempt", 1)) + 1) if prev is not None else 1
        result.records[run.run_id] = _store(out, run, outcome, attempt)
        result.executed.append(run.run_id)
        if outcome.status != "ok":
            result.failed.append(run.run_id)
        table()
        bar.update(1)
        bar.set_postfix(failed=len(result.failed), refresh=False)

    try:
        if result.skipped:
            table()
        if executor == "serial":
            _serial(pending, on_done)
        elif pending:
            _ray_execute(pending, on_done, address=address, num_cpus=num_cpus)
    finally:
        bar.close()
        records = [result.records[i] for i in order if i in result.records]
        if records:
            table()
            t_plot = time.perf_counter()
            plot_metrics(records, out)
            result.plot_seconds = time.perf_counter() - t_plot
        result.wall_seconds = time.perf_counter() - t0
    return result
