"""Every learner of the harness behind one protocol, in one table.

A learner turns a :class:`LearnRequest` (a resolved :class:`Scenario`, the
env id, a folder, a wall-time budget, a step cap, a seed) into policies: it
``train``\\ s (returning a result that names its files) and gives the ``rows``
(:class:`~agents.base.Policy` objects) that ``compare`` evaluates on its
common-random-number episodes.  :data:`REGISTRY` holds them by name; the
command line's ``--algo`` / ``--also`` choices and ``compare``'s flow read it,
so a new learner is one entry here.

The learners (each a library, none home-made):

* stable-baselines3's ``PPO``, ``SAC`` and ``TD3`` and sb3-contrib's
  ``RecurrentPPO`` (an LSTM actor-critic: the policy keeps a memory of past
  intervals instead of a frame stack) -- :mod:`training.learners.sb3`.  On the
  per-agent ``NoisyConsensus-v0`` (its shared-policy VecEnv, one row per
  agent) only the on-policy learners apply; each row keeps its own LSTM state
  there, so every agent has its own memory under one set of shared weights.
* ``mappo``: TorchRL's multi-agent PPO (:mod:`training.learners.mappo`).
* ``benchmarl:mappo``, ``benchmarl:ippo``, ``benchmarl:maddpg``: BenchMARL's
  algorithms on the ParallelEnv through :mod:`training.benchmarl_task`
  (:mod:`training.learners.benchmarl_learner`).  Refused with the install
  command where BenchMARL is absent.
* ``cmaes``: CMA-ES from simulated returns (:mod:`training.learners.cmaes`), a
  search run beside the main learner (``compare --also``).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from training.learners.sb3_algorithms import (
    LEARNERS,
    SHARED_POLICY_LEARNERS,
    is_recurrent,
    learner_class,
)

__all__ = [
    "LEARNERS",
    "REGISTRY",
    "SHARED_POLICY_LEARNERS",
    "LearnRequest",
    "Learner",
    "get_learner",
    "is_recurrent",
    "learner_class",
    "learner_names",
]

_GAIN_TUNING = "consensus_env/GainTuning-v0"
_NOISY_CONSENSUS = "consensus_env/NoisyConsensus-v0"


@dataclass(frozen=True)
class LearnRequest:
    """What a learner is asked to do (the scenario already resolved, once).

    ``timesteps`` caps environment steps (agent-steps on the per-agent env);
    ``None``: the wall-time ``budget_seconds`` decides.  ``eval_every`` and
    ``eval_episodes`` set the model selection of learners that have one.
    """

    scenario: Any  # consensus_env.scenario.spec.Scenario
    env_id: str
    out_dir: Path
    budget_seconds: float
    seed: int
    timesteps: int | None = None
    hyperparams: Path | None = None
    progress: bool = True
    eval_every: int = 50_000
    eval_episodes: int = 256


class Learner(Protocol):
    """One entry of :data:`REGISTRY`.

    Attributes
    ----------
    name : str
        The ``--algo`` / ``--also`` value.
    label : str
        The name of its row in tables.
    role : str
        ``"learner"`` (``compare --algo``) or ``"search"`` (``compare --also``).
    envs : tuple of str
        The env ids it trains on (the first is its default).
    resumable : bool
        Whether a finished training can be reused by ``compare --resume``.
    outputs : tuple of str
        Paths (relative to ``out_dir``; a folder ends with ``/``) its library
        writes without this tool's writers; a run lists them before training,
        so ``--overwrite`` removes them even after a crash.
    """

    name: str
    label: str
    role: str
    envs: tuple[str, ...]
    resumable: bool
    outputs: tuple[str, ...]

    def check(self, scenario: Any, env_id: str, request: dict[str, Any]) -> None:
        """Refuse (``ValueError``) what ``train`` would refuse, before any folder is claimed."""

    def train(self, request: LearnRequest, *, overwrite: bool = False) -> Any:
        """Train; the result names the files (``model_path``, ``timesteps``, ...)."""

    def rows(self, result: Any, request: LearnRequest, label: str) -> list[Any]:
        """The trained policies to evaluate (the first is the main row)."""

    def info(self, result: Any) -> dict[str, Any] | None:
        """Extra facts for ``summary.json`` (``None``: nothing to add)."""


def _needs(module: str, what: str, hint: str) -> None:
    if importlib.util.find_spec(module) is None:
        raise ValueError(f"{what} needs {module}, which is not installed: {hint}")


#: TrainConfig field -> the ``train`` command's argument.
_TRAIN_ARGS = {
    "algo": "algo",
    "env_id": "env",
    "scenario": "scenario",
    "out_dir": "out",
    "total_timesteps": "timesteps",
    "budget_seconds": "budget",
    "seed": "seed",
    "hyperparams": "hyperparams",
    "n_envs": "n_envs",
    "checkpoint_every": "checkpoint_every",
    "eval_every": "eval_every",
    "trust_pickles": "trust_pickles",
}


@dataclass(frozen=True)
class SB3Learner:
    """A stable-baselines3 algorithm (:func:`training.learners.sb3.train`)."""

    name: str
    label: str
    role: str = "learner"
    envs: tuple[str, ...] = (_GAIN_TUNING, _NOISY_CONSENSUS)
    resumable: bool = True
    outputs: tuple[str, ...] = ()

    def check(self, scenario: Any, env_id: str, request: dict[str, Any]) -> None:
        if env_id == _NOISY_CONSENSUS and self.name not in SHARED_POLICY_LEARNERS:
            raise ValueError(
                f"algo={self.name!r} cannot train {_NOISY_CONSENSUS!r} (shared-parameter "
                f"training supports {SHARED_POLICY_LEARNERS} only)"
            )

    def config(self, request: LearnRequest) -> Any:
        """The :class:`~training.learners.sb3.TrainConfig` of ``request``."""
        from training.learners.sb3 import TrainConfig

        return TrainConfig(
            algo=self.name,
            env_id=request.env_id,
            scenario=request.scenario,
            out_dir=request.out_dir,
            # The wall-time budget ends training unless a step cap is given.
            total_timesteps=request.timesteps or 10**9,
            budget_seconds=request.budget_seconds,
            seed=request.seed,
            eval_every=request.eval_every,
            eval_episodes=request.eval_episodes,
            checkpoint_every=10**12,
            progress_bar=request.progress,
            hyperparams=request.hyperparams,
        )

    def train(self, request: LearnRequest, *, overwrite: bool = False) -> Any:
        from training.learners.sb3 import train

        return train(self.config(request), overwrite=overwrite)

    def rows(self, result: Any, request: LearnRequest, label: str) -> list[Any]:
        from training.learners.sb3_policy import load_rl_policy, vecnormalize_for
        from training.learners.selection import TAIL_MODEL

        sc, vn = request.scenario, result.vecnormalize_path
        model = result.best_model_path or result.model_path
        # Each selected model with the statistics it was selected with.
        rows = [load_rl_policy(model, vecnormalize_for(model, vn), sc, name=label)]
        tail = Path(result.out_dir) / TAIL_MODEL
        if tail.exists():
            stats = vecnormalize_for(tail, vn)
            rows.append(load_rl_policy(tail, stats, sc, name=f"{label} (CVaR-selected)"))
        return rows

    def info(self, result: Any) -> dict[str, Any] | None:
        return None

    def train_cli(self, args: Any) -> int:
        """``consensus-env train --algo <name>``."""
        from training.learners.sb3 import TrainConfig, train

        fields = {k: getattr(args, name) for k, name in _TRAIN_ARGS.items()}
        cfg = TrainConfig(**fields, progress_bar=not args.no_progress)
        res = train(cfg, resume=args.resume, overwrite=args.overwrite)
        print(
            f"trained {res.timesteps} steps in {res.wall_seconds:.1f} s; model {res.model_path}"
            + (f", best {res.best_model_path}" if res.best_model_path else "")
        )
        return 0


@dataclass(frozen=True)
class MAPPOLearner:
    """TorchRL MAPPO on the per-agent env (:func:`training.learners.mappo.train_mappo`)."""

    name: str = "mappo"
    label: str = "MAPPO"
    role: str = "learner"
    envs: tuple[str, ...] = (_NOISY_CONSENSUS,)
    resumable: bool = True
    outputs: tuple[str, ...] = ("learning_curve.csv",)

    def check(self, scenario: Any, env_id: str, request: dict[str, Any]) -> None:
        _needs("torchrl", f"algo={self.name!r}", 'pip install -e ".[marl]"')

    def train(self, request: LearnRequest, *, overwrite: bool = False) -> Any:
        from training.learners.mappo import mappo_config, train_mappo
        from training.learners.sb3 import TrainResult

        sc = request.scenario
        over: dict[str, Any] = {"scenario": sc, "out_dir": request.out_dir, "seed": request.seed}
        over["budget_seconds"] = request.budget_seconds
        steps = request.timesteps
        over["total_frames"] = -(-steps // sc.num_agents) if steps else 10**9
        mres = train_mappo(mappo_config(request.hyperparams, **over))
        return TrainResult(
            out_dir=mres.out_dir,
            model_path=mres.model_path,
            vecnormalize_path=None,
            best_model_path=None,
            timesteps=mres.agent_steps,
            wall_seconds=mres.wall_seconds,
        )

    def rows(self, result: Any, request: LearnRequest, label: str) -> list[Any]:
        from training.learners.mappo import load_mappo_policy

        return [load_mappo_policy(result.model_path, name=label)]

    def info(self, result: Any) -> dict[str, Any] | None:
        return None

    def train_cli(self, args: Any) -> int:
        """``consensus-env train --algo mappo``."""
        from training.learners.mappo import run_mappo_cli

        return run_mappo_cli(args)


@dataclass(frozen=True)
class BenchMARLLearner:
    """A BenchMARL algorithm (:mod:`training.learners.benchmarl_learner`)."""

    name: str
    label: str
    algorithm: str = "mappo"
    role: str = "learner"
    envs: tuple[str, ...] = (_NOISY_CONSENSUS,)
    resumable: bool = False
    outputs: tuple[str, ...] = ("benchmarl/",)

    def check(self, scenario: Any, env_id: str, request: dict[str, Any]) -> None:
        _needs(
            "benchmarl",
            f"algo={self.name!r}",
            "pip install --no-deps benchmarl (its own requirements pull a CUDA torch)",
        )
        if request.get("hyperparams") is not None:
            raise ValueError(
                f"algo={self.name!r} reads no --hyperparams file (BenchMARL's own defaults "
                "are used); leave it out"
            )

    def train(self, request: LearnRequest, *, overwrite: bool = False) -> Any:
        from training.learners.benchmarl_learner import train_benchmarl

        return train_benchmarl(self.algorithm, request)

    def rows(self, result: Any, request: LearnRequest, label: str) -> list[Any]:
        return [result.policy(label)]

    def info(self, result: Any) -> dict[str, Any] | None:
        return {"algorithm": self.algorithm, "frames": result.frames}


@dataclass(frozen=True)
class CMAESLearner:
    """CMA-ES from simulated returns (:func:`training.learners.cmaes.search`)."""

    name: str = "cmaes"
    label: str = "CMA-ES"
    role: str = "search"
    envs: tuple[str, ...] = ()
    resumable: bool = False
    outputs: tuple[str, ...] = ("learning_curve.csv",)

    def check(self, scenario: Any, env_id: str, request: dict[str, Any]) -> None:
        from training.learners.cmaes import check_search

        check_search(scenario, budget_seconds=request["budget"], seed=request["seed"])

    def train(self, request: LearnRequest, *, overwrite: bool = False) -> Any:
        from training.learners.cmaes import search

        return search(
            request.scenario,
            budget_seconds=request.budget_seconds,
            seed=request.seed,
            out_dir=request.out_dir,
            progress=request.progress,
        )

    def rows(self, result: Any, request: LearnRequest, label: str) -> list[Any]:
        return [result.policy]

    def info(self, result: Any) -> dict[str, Any] | None:
        import numpy as np

        policy = result.policy
        return {
            "generations": result.generations,
            "episodes": result.episodes,
            "agent_steps": result.agent_steps,
            "parameters": np.asarray(
                getattr(policy, "values", getattr(policy, "theta", []))
            ).tolist(),
        }


#: name -> learner; the one table the command line and ``compare`` read.
REGISTRY: dict[str, Learner] = {
    "ppo": SB3Learner("ppo", "PPO"),
    "recurrent_ppo": SB3Learner("recurrent_ppo", "RecurrentPPO"),
    "sac": SB3Learner("sac", "SAC", envs=(_GAIN_TUNING,)),
    "td3": SB3Learner("td3", "TD3", envs=(_GAIN_TUNING,)),
    "mappo": MAPPOLearner(),
    "benchmarl:mappo": BenchMARLLearner("benchmarl:mappo", "BenchMARL MAPPO", "mappo"),
    "benchmarl:ippo": BenchMARLLearner("benchmarl:ippo", "BenchMARL IPPO", "ippo"),
    "benchmarl:maddpg": BenchMARLLearner("benchmarl:maddpg", "BenchMARL MADDPG", "maddpg"),
    "cmaes": CMAESLearner(),
}


_ROLES = ("learner", "search")


def _check_role(role: Any) -> None:
    if role not in _ROLES:
        raise ValueError(f"role must be one of {_ROLES}, found {role!r}")


def learner_names(role: str = "learner", *, cli_train: bool = False) -> tuple[str, ...]:
    """The names of :data:`REGISTRY` with ``role``; ``cli_train``: only those ``train`` runs."""
    _check_role(role)
    return tuple(
        name
        for name, learner in REGISTRY.items()
        if learner.role == role and (not cli_train or hasattr(learner, "train_cli"))
    )


def get_learner(name: str, role: str = "learner") -> Learner:
    """The entry ``name`` of :data:`REGISTRY` with ``role``.

    Raises
    ------
    ValueError
        ``name`` is no learner of that role (the message lists those there are).
    """
    _check_role(role)
    learner = REGISTRY.get(name) if isinstance(name, str) else None
    if learner is None or learner.role != role:
        what = "algorithm" if role == "learner" else "extra learner"
        raise ValueError(f"unknown {what} {name!r}; expected one of {learner_names(role)}")
    return learner
