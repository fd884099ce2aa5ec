"""Python's convention for arguments: an unexpected keyword is a TypeError naming it.

A bad *value* stays a ValueError.  TorchRL's ``GymEnv`` relies on the
convention: it passes ``frameskip`` and drops it only on a TypeError worded
as Python's (``"got an unexpected keyword argument 'frameskip'"``); then
``GymEnv("consensus_env/GainTuning-v0")`` passes ``check_env_specs``, alone
and with ``num_envs``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

import consensus_env
from consensus_env.envs import noisy_consensus_v0
from consensus_env.envs.gain_tuning import GainTuningEnv, make_scenario
from consensus_env.envs.registration import GAIN_TUNING_ID
from consensus_env.envs.sb3 import ConsensusVecEnv
from consensus_env.envs.shared_policy import SharedPolicyVecEnv
from consensus_env.envs.vector import GainTuningVectorEnv
from consensus_env.scenario.spec import Scenario, resolve_scenario

ROOT = Path(__file__).resolve().parents[2]

CONSTRUCTORS: dict[str, Callable[..., Any]] = {
    "GainTuningEnv": lambda **kw: GainTuningEnv("ring10", **kw),
    "GainTuningVectorEnv": lambda **kw: GainTuningVectorEnv(2, "ring10", **kw),
    "gym.make": lambda **kw: gym.make(GAIN_TUNING_ID, **kw),
    "gym.make_vec": lambda **kw: gym.make_vec(GAIN_TUNING_ID, 2, **kw),
    "parallel_env": lambda **kw: noisy_consensus_v0.parallel_env(**kw),
    "env": lambda **kw: noisy_consensus_v0.env(**kw),
    "raw_env": lambda **kw: noisy_consensus_v0.raw_env(**kw),
    "make_parallel": lambda **kw: consensus_env.make_parallel(**kw),
    "ConsensusVecEnv": lambda **kw: ConsensusVecEnv("ring10", 2, **kw),
    "SharedPolicyVecEnv": lambda **kw: SharedPolicyVecEnv("hetero_ring10", 2, **kw),
    "make_scenario": lambda **kw: make_scenario("ring10", **kw),
    "resolve_scenario": lambda **kw: resolve_scenario("ring10", **kw),
}


@pytest.mark.parametrize("name", sorted(CONSTRUCTORS))
def test_unexpected_keyword_is_a_type_error_in_pythons_words(name: str) -> None:
    with pytest.raises(TypeError, match=r"got an unexpected keyword argument 'frameskip'"):
        CONSTRUCTORS[name](frameskip=4)


@pytest.mark.parametrize("name", sorted(CONSTRUCTORS))
def test_a_bad_value_stays_a_value_error(name: str) -> None:
    with pytest.raises(ValueError, match="sigma") as info:
        CONSTRUCTORS[name](sigma=-1.0)
    assert not isinstance(info.value, TypeError)


def test_file_and_mapping_keys_stay_value_errors() -> None:
    # A key of a scenario file or mapping is data, not a keyword of a call.
    with pytest.raises(ValueError, match="unknown scenario key") as info:
        Scenario.from_dict({"sigmaa": 0.5})
    assert not isinstance(info.value, TypeError)


def test_torchrl_gymenv_passes_check_env_specs() -> None:
    pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(GAIN_TUNING_ID, scenario="ring10", horizon=1.0)
    check_env_specs(env, seed=0)
    env.close()


def test_torchrl_gymenv_with_num_envs_passes_check_env_specs(tmp_path: Path) -> None:
    """As a user's script runs it: TorchRL spawns the workers, which import the script."""
    pytest.importorskip("torchrl")
    script = tmp_path / "torchrl_gymenv.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import consensus_env  # registers the ids (also in TorchRL's spawned workers)
            from torchrl.envs import GymEnv
            from torchrl.envs.utils import check_env_specs

            if __name__ == "__main__":
                env = GymEnv({GAIN_TUNING_ID!r}, num_envs=2, horizon=1.0)
                check_env_specs(env, seed=0)
                assert tuple(env.batch_size) == (2,), env.batch_size
                env.close()
                print("CHECKED")
            """
        )
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env
    )
    assert out.returncode == 0 and "CHECKED" in out.stdout, out.stderr[-3000:]
