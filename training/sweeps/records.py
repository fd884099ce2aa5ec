"""The run records of a sweep, shared by the driver and its Ray Tune side.

A run's folder ``<out>/<run_id>/`` holds the files its job returned and, written
last, ``metrics.json`` (:data:`METRICS`): the record that marks the run complete.
:func:`record_run` executes a run and writes its folder (what a Tune trial and
the serial executor do); :func:`load_metrics` reads a complete record back;
:func:`experiments` lists the Ray Tune experiment folders of a results folder.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from training.outputs import record_output
from training.progress import progress_bar
from training.rundir import strict_json_dumps
from training.sweeps.jobs import RunOutcome, execute_run
from training.sweeps.spec import Run

__all__ = [
    "METRICS",
    "TUNE_KEY",
    "atomic_write",
    "experiments",
    "load_metrics",
    "record_run",
    "store_run",
    "sweep_progress",
]

#: File name of the per-run record (written last: it marks a complete run).
METRICS = "metrics.json"

#: Prefix of the bookkeeping keys a trial reports to Tune besides its metrics.
TUNE_KEY = "sweep_"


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


def atomic_write(path: Path, text: str | bytes) -> None:
    """Write ``text`` to ``path`` via a temporary file and ``os.replace`` (never half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    if isinstance(text, bytes):
        tmp.write_bytes(text)
    else:
        tmp.write_text(text)
    os.replace(tmp, path)
    record_output(path)  # in the sweep's run.json


def drop_attempt(run_dir: Path) -> None:
    """Delete what an earlier attempt of a run wrote into ``run_dir``: the files its
    ``metrics.json`` lists, the record and its traceback; keep any other file
    (a user's) and remove the folders left empty."""
    prev = load_metrics(run_dir) or {}
    listed = {str(f) for f in prev.get("files", [])} | {METRICS, "traceback.txt"}
    for here, subdirs, names in os.walk(run_dir, topdown=False):
        for name in names:
            path = Path(here, name)
            rel = path.relative_to(run_dir).as_posix()
            if rel in listed or name.startswith(f".{METRICS}.tmp"):
                path.unlink()
        for sub in subdirs:
            try:
                Path(here, sub).rmdir()  # only if empty
            except OSError:
                pass


def list_run_files(out: Path, rec: dict[str, Any]) -> None:
    """List a stored run's files (its record's ``files``, the record, its traceback)
    in the sweep's ``run.json``: the trials of Ray write in other processes."""
    run_dir = out / str(rec.get("run_id"))
    record_output(run_dir, is_dir=True)
    for rel in [*rec.get("files", []), METRICS, "traceback.txt"]:
        if (run_dir / rel).is_file():
            record_output(run_dir / rel)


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


def store_run(out: Path, run: Run, outcome: RunOutcome, attempt: int) -> dict[str, Any]:
    """Write the run's files, its traceback if any, then ``metrics.json``."""
    run_dir = out / run.run_id
    record_output(run_dir, is_dir=True)  # in the sweep's run.json, before it is written
    if run_dir.exists():  # a retried run: drop what an earlier attempt left
        drop_attempt(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    for rel, data in outcome.files.items():
        target = (run_dir / rel).resolve()
        if run_dir.resolve() not in target.parents:
            raise ValueError(f"run {run.run_id} returned a file outside its folder: {rel!r}")
        target.parent.mkdir(parents=True, exist_ok=True)
        record_output(target)
        target.write_bytes(data)
    if outcome.traceback:
        record_output(run_dir / "traceback.txt")
        (run_dir / "traceback.txt").write_text(outcome.traceback)
    record = _record(run, outcome, attempt)
    atomic_write(run_dir / METRICS, strict_json_dumps(record, indent=2))
    return record


def _portable(params: dict[str, Any], base: Path) -> dict[str, Any]:
    """``params`` with relative file paths taken relative to ``base`` (the
    driver's working folder: a Tune trial runs in its own folder)."""
    out = dict(params)
    for key in ("scenario", "hyperparams"):
        value = out.get(key)
        if isinstance(value, str) and value.lower().endswith((".yml", ".yaml", ".json")):
            if not Path(value).is_absolute():
                out[key] = str(Path(base) / value)
    return out


def record_run(run: Run, out: Path, base: Path | None = None) -> dict[str, Any]:
    """Execute ``run`` and write ``<out>/<run_id>/`` (``metrics.json`` last).

    What a Tune trial (and the serial executor) does.  ``attempt`` counts
    the executions of the run so far (1 + that of its previous record).
    Relative scenario and hyperparameter files are read relative to ``base``
    (default: the working folder); the record keeps the parameters as given.
    """
    prev = load_metrics(out / run.run_id)
    attempt = int(prev.get("attempt", 1)) + 1 if prev is not None else 1
    outcome = execute_run(run.run_id, run.kind, _portable(run.params, base or Path.cwd()))
    return store_run(out, run, outcome, attempt)


def experiments(out: Path) -> list[Path]:
    """Ray Tune experiment folders under ``out`` (``tune``, ``tune-2``, ...), oldest first."""
    found = [
        p
        for p in Path(out).glob("tune*")
        if p.is_dir() and (p.name == "tune" or (p.name[:5] == "tune-" and p.name[5:].isdigit()))
    ]
    return sorted(found, key=lambda p: 0 if p.name == "tune" else int(p.name[5:]))


def sweep_progress(total: int, initial: int, enabled: bool) -> Any:
    """The sweep's progress bar on stderr: ``total`` runs, ``initial`` already complete."""
    return progress_bar(total, initial=initial, desc="sweep", unit="run", disable=not enabled)
