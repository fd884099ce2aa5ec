"""Native vector twin: bit-for-bit equivalence with the single env, autoreset, reset_mask."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from consensus_env.envs.gain_tuning import GainTuningEnv
from consensus_env.envs.vector import GainTuningVectorEnv
from consensus_env.sim.dynamics import ConsensusSDE

# 4-step episodes so that 13 steps cross several autoresets.
SHORT = {"horizon": 0.4}
CASES = [
    {},
    {"observation": "measurements"},
    {"action_mode": "matrix", "state_dim": 2},
    {"scenario": "unknown_sigma"},
    # diverging sub-envs: termination inside the batch
    {"gain_low": 0.0, "gain_high": 40.0, "sigma": 1.5},
]


def single_trajectory(
    kwargs: dict, seed: int, actions: np.ndarray, mode: AutoresetMode
) -> tuple[list, list]:
    """The single env driven like sub-env ``i`` of a vector env in ``mode``."""
    env = GainTuningEnv(**SHORT, **kwargs)
    obs, info = env.reset(seed=seed)
    steps = [(obs, 0.0, False, False, info)]
    finals = []
    pending = False
    for a in actions:
        if pending:
            obs, info = env.reset()
            steps.append((obs, 0.0, False, False, info))
            pending = False
            continue
        obs, r, term, trunc, info = env.step(a)
        if term or trunc:
            if mode is AutoresetMode.SAME_STEP:
                finals.append((obs, info))
                obs, info = env.reset()
            else:
                pending = True
        steps.append((obs, r, term, trunc, info))
    return steps, finals


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("kwargs", CASES)
def test_sub_env_i_reproduces_single_env_bit_for_bit(kwargs: dict, mode: AutoresetMode) -> None:
    b, seed, n_steps = 5, 40, 13
    venv = GainTuningVectorEnv(b, autoreset_mode=mode, **SHORT, **kwargs)
    dim = venv.single_action_space.shape[0]
    actions = np.random.default_rng(0).uniform(-1.1, 1.1, (n_steps, b, dim)).astype(np.float32)
    obs, info = venv.reset(seed=seed)
    vsteps = [(obs, np.zeros(b), np.zeros(b, bool), np.zeros(b, bool), info)]
    for t in range(n_steps):
        vsteps.append(venv.step(actions[t]))
    ended = 0
    for i in range(b):
        steps, finals = single_trajectory(kwargs, seed + i, actions[:, i], mode)
        fin = iter(finals)
        for t, (s, v) in enumerate(zip(steps, vsteps, strict=True)):
            where = f"sub-env {i}, step {t}"
            np.testing.assert_array_equal(s[0], v[0][i], err_msg=where)
            assert s[1] == v[1][i] and s[2] == v[2][i] and s[3] == v[3][i], where
            vinfo = venv.sub_env_info(v[4], i)
            assert vinfo.keys() == s[4].keys()
            for key in s[4]:
                np.testing.assert_array_equal(s[4][key], vinfo[key], err_msg=f"{where} {key}")
            if mode is AutoresetMode.SAME_STEP and t > 0 and (v[2][i] or v[3][i]):
                f_obs, f_info = next(fin)
                assert v[4]["_final_obs"][i]
                np.testing.assert_array_equal(f_obs, v[4]["final_obs"][i])
                assert f_info["delta_sq"] == v[4]["final_info"]["delta_sq"][i]
                ended += 1
            ended += int(mode is AutoresetMode.NEXT_STEP and bool(v[2][i] or v[3][i]))
    assert ended >= b  # autoresets were exercised


def test_list_seeds_and_make_vec_seed_offsets() -> None:
    venv = GainTuningVectorEnv(3)
    obs_list, _ = venv.reset(seed=[7, 3, 9])
    for i, s in enumerate([7, 3, 9]):
        np.testing.assert_array_equal(obs_list[i], GainTuningEnv().reset(seed=s)[0])
    with pytest.raises(ValueError, match="length"):
        venv.reset(seed=[1, 2])


def test_next_step_autoreset_semantics() -> None:
    venv = GainTuningVectorEnv(2, horizon=0.2)
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    venv.reset(seed=0)
    a = np.zeros((2, 1), dtype=np.float32)
    venv.step(a)
    _, _, _, trunc, _ = venv.step(a)
    assert trunc.all()
    obs, rew, term, trunc, info = venv.step(a)
    assert not term.any() and not trunc.any()
    np.testing.assert_array_equal(rew, 0.0)
    np.testing.assert_array_equal(obs[:, 2], 0.0)  # time fraction restarts
    np.testing.assert_array_equal(info["time"], 0.0)


def test_reset_mask_resets_only_masked_envs() -> None:
    a = np.full((4, 1), 0.1, dtype=np.float32)
    ref = GainTuningVectorEnv(4)
    ref.reset(seed=10)
    venv = GainTuningVectorEnv(4)
    venv.reset(seed=10)
    for _ in range(3):
        ref.step(a)
        venv.step(a)
    mask = np.array([False, True, False, True])
    obs, info = venv.reset(seed=100, options={"reset_mask": mask})
    np.testing.assert_array_equal(info["_sigma"], mask)
    # masked sub-env i is the single env seeded 100 + i (SyncVectorEnv's convention)
    np.testing.assert_array_equal(obs[1], GainTuningEnv().reset(seed=101)[0])
    np.testing.assert_array_equal(obs[3], GainTuningEnv().reset(seed=103)[0])
    # unmasked sub-envs are untouched and carry on exactly as without the partial reset
    r_obs, r_rew, *_ = ref.step(a)
    v_obs, v_rew, *_ = venv.step(a)
    np.testing.assert_array_equal(r_obs[~mask], v_obs[~mask])
    np.testing.assert_array_equal(r_rew[~mask], v_rew[~mask])
    assert not np.array_equal(r_obs[mask], v_obs[mask])
    for bad, err in [
        (np.array([True, False]), ValueError),
        (np.zeros(4, dtype=bool), ValueError),
        (np.ones(4, dtype=int), TypeError),
        ([True] * 4, TypeError),
    ]:
        with pytest.raises(err):
            venv.reset(options={"reset_mask": bad})


def test_disabled_autoreset_requires_manual_reset() -> None:
    venv = GainTuningVectorEnv(2, horizon=0.1, autoreset_mode="Disabled")
    venv.reset(seed=0)
    a = np.zeros((2, 1), dtype=np.float32)
    assert venv.step(a)[3].all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(a)
    venv.reset(options={"reset_mask": np.array([True, True])})
    venv.step(a)


def test_one_integrator_call_per_step() -> None:
    venv = GainTuningVectorEnv(16)
    venv.reset(seed=0)
    calls = []
    original = ConsensusSDE.integrate

    def counting(self, *args, **kwargs):
        calls.append(np.shape(args[0])[0])
        return original(self, *args, **kwargs)

    with mock.patch.object(ConsensusSDE, "integrate", counting):
        venv.step(np.zeros((16, 1), dtype=np.float32))
    assert calls == [16]


def test_vector_rejects_bad_actions() -> None:
    venv = GainTuningVectorEnv(3)
    venv.reset(seed=0)
    bad = np.zeros((3, 1), dtype=np.float32)
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 1), dtype=np.float32))


def test_vector_render() -> None:
    venv = GainTuningVectorEnv(2, render_mode="rgb_array", horizon=0.2)
    venv.reset(seed=0)
    venv.step(np.zeros((2, 1), dtype=np.float32))
    frames = venv.render()
    assert len(frames) == 2 and all(f.dtype == np.uint8 and f.ndim == 3 for f in frames)


def _sub_env_trajectory(backend: str, seeds: list[int], which: int, steps: int) -> list[bytes]:
    """Observations, rewards and ends of sub-env ``which`` in a batch seeded ``seeds``."""
    env = GainTuningVectorEnv(len(seeds), scenario="ring10", horizon=1.0, backend=backend)
    obs, _ = env.reset(seed=seeds)
    out = [obs[which].tobytes()]
    rng = np.random.default_rng(11)  # the same actions for the episode whatever its batch
    for _ in range(steps):
        a = np.zeros((len(seeds), 1), np.float32)
        a[which] = rng.uniform(-1.0, 1.0, 1)
        obs, rew, term, trunc, _ = env.step(a)
        out += [obs[which].tobytes(), np.float64(rew[which]).tobytes()]
        out.append(bytes([bool(term[which]), bool(trunc[which])]))
    return out


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_an_episode_does_not_depend_on_the_episodes_beside_it(backend: str) -> None:
    """The stream contract: episode ``b`` draws only from its own generator (seeded by
    its own seed), so its trajectory is the same alone, first, last or in a larger batch."""
    if backend == "torch":
        pytest.importorskip("torch")
    alone = _sub_env_trajectory(backend, [42], 0, 25)  # crosses an autoreset (10 steps)
    assert _sub_env_trajectory(backend, [42, 7, 8], 0, 25) == alone
    assert _sub_env_trajectory(backend, [3, 5, 9, 42], 3, 25) == alone
    assert _sub_env_trajectory(backend, [1, 42], 1, 25) != _sub_env_trajectory(
        backend, [1, 43], 1, 25
    )
