"""Envs copy, pickle and run in subprocesses on every back end, and continue identically.

The oracle is a twin built and driven the same way that is never copied: a
copy taken mid-episode (``copy.deepcopy`` or a ``pickle`` round trip) must
continue bit for bit as the twin does, across an episode end; Gymnasium's
``AsyncVectorEnv`` and SB3's ``SubprocVecEnv`` (workers started by
``spawn``, so the env is pickled into them) must give what their in-process
counterparts ``SyncVectorEnv`` and ``DummyVecEnv`` give.
"""

from __future__ import annotations

import copy
import functools
import pickle
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from consensus_env.envs.gain_tuning import GainTuningEnv
from consensus_env.envs.parallel import NoisyConsensusParallelEnv
from consensus_env.envs.sb3 import ConsensusVecEnv
from consensus_env.envs.shared_policy import SharedPolicyVecEnv
from consensus_env.envs.vector import GainTuningVectorEnv

BACKENDS = ["numpy", "numba", "torch"]
#: Spawned workers import numpy, numba and torch afresh (about 20 s a case here):
#: the quick suite keeps the torch back end (whose module once refused to pickle).
SPAWNED = [
    pytest.param("numpy", marks=pytest.mark.slow),
    pytest.param("numba", marks=pytest.mark.slow),
    "torch",
]
SHORT = {"horizon": 0.5, "substeps": 3}  # 5 steps an episode: the runs cross resets


def _copy(env: Any, how: str) -> Any:
    return copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))


def _same(a: Any, b: Any) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _gym_drive(env: Any, rng: np.random.Generator, steps: int) -> list[Any]:
    """Steps with actions from ``rng``, resetting (without a seed) at each episode end."""
    out = []
    shape = env.action_space.shape
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, shape).astype(np.float32))
        out.append((obs, r, term, trunc, info.get("delta_sq")))
        if np.ndim(term) == 0 and (term or trunc):
            out.append(env.reset()[0])
    return out


def _sb3_drive(venv: Any, rng: np.random.Generator, steps: int) -> list[Any]:
    out = []
    n = venv.num_envs
    for _ in range(steps):
        a = rng.uniform(-1, 1, (n, *venv.action_space.shape)).astype(np.float32)
        obs, r, done, _ = venv.step(a)
        # DummyVecEnv stores rewards as float32, SubprocVecEnv passes the env's float64.
        out.append((obs, np.asarray(r, np.float32), done))
    return out


def _par_drive(env: NoisyConsensusParallelEnv, rng: np.random.Generator, steps: int) -> list:
    out = []
    for _ in range(steps):
        if not env.agents:
            out.append(env.reset()[0])
        acts = {
            a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents
        }
        obs, r, term, trunc, _ = env.step(acts)
        out.append((obs, r, term, trunc))
    return out


GYM_ENVS: dict[str, Callable[[str], Any]] = {
    "GainTuningEnv": lambda be: GainTuningEnv("unknown_sigma", backend=be, **SHORT),
    "GainTuningVectorEnv": lambda be: GainTuningVectorEnv(3, "unknown_sigma", backend=be, **SHORT),
}
SB3_ENVS: dict[str, Callable[[str], Any]] = {
    "ConsensusVecEnv": lambda be: ConsensusVecEnv("unknown_sigma", 3, backend=be, **SHORT),
    "SharedPolicyVecEnv": lambda be: SharedPolicyVecEnv("hetero_ring10", 2, backend=be, **SHORT),
}


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", sorted(GYM_ENVS))
def test_gymnasium_env_copies_continue_as_the_twin(name: str, backend: str, how: str) -> None:
    env, twin = GYM_ENVS[name](backend), GYM_ENVS[name](backend)
    env.reset(seed=3)
    twin.reset(seed=3)
    _same(
        _gym_drive(env, np.random.default_rng(0), 2), _gym_drive(twin, np.random.default_rng(0), 2)
    )
    clone = _copy(env, how)
    ref = _gym_drive(twin, np.random.default_rng(1), 9)
    _same(_gym_drive(clone, np.random.default_rng(1), 9), ref)
    _same(_gym_drive(env, np.random.default_rng(1), 9), ref)  # the original is untouched


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", sorted(SB3_ENVS))
def test_sb3_vec_env_copies_continue_as_the_twin(name: str, backend: str, how: str) -> None:
    venv, twin = SB3_ENVS[name](backend), SB3_ENVS[name](backend)
    for v in (venv, twin):
        v.seed(5)
        v.reset()
    _same(
        _sb3_drive(venv, np.random.default_rng(0), 2),
        _sb3_drive(twin, np.random.default_rng(0), 2),
    )
    clone = _copy(venv, how)
    ref = _sb3_drive(twin, np.random.default_rng(1), 9)
    _same(_sb3_drive(clone, np.random.default_rng(1), 9), ref)
    _same(_sb3_drive(venv, np.random.default_rng(1), 9), ref)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_parallel_env_copies_continue_as_the_twin(how: str) -> None:
    env = NoisyConsensusParallelEnv("hetero_ring10", **SHORT)
    twin = NoisyConsensusParallelEnv("hetero_ring10", **SHORT)
    env.reset(seed=2)
    twin.reset(seed=2)
    _same(
        _par_drive(env, np.random.default_rng(0), 2), _par_drive(twin, np.random.default_rng(0), 2)
    )
    clone = _copy(env, how)
    _same(
        _par_drive(clone, np.random.default_rng(1), 9),
        _par_drive(twin, np.random.default_rng(1), 9),
    )


def _make_single(backend: str) -> GainTuningEnv:
    return GainTuningEnv("unknown_sigma", backend=backend, **SHORT)


def _built(env: GainTuningEnv) -> GainTuningEnv:
    """An env factory that returns an env built in the parent (so the env itself is pickled)."""
    return env


def _factories(backend: str) -> list[Callable[[], GainTuningEnv]]:
    return [functools.partial(_built, _make_single(backend)) for _ in range(2)]


@pytest.mark.parametrize("backend", SPAWNED)
def test_async_vector_env_matches_sync(backend: str) -> None:
    from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv

    sync = SyncVectorEnv([functools.partial(_make_single, backend)] * 2)
    asyn = AsyncVectorEnv(_factories(backend), context="spawn")
    try:
        o1, _ = sync.reset(seed=11)
        o2, _ = asyn.reset(seed=11)
        _same(o1, o2)
        rng = np.random.default_rng(0)
        for _ in range(8):  # crosses the autoreset
            a = rng.uniform(-1, 1, sync.action_space.shape).astype(np.float32)
            _same(sync.step(a)[:4], asyn.step(a)[:4])
    finally:
        asyn.close()
        sync.close()


@pytest.mark.parametrize("backend", SPAWNED)
def test_subproc_vec_env_matches_dummy(backend: str) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    dummy = DummyVecEnv([functools.partial(_make_single, backend)] * 2)
    sub = SubprocVecEnv(_factories(backend), start_method="spawn")
    try:
        for v in (dummy, sub):
            v.seed(21)
        _same(dummy.reset(), sub.reset())
        _same(
            _sb3_drive(dummy, np.random.default_rng(0), 8),
            _sb3_drive(sub, np.random.default_rng(0), 8),
        )
    finally:
        sub.close()
        dummy.close()
