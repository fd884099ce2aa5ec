"""Tests of the parameter-sharing VecEnv and the policy adapter."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

from consensus_env import parallel_env
from consensus_env.envs.shared_policy import (
    SharedPolicyAdapter,
    SharedPolicyVecEnv,
    play,
)
from consensus_env.sim.dynamics import ConsensusSDE


def test_rows_equal_parallel_envs_including_autoreset() -> None:
    """Row b*N + i is agent i of ParallelEnv seeded seed + b, across an autoreset."""
    cfg = {"scenario": "hetero_star8", "horizon": 0.4}
    b, seed = 3, 20
    venv = SharedPolicyVecEnv(num_envs=b, seed=seed, **cfg)
    n = venv.num_agents
    assert venv.num_envs == b * n
    envs = [parallel_env(**cfg) for _ in range(b)]
    obs = venv.reset()
    pobs = [e.reset(seed=seed + k)[0] for k, e in enumerate(envs)]
    assert venv.observation_space == envs[0].observation_space("agent_0")
    rng = np.random.default_rng(0)
    steps = envs[0].scenario.max_steps
    for t in range(2 * steps + 1):
        for k in range(b):
            for i, a in enumerate(envs[k].possible_agents):
                np.testing.assert_array_equal(obs[k * n + i], pobs[k][a])
        acts = rng.uniform(-1, 1, (b * n, 1)).astype(np.float32)
        obs, rew, dones, infos = venv.step(acts)
        for k, e in enumerate(envs):
            po, pr, pterm, ptrunc, _ = e.step(
                {a: acts[k * n + i] for i, a in enumerate(e.possible_agents)}
            )
            ended = (t + 1) % steps == 0
            assert dones[k * n : (k + 1) * n].tolist() == [ended] * n
            for i, a in enumerate(e.possible_agents):
                assert rew[k * n + i] == pytest.approx(pr[a], rel=1e-6)
                if ended:
                    info = infos[k * n + i]
                    np.testing.assert_array_equal(info["terminal_observation"], po[a])
                    assert info["TimeLimit.truncated"] is True and info["diverged"] is False
                    assert ptrunc[a] and not pterm[a]
                else:
                    assert "terminal_observation" not in infos[k * n + i]
            pobs[k] = e.reset()[0] if ended else po  # unseeded reset continues the stream


def test_one_integrator_call_per_step(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    orig = ConsensusSDE.integrate

    def counting(self: ConsensusSDE, x: np.ndarray, *args: object, **kw: object) -> object:
        calls.append(x.shape[0])
        return orig(self, x, *args, **kw)

    monkeypatch.setattr(ConsensusSDE, "integrate", counting)
    venv = SharedPolicyVecEnv("hetero_ring10", num_envs=16, seed=0)
    venv.reset()
    calls.clear()
    for _ in range(3):
        venv.step(np.zeros((venv.num_envs, 1), np.float32))
    assert calls == [16, 16, 16]


def test_divergence_and_vec_api() -> None:
    venv = SharedPolicyVecEnv(
        "hetero_ring10",
        num_envs=2,
        seed=1,
        gain_low=40.0,
        gain_high=50.0,
        divergence_threshold=5.0,
    )
    assert venv.get_attr("render_mode") == [None] * venv.num_envs
    assert venv.env_is_wrapped(object, indices=[0, 1]) == [False, False]
    assert len(venv.seed(5)) == venv.num_envs
    venv.reset()
    for _ in range(50):
        _, rew, dones, infos = venv.step(np.ones((venv.num_envs, 1), np.float32))
        assert np.all(np.isfinite(rew))
        if dones.any():
            break
    assert dones.all()  # both episodes, every agent
    assert all(i["diverged"] and not i["TimeLimit.truncated"] for i in infos)


def test_seed_reproduces() -> None:
    v1 = SharedPolicyVecEnv("hetero_ring10", num_envs=2)
    v2 = SharedPolicyVecEnv("hetero_ring10", num_envs=2)
    v1.seed(3)
    v2.seed(3)
    np.testing.assert_array_equal(v1.reset(), v2.reset())
    a = np.full((v1.num_envs, 1), 0.3, np.float32)
    np.testing.assert_array_equal(v1.step(a)[0], v2.step(a)[0])
    assert not np.array_equal(v1.reset(), SharedPolicyVecEnv("hetero_ring10", 2, seed=4).reset())


def test_ppo_trains_and_plays_back() -> None:
    venv = VecMonitor(SharedPolicyVecEnv("hetero_star8", num_envs=4, seed=0, horizon=1.0))
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=256, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=2 * 16 * venv.num_envs)
    assert model.num_timesteps >= 2 * 16 * venv.num_envs
    env = parallel_env(scenario="hetero_star8", horizon=1.0)
    adapter = SharedPolicyAdapter(model)
    obs, _ = env.reset(seed=100)
    acts = adapter(obs)
    assert set(acts) == set(env.agents)
    expected, _ = model.predict(np.stack([obs[a] for a in env.agents]), deterministic=True)
    for k, a in enumerate(env.agents):
        assert env.action_space(a).contains(acts[a])
        np.testing.assert_array_equal(acts[a], expected[k])
    results = play(env, adapter, episodes=2, seed=100)
    assert [r["length"] for r in results] == [env.scenario.max_steps] * 2
    assert all(np.isfinite(r["return"]) and len(r["mean_gain"]) == 8 for r in results)
    with pytest.raises(TypeError, match="predict"):
        SharedPolicyAdapter(object())


def test_one_cli_trains_and_plays_back_the_shared_policy(
    tmp_path: pytest.TempPathFactory, capsys: pytest.CaptureFixture
) -> None:
    """``consensus-env train --env NoisyConsensus-v0`` then ``evaluate --policies model:``."""
    from training.cli import main

    out = tmp_path / "shared"
    train_args = [
        "train",
        "--env",
        "consensus_env/NoisyConsensus-v0",
        "--scenario",
        "hetero_star8",
    ]
    train_args += ["--timesteps", "64", "--n-envs", "2", "--eval-every", "0", "--no-progress"]
    assert main([*train_args, "--seed", "0", "--out", str(out)]) == 0
    policies = ["k_star", f"model:{out / 'model.zip'}"]
    assert main(["evaluate", "--scenario", "hetero_star8", "--policies", *policies,
                 "--episodes", "2", "--out", str(tmp_path / "eval")]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "k* (paper)" in text and "| model |" in text
