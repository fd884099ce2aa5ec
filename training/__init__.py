"""Training: learners, evaluation, comparisons, sweeps and the ``consensus-env`` command line.

The entry points are importable from here::

    from training import train, TrainConfig, train_mappo, run_sweep, load_hyperparams

Each name is imported on first access (PEP 562), so ``import training`` loads
neither stable-baselines3, torch nor Ray until a name that needs them is read.
The commands themselves live in ``training.compare``, ``training.evaluate`` and
``training.simulate`` (modules of the same names).
"""

from __future__ import annotations

from consensus_env.lazy import lazy_exports

#: name -> module that defines it.
_LAZY = {
    "main": "training.cli",
    "CompareResult": "training.compare.run",
    "make_sb3_env": "training.env_factory",
    "EvaluationReport": "training.evaluate",
    "mean_ci": "training.evaluate",
    "rollout": "training.evaluate",
    "load_hyperparams": "training.hyperparams",
    "SearchResult": "training.learners.cmaes",
    "search_agent_gains": "training.learners.cmaes",
    "MAPPOConfig": "training.learners.mappo",
    "train_mappo": "training.learners.mappo",
    "learner_class": "training.learners.registry",
    "TrainConfig": "training.learners.sb3",
    "TrainResult": "training.learners.sb3",
    "train": "training.learners.sb3",
    "claim_run_folder": "training.rundir",
    "monte_carlo_summary": "training.simulate",
    "bootstrap_ci": "training.stats",
    "tail_summary": "training.stats",
    "load_sweep": "training.sweeps.spec",
    "SweepResult": "training.sweeps.run",
    "run_sweep": "training.sweeps.run",
}
__getattr__, __dir__ = lazy_exports(__name__, _LAZY)

__all__ = sorted(_LAZY)
