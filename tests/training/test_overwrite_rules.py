"""``--overwrite`` deletes what the tool wrote and nothing a user saved.

* a user's file inside one of the tool's folders (``compare``'s ``train/``)
  survives, while the tool's unlisted outputs there (a killed run's
  ``best_model.zip``, TensorBoard events) go;
* a file a user saves at the top of the folder while the run writes is not
  listed as the run's;
* a killed ``train`` listed its TensorBoard logs (and every other output)
  before writing them, so ``--overwrite`` leaves nothing of it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from training.outputs import atomic_write_text, record_output
from training.rundir import LOCK_NAME, MARKER, RunFolderError, claim_run_folder

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

#: A comparison killed while its learner trains in ``train/``: the model listed,
#: the library's files (a best model, TensorBoard events) written but not listed,
#: and a user's notebook saved into ``train/`` meanwhile.
_KILLED_COMPARE = """
import os, sys
from pathlib import Path
from training.outputs import atomic_write_text
from training.rundir import claim_run_folder
out = Path(sys.argv[1])
claim_run_folder(out, kind="compare", identity={})
atomic_write_text(out / "results.json", "{}")
claim_run_folder(out / "train", kind="train", identity={})
atomic_write_text(out / "train" / "model.zip", "m")
(out / "train" / "best_model.zip").write_text("b")
(out / "train" / "tb" / "ppo_1").mkdir(parents=True)
(out / "train" / "tb" / "ppo_1" / "events.out.tfevents.1.host.1.0").write_text("e")
(out / "train" / "notes.ipynb").write_text("my notes")
os._exit(9)
"""


def _left(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if not p.is_dir())


def test_a_users_file_inside_the_tools_train_folder_survives(tmp_path: Path, capfd) -> None:
    out = tmp_path / "ring10"
    proc = subprocess.run([sys.executable, "-c", _KILLED_COMPARE, str(out)], env=ENV, check=False)
    assert proc.returncode == 9
    with claim_run_folder(out, kind="compare", identity={}, overwrite=True) as folder:
        assert (out / "train" / "notes.ipynb").read_text() == "my notes"
        # The comparison claims its learner's folder again (the folder stays the tool's).
        with claim_run_folder(out / "train", kind="train", identity={}, overwrite=True):
            pass
    # The run's files, the unlisted best model and TensorBoard log of the killed learner: gone.
    assert _left(out) == [LOCK_NAME, MARKER, "train/.lock", "train/notes.ipynb", "train/run.json"]
    assert folder.kept == ["train/notes.ipynb"]
    assert "kept 1 file(s)" in capfd.readouterr().err


def test_a_file_saved_at_the_top_during_the_run_is_the_users(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with claim_run_folder(out, kind="evaluate", identity={}):
        atomic_write_text(out / "results.json", "{}")
        (out / "analysis.ipynb").write_text("my notes")  # saved while the run writes
        atomic_write_text(out / "table.md", "t")
    listed = json.loads((out / MARKER).read_text())["files"]
    with claim_run_folder(out, kind="evaluate", identity={}, overwrite=True) as folder:
        pass
    assert _left(out) == [LOCK_NAME, "analysis.ipynb", MARKER]
    assert listed == ["results.json", "table.md"]
    assert folder.kept == ["analysis.ipynb"]


def test_a_real_train_does_not_list_a_file_saved_beside_it(tmp_path: Path, tiny_config) -> None:
    """A notebook saved at the top of ``train``'s folder while it trains is not listed."""
    from stable_baselines3.common.callbacks import BaseCallback

    from training.learners.sb3 import train

    out = tmp_path / "run"

    class SaveNotes(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.num_timesteps >= 50 and not (out / "notes.ipynb").exists():
                (out / "notes.ipynb").write_text("my notes")
            return True

    cfg = tiny_config(out, total_timesteps=100, eval_every=0, checkpoint_every=10**9)
    train(cfg, callbacks=[SaveNotes()])
    marker = json.loads((out / MARKER).read_text())
    with claim_run_folder(out, kind="train", identity={}, overwrite=True):
        pass
    assert _left(out) == [LOCK_NAME, "notes.ipynb", MARKER]
    assert "notes.ipynb" not in marker["files"] and "tb" in marker["files"]


#: A tiny ``train`` killed mid-run (after its first checkpoint and evaluation).
_KILLED_TRAIN = """
import os, sys
from pathlib import Path
from stable_baselines3.common.callbacks import BaseCallback
from training.learners.sb3 import TrainConfig, train

class Kill(BaseCallback):
    def _on_step(self):
        if self.model.num_timesteps > 100:  # in the second rollout
            os._exit(9)
        return True

out, hp = Path(sys.argv[1]), Path(sys.argv[2])
cfg = TrainConfig(
    hyperparams=hp, scenario={"preset": "ring10", "horizon": 1.0, "substeps": 2}, out_dir=out,
    total_timesteps=400, n_envs=4, checkpoint_every=100, eval_every=50, eval_episodes=4,
    progress_bar=False, seed=3,
)
train(cfg, callbacks=[Kill()])
"""


def test_a_killed_trains_tensorboard_logs_are_removed_by_overwrite(
    tmp_path: Path, tiny_config
) -> None:
    out = tmp_path / "run"
    hp = Path(tiny_config(out).hyperparams)  # the tiny settings, as a file
    cmd = [sys.executable, "-c", _KILLED_TRAIN, str(out), str(hp)]
    proc = subprocess.run(cmd, env=ENV, check=False, cwd=tmp_path)
    assert proc.returncode == 9
    assert list((out / "tb").rglob("events.out.tfevents.*"))  # written before the kill
    assert (out / "checkpoints").is_dir() and (out / "eval").is_dir()
    with claim_run_folder(out, kind="train", identity={}, overwrite=True) as folder:
        pass
    assert _left(out) == [LOCK_NAME, MARKER]
    assert folder.kept == []


def test_a_librarys_folder_keeps_files_not_of_its_names(tmp_path: Path) -> None:
    """A folder a library fills (BenchMARL's) is cleared by its declared names."""
    out = tmp_path / "run"
    with claim_run_folder(out, kind="compare", identity={}):
        lib = out / "train" / "benchmarl"
        record_output(lib, is_dir=True, patterns=("*.pt", "*.csv"))
        (lib / "exp_1" / "checkpoints").mkdir(parents=True)
        (lib / "exp_1" / "checkpoints" / "checkpoint_10.pt").write_text("w")
        (lib / "exp_1" / "scalars.csv").write_text("s")
        (lib / "exp_1" / "notes.txt").write_text("mine")
    listed = json.loads((out / MARKER).read_text())
    assert listed["dirs"] == {"train/benchmarl": ["*.csv", "*.pt"]}
    assert "train/benchmarl/exp_1/scalars.csv" in listed["files"]  # listed at the end
    (out / "train" / "benchmarl" / "exp_1" / "late.pt").write_text("w")  # a killed rerun's
    with claim_run_folder(out, kind="compare", identity={}, overwrite=True) as folder:
        assert folder.kept == ["train/benchmarl/exp_1/notes.txt"]
    assert _left(out) == [LOCK_NAME, MARKER, "train/benchmarl/exp_1/notes.txt"]


def test_a_tampered_inner_manifest_stops_overwrite_before_any_deletion(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with claim_run_folder(out, kind="compare", identity={}):
        atomic_write_text(out / "results.json", "{}")
        with claim_run_folder(out / "train", kind="train", identity={}):
            atomic_write_text(out / "train" / "model.zip", "m")
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    inner = json.loads((out / "train" / MARKER).read_text())
    inner["files"].append("../../victim.txt")
    (out / "train" / MARKER).write_text(json.dumps(inner))
    before = _left(out)
    with pytest.raises(RunFolderError, match="outside"):
        claim_run_folder(out, kind="compare", identity={}, overwrite=True)
    assert _left(out) == before and victim.read_text() == "precious"


def test_a_learners_folder_holding_only_a_users_file_is_claimed(tmp_path: Path) -> None:
    """A comparison's ``train/`` that its ``--overwrite`` left holding a user's file
    (an earlier learner wrote there without a run folder of its own) is claimed again."""
    out = tmp_path / "run"
    with claim_run_folder(out, kind="compare", identity={}):
        (out / "train").mkdir()
        (out / "train" / "notes.ipynb").write_text("my notes")
        with claim_run_folder(out / "train", kind="train", identity={}, overwrite=True) as f:
            atomic_write_text(out / "train" / "model.zip", "m")
    assert f.kept == ["notes.ipynb"]
    assert (out / "train" / "notes.ipynb").read_text() == "my notes"
    # Outside a held run, a folder without run.json is never the tool's to claim.
    (out / "train" / MARKER).unlink()
    with pytest.raises(RunFolderError, match="not a consensus-env run folder"):
        claim_run_folder(out / "train", kind="train", identity={}, overwrite=True)
