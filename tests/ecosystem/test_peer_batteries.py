"""The peers' own conformance suites on every preset.

Gymnasium's and SB3's ``check_env`` (render check included), SB3's
``VecCheckNan`` over a short rollout, and PettingZoo's battery
(``parallel_api_test``, ``parallel_seed_test``, ``render_test``,
``max_cycles_test``, ``state_test`` and ``api_test`` on the AEC form).  The
presets are read from :data:`consensus_env.scenario.spec.PRESETS`, so a new
preset is tested by the peers automatically.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
)
from pettingzoo.utils.conversions import parallel_to_aec

import consensus_env  # noqa: F401  (registers the Gymnasium id)
from consensus_env.envs import noisy_consensus_v0
from consensus_env.envs.registration import GAIN_TUNING_ID as ENV_ID
from consensus_env.scenario.spec import PRESETS

PRESET_NAMES = sorted(PRESETS)
#: Short episodes keep the battery to seconds per preset (the checks are of
#: the API, not of long-run behaviour).


def short(preset: str, steps: int = 5) -> dict[str, float]:
    """A horizon of ``steps`` control intervals of ``preset`` (whatever its interval)."""
    return {"horizon": steps * PRESETS[preset].control_interval}


@pytest.fixture(params=PRESET_NAMES)
def preset(request: pytest.FixtureRequest) -> str:
    return request.param


# ------------------------------------------------------------- Gymnasium
def test_gymnasium_check_env_with_render(preset: str) -> None:
    from gymnasium.utils.env_checker import check_env

    env = gym.make(ENV_ID, scenario=preset, render_mode="rgb_array", **short(preset))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=False)


def test_sb3_check_env_and_vec_check_nan(preset: str) -> None:
    from stable_baselines3.common.env_checker import check_env
    from stable_baselines3.common.vec_env import VecCheckNan

    from consensus_env.envs.gain_tuning import GainTuningEnv
    from consensus_env.envs.sb3 import ConsensusVecEnv

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(GainTuningEnv(preset, **short(preset)), warn=True)
    venv = VecCheckNan(ConsensusVecEnv(preset, 3, **short(preset)), raise_exception=True)
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    low, high = venv.action_space.low, venv.action_space.high
    steps = 2 * PRESETS[preset].replace(**short(preset)).max_steps + 1  # crosses autoresets
    for _ in range(steps):
        venv.step(rng.uniform(low, high, (3, *venv.action_space.shape)).astype(np.float32))
    venv.close()


# ------------------------------------------------------------- PettingZoo
PROBE_WARNING = r"reset\(options=\.\.\.\): ignoring unknown option\(s\) 'options'; it accepts none"


def test_parallel_env_ignores_the_battery_probe_with_a_warning() -> None:
    env = noisy_consensus_v0.parallel_env(scenario="ring10", **short("ring10"))
    plain = noisy_consensus_v0.parallel_env(scenario="ring10", **short("ring10"))
    with pytest.warns(UserWarning, match="NoisyConsensus-v0 " + PROBE_WARNING):
        obs, _ = env.reset(seed=0, options={"options": 1})
    ref, _ = plain.reset(seed=0)
    assert all(np.array_equal(obs[a], ref[a]) for a in ref)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per key: the second probe is silent
        env.reset(seed=0, options={"options": 1})


def test_parallel_api_test(preset: str, run_unmodified: Any) -> None:
    env = noisy_consensus_v0.parallel_env(scenario=preset, **short(preset))
    run_unmodified(parallel_api_test, env, 40)


def test_parallel_seed_test(preset: str, run_unmodified: Any) -> None:
    run_unmodified(
        parallel_seed_test,
        functools.partial(noisy_consensus_v0.parallel_env, scenario=preset, **short(preset)),
        20,
    )


@pytest.mark.parametrize("form", ["parallel_to_aec", "env", "raw_env"])
def test_aec_api_test(preset: str, form: str, run_unmodified: Any) -> None:
    if form == "parallel_to_aec":
        env = parallel_to_aec(noisy_consensus_v0.parallel_env(scenario=preset, **short(preset)))
    else:
        env = getattr(noisy_consensus_v0, form)(scenario=preset, **short(preset))
    run_unmodified(api_test, env, num_cycles=20)


def test_render_test(preset: str, run_unmodified: Any) -> None:
    # render_test drives the AEC form in every declared mode ("rgb_array", "human").
    run_unmodified(
        render_test,
        functools.partial(noisy_consensus_v0.env, scenario=preset, **short(preset, 3)),
    )


def test_rgb_frames_keep_one_size(preset: str) -> None:
    env = noisy_consensus_v0.parallel_env(
        scenario=preset, render_mode="rgb_array", **short(preset)
    )
    env.reset(seed=0)
    shapes = {env.render().shape}
    while env.agents:
        env.step({a: env.action_space(a).sample() for a in env.agents})
        shapes.add(env.render().shape)
    assert len(shapes) == 1, shapes


class _PresetModule:
    """``noisy_consensus_v0`` bound to one preset (max_cycles_test takes a module)."""

    def __init__(self, preset: str) -> None:
        self.parallel_env = functools.partial(noisy_consensus_v0.parallel_env, scenario=preset)
        self.env = functools.partial(noisy_consensus_v0.env, scenario=preset)


def test_max_cycles_test(preset: str, run_unmodified: Any) -> None:
    run_unmodified(max_cycles_test, _PresetModule(preset))


def test_max_cycles_sets_the_episode_length() -> None:
    env = noisy_consensus_v0.parallel_env(max_cycles=7)
    assert env.scenario.max_steps == 7
    assert env.scenario.horizon == pytest.approx(7 * env.scenario.control_interval)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: env.action_space(a).sample() for a in env.agents})
        steps += 1
    assert steps == 7
    # Consistent horizon is accepted; a contradiction, or a bad value, is not.
    noisy_consensus_v0.parallel_env(max_cycles=7, horizon=0.7)
    with pytest.raises(ValueError, match="max_cycles"):
        noisy_consensus_v0.parallel_env(max_cycles=7, horizon=2.0)
    for bad in (0, -1, 2.5, True, "3"):
        with pytest.raises(ValueError, match="max_cycles"):
            noisy_consensus_v0.parallel_env(max_cycles=bad)


def test_state_test(preset: str, run_unmodified: Any) -> None:
    from pettingzoo.test import state_test

    par = noisy_consensus_v0.parallel_env(scenario=preset, **short(preset))
    run_unmodified(
        state_test,
        parallel_to_aec(par),
        noisy_consensus_v0.parallel_env(scenario=preset, **short(preset)),
    )
