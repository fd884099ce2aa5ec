"""How a sweep runs: its options (:class:`SweepOptions`) and its Ray session.

:func:`start_ray` calls ``ray.init`` unless Ray is already initialised --
a local instance of ``num_cpus`` CPUs, or the cluster at ``address`` --
and says whether it did, so that the caller shuts down only what it started.
:func:`quiet_tune` silences Tune's console output (its experiment tables and
the tracebacks of failed trials would bury the caller's own progress bar;
every trial's outcome is in its folder and in Tune's experiment).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

__all__ = ["SEARCHES", "SweepOptions", "quiet_tune", "start_ray"]

#: Ways to choose the runs: the whole grid, or a search over it.
SEARCHES = ("grid", "optuna")


@dataclass(frozen=True)
class SweepOptions:
    """How :func:`~training.sweeps.run.run_sweep` runs a sweep (its keyword arguments)."""

    executor: str = "ray"
    resume: bool = False
    address: str | None = None
    num_cpus: int | None = None
    progress: bool = True
    max_failures: int = 0
    search: str = "grid"
    metric: str | None = None
    mode: str | None = None
    num_samples: int = 8
    seed: int = 0

    def check(self) -> None:
        """Refuse an unknown executor or search, and bad counts (ValueError naming them)."""
        if self.executor not in ("ray", "serial"):
            raise ValueError(f"executor must be 'ray' or 'serial', found {self.executor!r}")
        if self.search not in SEARCHES:
            raise ValueError(f"search must be one of {SEARCHES}, found {self.search!r}")
        m = self.max_failures
        if isinstance(m, bool) or not isinstance(m, int) or m < 0:
            raise ValueError(f"max_failures must be an integer >= 0, found {m!r}")
        n = self.num_cpus
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            # Ray accepts num_cpus=0 and then never schedules a trial: the sweep hangs.
            raise ValueError(f"num_cpus must be an integer >= 1 or None, found {n!r}")

    def check_search(self, spec: Any) -> None:
        """A search samples a sweep file's ``grid`` on Ray Tune for a metric and a mode."""
        if self.executor != "ray":
            raise ValueError("a search (--search optuna) runs on Ray Tune: use executor='ray'")
        if not spec.grid:
            raise ValueError("a search samples the sweep file's `grid`; this file has none")
        if spec.source.get("runs"):
            raise ValueError(
                "a search samples the `grid` only; move the explicit `runs` to another sweep file"
            )
        metric, mode, n = self.metric, self.mode, self.num_samples
        if not isinstance(metric, str) or not metric:
            raise ValueError(f"a search needs --metric (a metric of the runs), found {metric!r}")
        if mode not in ("min", "max"):
            raise ValueError(f"a search needs --mode 'min' or 'max', found {mode!r}")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"num_samples must be a positive integer, found {n!r}")
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ValueError(f"seed (--search-seed) must be an integer >= 0, found {s!r}")


def start_ray(address: str | None, num_cpus: int | None) -> bool:
    """``ray.init`` (no dashboard, no worker logs on the driver) unless Ray runs.

    Parameters
    ----------
    address : str, optional
        A cluster to join; ``None``: a local instance.
    num_cpus : int, optional
        CPUs of the local instance (default: all); ignored with ``address``.

    Returns
    -------
    bool
        Whether this call started Ray (then the caller shuts it down).
    """
    import ray

    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    if address is None:
        kwargs["num_cpus"] = num_cpus
    else:
        kwargs["address"] = address
    ray.init(**kwargs)
    return True


@contextmanager
def quiet_tune() -> Iterator[None]:
    """Tune's old console reporter, its logger at ``CRITICAL``; the level is restored."""
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    tune_logger = logging.getLogger("ray.tune")
    level = tune_logger.level
    tune_logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        tune_logger.setLevel(level)
