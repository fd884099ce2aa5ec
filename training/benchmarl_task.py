"""``NoisyConsensus-v0`` as a BenchMARL task (MAPPO, IPPO, MADDPG, ... from BenchMARL).

BenchMARL (``pip install --no-deps benchmarl``: its own requirements pull a
CUDA build of torch; with ``--no-deps`` the CPU torch of this project stays
and BenchMARL runs on it, needing only ``torchrl`` and ``tqdm``, which the
``marl`` extra already installs) trains multi-agent algorithms on TorchRL
envs.  :class:`NoisyConsensusTask` has one member per scenario preset of
:data:`consensus_env.scenario.spec.PRESETS`; its config is the keyword
arguments of :func:`consensus_env.envs.parallel.parallel_env` (``scenario``
-- a preset or a scenario file -- and the observation options).  The env is
wrapped by TorchRL's ``PettingZooWrapper`` with the global state
(``return_state=True``: :meth:`NoisyConsensusParallelEnv.state`, for
centralised critics such as MAPPO's and MADDPG's).  Actions are continuous
(each agent's gain); the agents form one group, ``"agent"``.

Example
-------
>>> from benchmarl.algorithms import MappoConfig                      # doctest: +SKIP
>>> from benchmarl.experiment import Experiment, ExperimentConfig     # doctest: +SKIP
>>> from benchmarl.models.mlp import MlpConfig                        # doctest: +SKIP
>>> task = NoisyConsensusTask.HETERO_RING10.get_task()                # doctest: +SKIP
>>> Experiment(task, MappoConfig.get_from_yaml(), MlpConfig.get_from_yaml(),
...            MlpConfig.get_from_yaml(), seed=0,
...            config=ExperimentConfig.get_from_yaml()).run()          # doctest: +SKIP
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

__all__ = ["NoisyConsensusClass", "NoisyConsensusTask"]


def _only(spec: Composite, groups: list[str], keep: str) -> Composite:
    """``spec`` with each group reduced to its entry ``keep`` and the global state removed."""
    out = spec.clone()
    for group in groups:
        for key in list(out[group].keys()):
            if key != keep:
                del out[group][key]
        if out[group].is_empty():
            del out[group]
    if "state" in out.keys():
        del out["state"]
    return out


class NoisyConsensusClass(TaskClass):
    """How BenchMARL builds and reads ``NoisyConsensus-v0`` (see the module docstring)."""

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError(
                "NoisyConsensus-v0 has continuous actions (each agent's gain); choose an "
                "algorithm with continuous actions or prefer_continuous_actions=True"
            )
        config = copy.deepcopy(dict(self.config))

        def make() -> EnvBase:
            from torchrl.envs import PettingZooWrapper

            from consensus_env.envs.parallel import parallel_env

            return PettingZooWrapper(
                parallel_env(**config),
                return_state=True,
                categorical_actions=True,
                seed=seed,
                device=device,
            )

        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        from consensus_env.envs.parallel import parallel_env

        return int(parallel_env(**self.config).scenario.max_steps)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def state_spec(self, env: EnvBase) -> Composite | None:
        if "state" in env.observation_spec.keys():
            return Composite({"state": env.observation_spec["state"].clone()})
        return None

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def observation_spec(self, env: EnvBase) -> Composite:
        return _only(env.observation_spec, list(self.group_map(env)), "observation")

    def info_spec(self, env: EnvBase) -> Composite | None:
        return _only(env.observation_spec, list(self.group_map(env)), "info")

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return "consensus_env"


class NoisyConsensusTask(Task):
    """One member per scenario preset; ``get_task()`` defaults to ``{"scenario": <preset>}``."""

    DELAY_RING10 = None
    FADING_RING10 = None
    HETERO_RING10 = None
    HETERO_STAR8 = None
    LEADER_RING10 = None
    LINK_FAILURE_RING10 = None
    RING10 = None
    SPEED_VS_ERROR = None
    UNKNOWN_SIGMA = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return NoisyConsensusClass

    def get_task(self, config: dict[str, Any] | None = None) -> TaskClass:
        """The task with ``config`` (``parallel_env`` keywords); default: this member's preset."""
        base = {"scenario": self.name.lower()}
        return NoisyConsensusClass(name=self.name, config={**base, **(config or {})})
