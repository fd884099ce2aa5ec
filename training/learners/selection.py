"""Model selection that sees the tail, and the learning curve it records.

SB3's ``EvalCallback`` keeps the model with the best *mean* evaluation return.
Mean-square returns are heavy-tailed (:mod:`training.stats`), so a model can
win on the mean of a few hundred episodes and still carry rare explosive
episodes.  :class:`TailTracker` runs after every evaluation of the
(common-random-number) evaluation callback and

* keeps ``best_tail_model.zip``: the model with the best ``CVaR_95`` of the
  evaluation returns (the mean of the worst 5 % of episodes), beside SB3's
  ``best_model.zip`` (best mean), with the VecNormalize statistics of the
  moment it was selected in ``best_tail_model_vecnormalize.pkl``;
* appends one line per evaluation to ``learning_curve.csv``: environment
  steps, wall seconds since training started, mean, median and ``CVaR_95``
  of the evaluation returns -- the learning curve against steps and wall time.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

import numpy as np

from training.learners.sb3_checkpoints import save_vecnormalize, stats_file_for
from training.outputs import atomic_save, record_output
from training.stats import cvar

__all__ = [
    "CURVE_FILE",
    "TAIL_MODEL",
    "TailTracker",
    "append_learning_curve",
    "read_learning_curve",
    "start_learning_curve",
    "tail_callback",
]

TAIL_MODEL = "best_tail_model.zip"
CURVE_FILE = "learning_curve.csv"
_FIELDS = ("timesteps", "wall_seconds", "mean", "median", "cvar95")


class TailTracker:
    """Called by the evaluation callback after each evaluation (module docstring).

    Parameters
    ----------
    out_dir : path
        Run folder (``best_tail_model.zip`` and ``learning_curve.csv`` go there).
    resume : bool
        A resumed run: the evaluations the callback restored are not recorded
        again, and the curve and the best CVaR95 so far are kept.
    """

    def __init__(self, out_dir: Path, resume: bool = False) -> None:
        self.out_dir = Path(out_dir)
        self.start = time.perf_counter()
        self.best = -np.inf
        self.resume = bool(resume)
        self._seen: int | None = None
        path = self.out_dir / CURVE_FILE
        if resume and path.exists():  # a resumed run keeps its curve
            rows = read_learning_curve(path)
            self._offset = rows["wall_seconds"][-1] if len(rows["wall_seconds"]) else 0.0
            self.best = float(np.max(rows["cvar95"])) if len(rows["cvar95"]) else -np.inf
        else:
            self._offset = 0.0
            start_learning_curve(path)

    def after(self, callback: Any) -> None:
        """Record the latest evaluation of ``callback`` (an SB3 ``EvalCallback``)."""
        results = getattr(callback, "evaluations_results", [])
        if self._seen is None:
            self._seen = len(results) if self.resume else 0
        if len(results) <= self._seen:
            return
        self._seen = len(results)
        returns = np.asarray(results[-1], dtype=np.float64)
        wall = self._offset + time.perf_counter() - self.start
        tail = append_learning_curve(
            self.out_dir / CURVE_FILE, int(callback.num_timesteps), wall, returns
        )
        if tail > self.best:
            self.best = tail
            path = self.out_dir / TAIL_MODEL
            # The statistics it was selected with, then the model.
            save_vecnormalize(callback.model.get_env(), stats_file_for(path))
            atomic_save(path, callback.model.save)


def start_learning_curve(path: Path) -> None:
    """Write the header of a learning curve (``timesteps, wall_seconds, mean, median,
    cvar95``) to ``path``, replacing what it held (listed in the run folder's
    ``run.json`` first)."""
    record_output(path)
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerow(_FIELDS)


def append_learning_curve(path: Path, steps: int, wall: float, returns: np.ndarray) -> float:
    """Append one evaluation to the learning curve at ``path``; returns its ``CVaR_95``."""
    tail = cvar(returns, 0.95)
    row = (steps, wall, float(returns.mean()), float(np.median(returns)), tail)
    with open(path, "a", newline="") as fh:
        csv.writer(fh).writerow(row)
    return tail


def read_learning_curve(path: Path) -> dict[str, np.ndarray]:
    """Columns of a ``learning_curve.csv`` as arrays."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {f: np.array([float(r[f]) for r in rows]) for f in _FIELDS}


def tail_callback(eval_callback: Any, out_dir: Path, *, resume: bool = False) -> Any:
    """An SB3 callback that runs :class:`TailTracker` after ``eval_callback`` (place it
    after the evaluation callback in the ``CallbackList``)."""
    from stable_baselines3.common.callbacks import BaseCallback

    tracker = TailTracker(out_dir, resume=resume)

    class TailCallback(BaseCallback):
        def _on_step(self) -> bool:
            tracker.after(eval_callback)
            return True

    return TailCallback()
