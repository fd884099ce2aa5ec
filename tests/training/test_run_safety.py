"""Training runs and their folders: no mixed run, no lost history, no stale model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from training.learners.eval_history import BEST_META
from training.learners.sb3 import train
from training.rundir import RunFolderError

FAST = {"horizon": 1.0, "substeps": 2}


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_train_refuses_a_used_folder_and_overwrite_removes_the_old_run(
    tmp_path: Path, tiny_config
) -> None:
    out = tmp_path / "run"
    train(tiny_config(out, total_timesteps=200))
    before = _snapshot(out)
    with pytest.raises(RunFolderError, match="not empty"):
        train(tiny_config(out, seed=4))
    assert _snapshot(out) == before
    train(tiny_config(out, seed=4, total_timesteps=100, checkpoint_every=10**9), overwrite=True)
    # The first run's later checkpoints are gone, not mixed into the second run:
    # the only checkpoint is the second run's end-of-run state.
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step_100"]
    assert json.loads((out / "config.json").read_text())["seed"] == 4


def test_failed_resume_changes_nothing(tmp_path: Path, interrupt_at, tiny_config) -> None:
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(tiny_config(out), callbacks=[interrupt_at(250)])
    before = _snapshot(out)
    other = {"preset": "ring10", **FAST, "sigma": 0.3}
    with pytest.raises(
        RunFolderError, match=r"scenario\.sigma: folder has 0\.5, this run has 0\.3"
    ):
        train(tiny_config(out, scenario=other), resume=True)
    with pytest.raises(RunFolderError, match="n_envs: folder has 4, this run has 2"):
        train(tiny_config(out, n_envs=2), resume=True)
    with pytest.raises(RunFolderError, match="algo"):
        train(tiny_config(out, algo="sac"), resume=True)
    assert _snapshot(out) == before


def test_resume_keeps_eval_history_and_never_replaces_a_better_best_model(
    tmp_path: Path, interrupt_at, tiny_config
) -> None:
    full = train(tiny_config(tmp_path / "full"))
    out = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        train(tiny_config(out), callbacks=[interrupt_at(250)])
    with np.load(out / "eval" / "evaluations.npz") as d:
        cut_steps = d["timesteps"].tolist()
    assert cut_steps  # evaluated before the interruption
    # Pretend the interrupted run had found an unbeatable model.
    (out / "best_model.zip").write_bytes((out / "best_model.zip").read_bytes())
    best_bytes = (out / "best_model.zip").read_bytes()
    (out / BEST_META).write_text(json.dumps({"mean_reward": 1e9, "timesteps": 200}))
    train(tiny_config(out), resume=True)
    assert (out / "best_model.zip").read_bytes() == best_bytes
    with (
        np.load(out / "eval" / "evaluations.npz") as a,
        np.load(tmp_path / "full" / "eval" / "evaluations.npz") as b,
    ):
        # The log holds the evaluations of before and after the interruption,
        # at the same steps and with the same results as the uninterrupted run.
        np.testing.assert_array_equal(a["timesteps"], b["timesteps"])
        np.testing.assert_array_equal(a["results"], b["results"])
    assert full.best_model_path is not None


def test_compare_writes_under_out_whatever_the_scenario_name(tmp_path: Path) -> None:
    from consensus_env.scenario.spec import get_scenario
    from training.compare.run import compare

    sc = get_scenario("ring10", name="../../escape", **FAST)
    out = tmp_path / "deep" / "out"
    res = compare(sc, budget=60, timesteps=100, episodes=2, out_dir=out, progress_bar=False)
    assert res.out_dir == out / "escape"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["deep"]
    assert sorted(p.name for p in (tmp_path / "deep").iterdir()) == ["out"]
    summary = (res.out_dir / "summary.json").read_text()
    assert "Infinity" not in summary and "NaN" not in summary
    # A rerun is refused (no stale best_model.zip is evaluated); --overwrite starts afresh.
    with pytest.raises(RunFolderError, match="not empty"):
        compare(sc, budget=60, timesteps=100, episodes=2, out_dir=out, progress_bar=False)
    stale = res.out_dir / "train" / "best_model.zip"  # as an earlier, longer run left it
    stale.write_bytes((res.out_dir / "train" / "model.zip").read_bytes())
    again = compare(
        sc, budget=60, timesteps=100, episodes=2, out_dir=out, progress_bar=False, overwrite=True
    )
    assert again.summary["model"] == "train/model.zip"  # relative to the results folder
    assert not stale.exists()


def test_mappo_cli_claims_its_folder(tmp_path: Path, capsys) -> None:
    """``train --algo mappo`` follows the run-folder rules: bad settings write nothing,
    a second run into the folder is refused, ``--overwrite`` replaces it."""
    pytest.importorskip("torchrl")
    from training.cli import main

    sc = tmp_path / "s.yaml"
    sc.write_text("preset: hetero_ring10\nhorizon: 0.5\nsubsteps: 5\n")
    hp = tmp_path / "h.yml"
    hp.write_text(
        "consensus_env/NoisyConsensus-v0:\n  frames_per_batch: 50\n  minibatch_size: 25\n"
        "  num_epochs: 1\n  num_envs: 5\n"
    )
    out = tmp_path / "run"
    base = ["train", "--algo", "mappo", "--env", "consensus_env/NoisyConsensus-v0"]
    base += ["--scenario", str(sc), "--timesteps", "500"]
    argv = [*base, "--hyperparams", str(hp)]
    bad = tmp_path / "bad.yml"
    bad.write_text(hp.read_text() + "  gamma: 2.0\n")
    assert main([*base, "--hyperparams", str(bad), "--out", str(out)]) == 2
    assert "gamma must be a number in [0.0, 1.0], found 2.0" in capsys.readouterr().err
    assert not out.exists()
    assert main([*argv, "--out", str(out)]) == 0
    assert json.loads((out / "run.json").read_text())["identity"]["algo"] == "mappo"
    stamp = (out / "mappo.pt").stat().st_mtime_ns
    assert main([*argv, "--out", str(out)]) == 2
    assert "is not empty" in capsys.readouterr().err
    assert (out / "mappo.pt").stat().st_mtime_ns == stamp
    assert main([*argv, "--out", str(out), "--overwrite"]) == 0
