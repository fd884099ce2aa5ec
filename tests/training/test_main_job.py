"""The main job as a user runs it: ``consensus-env compare`` at its real evaluation size.

A tiny training budget, but every row (the safety layer included) evaluated on the
default 1,000 common-random-number episodes, the bootstrap intervals, the plots and
the files; then an interrupted comparison resumed without retraining.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from training.cli import main

EPISODES = 1000  # the default of ``compare --episodes``: the size users run


def _compare(out: Path, *extra: str) -> int:
    return main(
        [
            "compare",
            "--budget",
            "60",
            "--timesteps",
            "3200",
            "--out",
            str(out),
            "--no-progress",
            *extra,
        ]
    )


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("main_job")
    assert _compare(out) == 0
    return out / "ring10"


def test_every_row_on_the_default_episodes_and_every_file(finished: Path, capsys) -> None:
    summary = json.loads((finished / "summary.json").read_text())
    results = json.loads((finished / "results.json").read_text())
    rows = {r["policy"] for r in results["policies"]}
    assert results["episodes"] == EPISODES
    assert {"k* (paper)", "exact-optimal constant", "PPO", "PPO + safety layer"} <= rows
    for name in ("table.md", "results.csv", "disagreement.png", "gains.png", "trained.json"):
        assert (finished / name).stat().st_size > 0, name
    # Training aside, the job's phases (exact baselines, seven rows on 1,000 episodes,
    # bootstrap intervals) stay far inside the minute that the README promises.
    t = summary["timings_seconds"]
    assert t["baselines"] + t["evaluation"] < 60, t


def test_resume_reuses_the_finished_training(finished: Path) -> None:
    model = finished / "train" / "model.zip"
    stamp = model.stat().st_mtime_ns
    before = json.loads((finished / "results.json").read_text())
    (finished / "summary.json").unlink()  # as if the evaluation had been interrupted
    assert _compare(finished.parent, "--resume") == 0
    assert model.stat().st_mtime_ns == stamp  # not retrained
    after = json.loads((finished / "results.json").read_text())
    means = [[r["mean_return"] for r in res["policies"]] for res in (before, after)]
    assert means[0] == means[1]
    assert (finished / "summary.json").is_file()


def test_a_refusal_names_only_options_the_command_has(tmp_path: Path) -> None:
    from training.rundir import RunFolderError, claim_run_folder

    (tmp_path / "user.txt").write_text("mine")
    for kind, resumable in (("evaluate", False), ("compare", True)):
        with pytest.raises(RunFolderError) as err:
            with claim_run_folder(tmp_path, kind=kind, identity={}):
                pass
        assert ("--resume" in str(err.value)) is resumable and "--overwrite" in str(err.value)
