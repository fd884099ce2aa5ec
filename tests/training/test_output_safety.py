"""What runs write and read: only their own files deleted, atomic results, trusted pickles.

* ``--overwrite`` deletes what ``run.json`` lists as the run's, never a file
  saved into the folder afterwards (a user's notebook);
* a refused ``--out`` leaves nothing behind (no ``.lock``, no folder);
* a full disk (``RLIMIT_FSIZE``: writes past the limit fail with ``EFBIG``)
  leaves no truncated ``results.json`` in a folder that looks finished;
* a pickle is unpickled only when its run's ``run.json`` lists its SHA-256,
  or with ``--trust-pickles``; a crafted pickle beside a model never runs;
* every loader names the file it failed on.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from training import cli
from training.learners.sb3 import load_checkpoint_model, train
from training.outputs import (
    UntrustedPickleError,
    atomic_write_text,
    check_pickle_trusted,
    record_output,
)
from training.rundir import LOCK_NAME, MARKER, RunFolderError, claim_run_folder

ROOT = Path(__file__).resolve().parents[2]
FAST = {"horizon": 1.0, "substeps": 2}
#: The settings of the tiny run every test here trains or resumes (no evaluations).
TINY = {"total_timesteps": 200, "eval_every": 0}


class _Payload:
    """Unpickling this creates the file ``target`` (what a crafted pickle could do)."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (Path.write_text, (self.target, "pwned"))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, tiny_config) -> Path:
    """A tiny finished PPO run (with VecNormalize) and its checkpoints."""
    out = tmp_path_factory.mktemp("trained") / "run"
    train(tiny_config(out, **TINY))
    return out


