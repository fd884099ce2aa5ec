"""The benchmark's held-out draws on Ray Tune: one trial per draw.

:func:`score_draws_on_ray` runs the per-draw work of
:func:`training.benchmark.suite.run_benchmark` (anchors, CMA-ES, every row's
evaluation) as one Tune trial per held-out draw with one declared CPU, on a
local Ray (``ray.init()``) or a cluster (``address``).  A trial rebuilds its
draw from the family seed and index, so nothing but the settings travels to
the workers, and it sends back its rows as JSON; the driver writes the
results folder as in the serial run.  The CMA-ES learning curves of a Ray
run stay in the trials' temporary folders (not in ``--out``).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from training.outputs import record_output
from training.run_manifest import RAY_TUNE_FILES

__all__ = ["score_draws_on_ray"]


def score_draws_on_ray(
    indices: Sequence[int],
    cfg_dict: dict[str, Any],
    theta: np.ndarray | None,
    out: Path,
    *,
    trial: Callable[[dict[str, Any]], None],
    address: str | None = None,
    num_cpus: int | None = None,
) -> list[tuple[list[dict[str, Any]], dict[str, float]]]:
    """Rows and timings of held-out draws ``indices``, one Tune trial each, in order.

    ``trial(config)`` scores one draw (``config``: ``index``, ``cfg``, ``theta``)
    and reports ``index``, ``rows`` (JSON) and the timings to Tune; the suite
    passes its own (:func:`training.benchmark.suite.ray_trial`), so this module
    needs nothing of the suite's.

    Raises
    ------
    ValueError
        ``ray`` is not installed (the message names the extra).
    RuntimeError
        A trial failed (its error is named).
    """
    try:
        import ray
        from ray import tune
    except ImportError:
        raise ValueError('the Ray benchmark needs ray: pip install -e ".[ray]"') from None
    from training.sweeps.session import start_ray

    started = start_ray(address, num_cpus)
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    tune_logger = logging.getLogger("ray.tune")
    level = tune_logger.level
    tune_logger.setLevel(logging.CRITICAL)
    try:
        space = {
            "index": tune.grid_search([int(i) for i in indices]),
            "cfg": dict(cfg_dict),
            "theta": None if theta is None else [float(v) for v in theta],
        }
        # Ray's experiment folder, listed before Ray writes it.
        record_output(Path(out) / "ray", is_dir=True, patterns=RAY_TUNE_FILES)
        tuner = tune.Tuner(
            tune.with_resources(trial, {"cpu": 1}),
            param_space=space,
            run_config=tune.RunConfig(
                name="tune", storage_path=str((Path(out) / "ray").resolve()), verbose=0
            ),
        )
        grid = tuner.fit()
        if grid.errors:
            raise RuntimeError(f"benchmark trials failed: {[str(e) for e in grid.errors]}")
        found = {}
        for res in grid:
            m = res.metrics
            timing = {k: float(m[k]) for k in ("anchors", "cmaes", "ppo", "evaluation")}
            found[int(m["index"])] = (json.loads(m["rows"]), timing)
        return [found[int(i)] for i in indices]
    finally:
        tune_logger.setLevel(level)
        if started:
            ray.shutdown()
