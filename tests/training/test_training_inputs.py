"""Training and evaluation inputs that used to be ignored or to crash."""

from __future__ import annotations

from pathlib import Path

import pytest

from consensus_env.scenario.spec import get_scenario
from training.cli import main
from training.hyperparams import load_hyperparams
from training.learners.sb3 import TrainConfig, TrainResult, train

ENV = "consensus_env/GainTuning-v0"
FAST = {"horizon": 1.0, "substeps": 2}


def _hp(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "hp.yml"
    p.write_text(f"{ENV}:\n" + "".join(f"  {line}\n" for line in body.strip().splitlines()))
    return p


def test_env_kwargs_are_refused_not_dropped(tmp_path: Path) -> None:
    hp = _hp(tmp_path, "policy: MlpPolicy\nenv_kwargs:\n  sigma: 0.9")
    with pytest.raises(ValueError, match=r"env_kwargs .* not applied"):
        load_hyperparams("ppo", ENV, hp)


@pytest.mark.parametrize("value", ["1e999", "-5", "many"])
def test_bad_n_timesteps(tmp_path: Path, value: str) -> None:
    hp = _hp(tmp_path, f"policy: MlpPolicy\nn_timesteps: {value}")
    with pytest.raises(ValueError, match="n_timesteps"):
        load_hyperparams("ppo", ENV, hp)


@pytest.mark.parametrize("field", ["eval_every", "checkpoint_every", "eval_episodes"])
def test_negative_schedule_values_are_refused(tmp_path: Path, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        train(TrainConfig(out_dir=tmp_path / "r", **{field: -5}))
    assert not (tmp_path / "r").exists()


def test_cli_eval_every_negative(tmp_path: Path, capsys) -> None:
    assert main(["train", "--eval-every", "-5", "--out", str(tmp_path / "r")]) == 2
    assert "eval_every must be an integer >= 0, found -5" in capsys.readouterr().err


def test_sb3_assertion_becomes_a_clear_error(tmp_path: Path) -> None:
    hp = _hp(tmp_path, "policy: MlpPolicy\nn_steps: 1\nbatch_size: 1")
    cfg = TrainConfig(
        hyperparams=hp,
        out_dir=tmp_path / "r",
        n_envs=1,
        total_timesteps=10,
        progress_bar=False,
        scenario={"preset": "ring10", **FAST},
    )
    with pytest.raises(ValueError, match="hyperparameters rejected by PPO"):
        train(cfg)
    assert not (tmp_path / "r").exists()  # the claim was undone


def _tiny_run(tmp_path: Path, hp_body: str) -> TrainResult:
    """32 steps of PPO in 2 envs of the fast ring10 (settings ``hp_body``) into ``r``."""
    hp = _hp(tmp_path, hp_body)
    return train(
        TrainConfig(
            hyperparams=hp,
            out_dir=tmp_path / "r",
            n_envs=2,
            total_timesteps=32,
            eval_every=0,
            progress_bar=False,
            scenario={"preset": "ring10", **FAST},
        )
    )


def test_missing_vecnormalize_is_an_error(tmp_path: Path) -> None:
    from training.compare.run import load_rl_policy

    res = _tiny_run(
        tmp_path,
        'policy: MlpPolicy\nnormalize: "dict(norm_obs=True, norm_reward=False)"\n'
        "n_steps: 16\nbatch_size: 32\nn_epochs: 1",
    )
    sc = get_scenario("ring10", **FAST)
    load_rl_policy(res.model_path, res.vecnormalize_path, sc)
    res.vecnormalize_path.unlink()
    with pytest.raises(ValueError, match=r"statistics .* are missing"):
        load_rl_policy(res.model_path, res.vecnormalize_path, sc)
    bad = tmp_path / "r" / "vecnormalize.pkl"
    bad.write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match="corrupt"):
        load_rl_policy(res.model_path, bad, sc)


def test_cli_os_errors_name_the_path(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["simulate", "--paths", "4", "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "not a folder" in err
    assert main(["evaluate", "--policies", f"model:{tmp_path / 'nope.zip'}"]) == 2
    assert "not found" in capsys.readouterr().err


def test_model_on_another_scenario_is_a_clear_error(tmp_path: Path) -> None:
    from training.compare.run import load_rl_policy

    res = _tiny_run(tmp_path, "policy: MlpPolicy\nn_steps: 16\nbatch_size: 32")
    other = get_scenario("ring10", action_mode="matrix", state_dim=2, **FAST)
    with pytest.raises(ValueError, match="evaluate it on the scenario it was trained on"):
        load_rl_policy(res.model_path, None, other)