# ------------------------------------------------------------- overwrite
def test_overwrite_keeps_a_file_the_tool_did_not_write(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with claim_run_folder(out, kind="evaluate", identity={}):
        atomic_write_text(out / "results.json", "{}")
        record_output(out / "plots", is_dir=True)
        (out / "plots").mkdir()
        (out / "plots" / "a.png").write_bytes(b"png")
        record_output(out / "plots" / "a.png")
    listed = json.loads((out / MARKER).read_text())["files"]
    assert sorted(listed) == ["plots", "plots/a.png", "results.json"]
    (out / "analysis.ipynb").write_text("my notes")  # saved after the run
    (out / "notes").mkdir()
    (out / "notes" / "todo.txt").write_text("keep")
    with claim_run_folder(out, kind="evaluate", identity={}, overwrite=True):
        assert not (out / "results.json").exists() and not (out / "plots").exists()
    assert (out / "analysis.ipynb").read_text() == "my notes"
    assert (out / "notes" / "todo.txt").read_text() == "keep"


def test_overwrite_refuses_a_listed_path_outside_the_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with claim_run_folder(out, kind="evaluate", identity={}):
        pass
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    marker = json.loads((out / MARKER).read_text())
    (out / "x").write_text("x")
    marker["files"] = ["../victim.txt"]
    (out / MARKER).write_text(json.dumps(marker))
    with pytest.raises(RunFolderError, match="outside"):
        claim_run_folder(out, kind="evaluate", identity={}, overwrite=True)
    assert victim.read_text() == "precious"


#: A comparison killed mid-run: its model written, the library's log and curve
#: (declared before they were written) half done, nothing listed at the end.
_KILLED_RUN = """
import os, sys
from pathlib import Path
from training.outputs import atomic_write_text, record_output
from training.rundir import claim_run_folder
out = Path(sys.argv[1])
claim_run_folder(out, kind="compare", identity={})
record_output(out / "train" / "tb", is_dir=True)
record_output(out / "train" / "learning_curve.csv")
claim_run_folder(out / "train", kind="train", identity={})
atomic_write_text(out / "train" / "model.zip", "m")
(out / "train" / "tb").mkdir()
(out / "train" / "tb" / "events.out.tfevents.1.host.1.0").write_text("e")
(out / "train" / "learning_curve.csv").write_text("c")
atomic_write_text(out / "results.json", "{}")
os._exit(9)
"""


def test_overwrite_after_a_killed_run_removes_its_files_and_keeps_a_users(
    tmp_path: Path,
) -> None:
    out = tmp_path / "ring10"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", _KILLED_RUN, str(out)], env=env, check=False)
    assert proc.returncode == 9 and (out / "train" / "tb").is_dir()
    (out / "analysis.ipynb").write_text("my notes")  # saved after the run
    with claim_run_folder(out, kind="compare", identity={}, overwrite=True):
        pass
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    assert left == [LOCK_NAME, "analysis.ipynb", MARKER]


# ------------------------------------------------------------- refusals
def test_a_refused_out_leaves_nothing_behind(tmp_path: Path) -> None:
    user = tmp_path / "user"
    user.mkdir()
    (user / "thesis.tex").write_text("precious")
    for kw in ({}, {"overwrite": True}):
        with pytest.raises(RunFolderError):
            claim_run_folder(user, kind="evaluate", identity={}, **kw)
        assert sorted(p.name for p in user.iterdir()) == ["thesis.tex"]
    done = tmp_path / "done"
    with claim_run_folder(done, kind="train", identity={"a": 1}):
        atomic_write_text(done / "model.zip", "m")
    (done / LOCK_NAME).unlink()
    with pytest.raises(RunFolderError, match=r"--resume: .*a: folder has 1"):
        claim_run_folder(done, kind="train", identity={"a": 2}, resume=True)
    assert not (done / LOCK_NAME).exists()


def test_commands_without_resume_are_not_told_to_pass_it(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sim"
    args = ["simulate", "--paths", "4", "--horizon", "0.2", "--out", str(out)]
    assert cli.main(args) == 0
    assert cli.main(args) != 0
    err = capsys.readouterr().err
    assert "--overwrite" in err and "--resume" not in err


# ------------------------------------------------------------- full disk
FULL_DISK = """
import resource, signal, sys
from training import cli
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))
sys.exit(cli.main(["evaluate", "--episodes", "3", "--policies", "k_star",
                   "--scenario", "ring10", "--out", sys.argv[1]]))
"""


def test_a_full_disk_leaves_no_truncated_results(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(out), "3000"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert proc.returncode != 0  # the run failed on the "full disk"
    results = out / "results.json"
    if results.exists():  # complete, or absent; never truncated
        json.loads(results.read_text())
    for p in out.iterdir():
        assert ".tmp-" not in p.name, p  # no temporary left behind
        if p.is_file() and p.name != LOCK_NAME:
            assert p.stat().st_size > 0, p


# ------------------------------------------------------------- pickles
def test_a_pickle_the_run_did_not_write_is_refused(trained: Path, tmp_path: Path) -> None:
    check_pickle_trusted(trained / "vecnormalize.pkl")  # listed by its run.json
    listed = json.loads((trained / MARKER).read_text())["sha256"]
    assert "vecnormalize.pkl" in listed
    assert any(k.startswith("checkpoints/") and k.endswith("state.pkl") for k in listed)
    # A model copied elsewhere with a crafted vecnormalize.pkl beside it.
    copy = tmp_path / "copied"
    copy.mkdir()
    for name in ("model.zip", "policy.json"):
        shutil.copy(trained / name, copy / name)
    hit = tmp_path / "pwned.txt"
    (copy / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(hit)))
    with pytest.raises(UntrustedPickleError, match=r"vecnormalize\.pkl.*--trust-pickles"):
        check_pickle_trusted(copy / "vecnormalize.pkl")
    out = tmp_path / "ev"
    args = ["evaluate", "--episodes", "2", "--policies", f"model:{copy / 'model.zip'}"]
    args += ["--scenario", str(_scenario_file(tmp_path)), "--out", str(out)]
    assert cli.main(args) != 0
    assert not hit.exists()
    # A listed pickle whose bytes changed is refused too.
    tampered = trained / "vecnormalize.pkl"
    original = tampered.read_bytes()
    try:
        tampered.write_bytes(original + b"\0")
        with pytest.raises(UntrustedPickleError, match="SHA-256 differs"):
            check_pickle_trusted(tampered)
    finally:
        tampered.write_bytes(original)
    # --trust-pickles is the user's explicit choice.
    check_pickle_trusted(copy / "vecnormalize.pkl", trust=True)


def _scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "sc.json"
    path.write_text(json.dumps({"preset": "ring10", **FAST}))
    return path


def test_evaluate_loads_the_runs_own_statistics(trained: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "ev"
    args = ["evaluate", "--episodes", "2", "--policies", f"model:{trained / 'model.zip'}"]
    args += ["--scenario", str(_scenario_file(tmp_path)), "--out", str(out)]
    assert cli.main(args) == 0, capsys.readouterr().err


def test_resume_refuses_a_replaced_state_pickle(
    trained: Path, tmp_path: Path, tiny_config
) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    marker = json.loads((run / MARKER).read_text())
    ck = sorted((run / "checkpoints").iterdir())[-1]
    hit = tmp_path / "pwned.txt"
    (ck / "state.pkl").write_bytes(pickle.dumps(_Payload(hit)))
    cfg = tiny_config(run, **{**TINY, "total_timesteps": 300})
    assert marker["kind"] == "train"
    (run / "model.zip").unlink()  # resume from the last checkpoint
    with pytest.raises(UntrustedPickleError, match=r"state\.pkl"):
        train(cfg, resume=True)
    assert not hit.exists()


# ------------------------------------------------------------- loaders
def test_loaders_name_the_file_they_failed_on(tmp_path: Path) -> None:
    from training.learners.mappo import load_mappo_policy

    notmodel = tmp_path / "notmodel.zip"
    with zipfile.ZipFile(notmodel, "w") as z:
        z.writestr("hello.txt", "not a model")
    with pytest.raises(ValueError, match=r"notmodel\.zip"):
        load_checkpoint_model("ppo", notmodel)
    pytest.importorskip("torchrl")
    run = tmp_path / "mappo"
    run.mkdir()
    pt = run / "mappo.pt"
    pt.write_bytes(b"garbage, not torch")
    meta = {"algo": "mappo", "obs_dim": 3, "act_dim": 1, "n_agents": 2, "env_kwargs": {}}
    (run / "policy.json").write_text(json.dumps(meta))  # no "config"
    with pytest.raises(ValueError, match=r"policy\.json.*config"):
        load_mappo_policy(pt)
    (run / "policy.json").write_text(json.dumps({**meta, "config": {}}))
    with pytest.raises(ValueError, match=r"mappo\.pt are corrupt"):
        load_mappo_policy(pt)
    import torch

    torch.save({"critic": {}}, pt)
    with pytest.raises(ValueError, match=r"mappo\.pt hold no 'actor'"):
        load_mappo_policy(pt)


def test_a_corrupt_state_pickle_is_named(trained: Path, tmp_path: Path, tiny_config) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    ck = sorted((run / "checkpoints").iterdir())[-1]
    (ck / "state.pkl").write_bytes(b"\x80\x05corrupt")
    cfg = tiny_config(run, **{**TINY, "total_timesteps": 300}, trust_pickles=True)
    (run / "model.zip").unlink()
    with pytest.raises(ValueError, match=r"state\.pkl is corrupt"):
        train(cfg, resume=True)


def test_a_model_whose_policy_json_names_another_algorithm(trained: Path, tmp_path: Path) -> None:
    from consensus_env.scenario.spec import get_scenario
    from training.compare.run import load_rl_policy

    copy = tmp_path / "sac"
    copy.mkdir()
    shutil.copy(trained / "model.zip", copy / "model.zip")
    meta = json.loads((trained / "policy.json").read_text())
    (copy / "policy.json").write_text(json.dumps({**meta, "algo": "sac", "normalize": False}))
    with pytest.raises(ValueError, match=r"model file .*sac/model\.zip is corrupt or not a sac"):
        load_rl_policy(copy / "model.zip", None, get_scenario("ring10", **FAST))
