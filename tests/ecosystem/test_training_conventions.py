"""Training and CLI conventions: VecEnv-row sizing, resume from the latest
state, progress bars on one stream, ``--version``/``--help``, relative paths."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from training.learners.sb3 import TrainConfig, load_checkpoint_model, train

HP = """
consensus_env/GainTuning-v0:
  policy: 'MlpPolicy'
  n_steps: 50
  batch_size: 100
  n_epochs: 2
  policy_kwargs: "dict(net_arch=[16, 16])"
consensus_env/NoisyConsensus-v0:
  policy: 'MlpPolicy'
  n_steps: 50
  batch_size: 1000
  n_epochs: 1
  policy_kwargs: "dict(net_arch=[16, 16])"
"""


def _cfg(tmp: Path, name: str, **kw) -> TrainConfig:
    hp = tmp / "hp.yml"
    hp.write_text(HP)
    base = dict(
        hyperparams=hp,
        out_dir=tmp / name,
        total_timesteps=800,
        n_envs=4,
        checkpoint_every=300,
        eval_every=0,
        progress_bar=False,
        seed=3,
        scenario={"name": "short", "horizon": 1.0},
    )
    base.update(kw)
    return TrainConfig(**base)


def _params(path: Path) -> list[torch.Tensor]:
    return [p.detach().clone() for p in load_checkpoint_model("ppo", path).policy.parameters()]


def test_noisy_consensus_eval_and_batch_count_vecenv_rows(tmp_path: Path) -> None:
    # 2 episodes x 10 agents = 20 rows; a rollout is 50 x 20 = 1,000 row-steps.
    cfg = _cfg(
        tmp_path,
        "shared",
        env_id="consensus_env/NoisyConsensus-v0",
        scenario={"name": "hetero", "horizon": 1.0},  # ring of 10
        n_envs=2,
        total_timesteps=2000,
        eval_every=1000,
        eval_episodes=2,
        checkpoint_every=10**9,
    )
    res = train(cfg)
    assert res.timesteps == 2000
    evals = np.load(tmp_path / "shared" / "eval" / "evaluations.npz")
    assert evals["timesteps"].tolist() == [1000, 2000]  # one evaluation per 1,000 rows
    assert res.best_model_path is not None and res.best_model_path.exists()
    assert load_checkpoint_model("ppo", res.model_path).batch_size == 1000  # not 50 x 2


def _tb_steps(run_dir: Path) -> dict[str, list[int]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    steps: dict[str, list[int]] = {}
    for events in sorted(run_dir.rglob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events))
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            steps.setdefault(tag, []).extend(e.step for e in acc.Scalars(tag))
    return steps


def test_resume_extends_a_finished_run_from_its_final_state(tmp_path: Path) -> None:
    full = train(_cfg(tmp_path, "full"))
    short = train(_cfg(tmp_path, "ext", total_timesteps=400))
    assert short.timesteps == 400
    # Rollouts are 200 steps and checkpoints every 300: no periodic checkpoint
    # falls before the end, so the end-of-run state is the only (and latest) one.
    ckpts = sorted(p.name for p in (tmp_path / "ext" / "checkpoints").iterdir())
    assert ckpts == ["step_400"]
    resumed = train(_cfg(tmp_path, "ext", total_timesteps=800), resume=True)
    assert resumed.timesteps == 800
    for a, b in zip(_params(full.model_path), _params(resumed.model_path), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # nothing redone, nothing lost
    steps = _tb_steps(tmp_path / "ext" / "tb")
    assert steps, "TensorBoard logs were written"
    for tag, seen in steps.items():
        assert len(seen) == len(set(seen)), f"{tag} logged twice at some step: {sorted(seen)}"
    assert max(max(s) for s in steps.values()) == 800


def test_resume_with_nothing_left_to_do(tmp_path: Path) -> None:
    done = train(_cfg(tmp_path, "done", total_timesteps=400))
    again = train(_cfg(tmp_path, "done", total_timesteps=400), resume=True)
    assert again.timesteps == 400
    for a, b in zip(_params(done.model_path), _params(again.model_path), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_budgeted_progress_bar_shows_the_budget_on_stderr(tmp_path: Path, capsys) -> None:
    train(_cfg(tmp_path, "bar", total_timesteps=10**9, budget_seconds=1.0, progress_bar=True))
    out, err = capsys.readouterr()
    assert "train (budget)" in err and "/1 s" in err
    assert "1000000000" not in err.replace(",", "")
    assert "train" not in out  # stdout is left to results


def test_step_progress_bar_counts_steps(tmp_path: Path, capsys) -> None:
    train(_cfg(tmp_path, "steps", total_timesteps=400, progress_bar=True))
    _, err = capsys.readouterr()
    assert "400/400" in err


def test_sweep_bar_goes_to_the_same_stream(capsys) -> None:
    from training.progress import progress_bar

    bar = progress_bar(3, desc="sweep", unit="run")
    bar.update(3)
    bar.close()
    out, err = capsys.readouterr()
    assert "3/3" in err and out == ""


# ------------------------------------------------------------------- CLI
def test_version_and_help_defaults(capsys) -> None:
    from training.cli import main, package_version

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"consensus-env {package_version()}"
    for command, expected in [
        ("train", ["(default: ppo)", "(default: 50000)", "(default: runs/train)"]),
        ("compare", ["(default: 300.0)", "(default: 1000)"]),
        ("sweep", ["SWEEP.yml"]),
    ]:
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        for item in expected:
            assert item in text, (command, item)


# ------------------------------------------------------- relative paths
def test_compare_summary_paths_are_relative(tmp_path: Path) -> None:
    from consensus_env.scenario.spec import get_scenario
    from training.compare.run import compare

    sc = get_scenario("ring10", horizon=1.0, control_interval=0.1, substeps=5)
    res = compare(sc, budget=60, timesteps=200, episodes=4, out_dir=tmp_path, progress_bar=False)
    summary = json.loads((res.out_dir / "summary.json").read_text())
    for path in [summary["model"], *summary["files"]]:
        assert not Path(path).is_absolute(), path
        assert (res.out_dir / path).is_file(), path


def test_committed_compare_summaries_hold_no_absolute_paths() -> None:
    root = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "compare"
    summaries = sorted(root.glob("*/summary.json"))
    assert summaries
    for p in summaries:
        data = json.loads(p.read_text())
        for path in [data["model"], *data["files"]]:
            assert not Path(path).is_absolute(), (p, path)
