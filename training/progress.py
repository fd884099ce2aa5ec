"""Progress bars of the command line: one stream (stderr), honest totals.

SB3's own ``progress_bar=True`` counts steps towards ``total_timesteps`` and
writes to stdout.  A wall-time-budgeted run has no meaningful step total (a
cap of 10^9 steps shows an ETA of hours on a run that ends in minutes), so
:func:`training_progress` shows the binding limit: seconds of the budget when
there is one (steps as a postfix), else steps.  Every bar of the package
(training, sweeps) goes to ``sys.stderr``, leaving stdout to results.
"""

from __future__ import annotations

import sys
import time
from typing import Any

__all__ = ["progress_bar", "training_progress"]


def progress_bar(total: float, *, desc: str, unit: str, initial: float = 0, **kw: Any) -> Any:
    """A tqdm bar on ``sys.stderr`` (the stream of every bar of the package)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr, **kw)


def training_progress(total_steps: int, budget_seconds: float | None) -> Any:
    """An SB3 callback drawing the training bar.

    Parameters
    ----------
    total_steps : int
        Steps this ``learn`` call runs at most.
    budget_seconds : float, optional
        Wall-time budget; when given, the bar's total is the budget in
        seconds, and the steps done are shown beside it.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class TrainingProgress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.bar: Any = None
            self.start = 0.0
            self.first_step = 0

        def _on_training_start(self) -> None:
            self.start = time.perf_counter()
            self.first_step = self.model.num_timesteps
            if budget_seconds is not None:
                self.bar = progress_bar(
                    float(budget_seconds),
                    desc="train (budget)",
                    unit="s",
                    bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}"
                    "{postfix}]",
                )
            else:
                self.bar = progress_bar(int(total_steps), desc="train", unit="step")

        def _on_step(self) -> bool:
            done = self.model.num_timesteps - self.first_step
            if budget_seconds is not None:
                elapsed = min(time.perf_counter() - self.start, float(budget_seconds))
                if elapsed - self.bar.n >= 0.5 or done >= total_steps:
                    self.bar.update(elapsed - self.bar.n)
                    self.bar.set_postfix_str(f"{done:,} steps", refresh=False)
            else:
                self.bar.update(done - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    return TrainingProgress()
