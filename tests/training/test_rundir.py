"""Run folders: one run per folder, locks, resume checks, names from files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from training.cli import main
from training.outputs import atomic_write_text, record_output
from training.rundir import (
    MARKER,
    RunFolderError,
    claim_run_folder,
    inside,
    json_safe,
    path_component,
    strict_json_dumps,
)


def _strict_load(text: str):
    def bad(token: str):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=bad)


def test_fresh_folder_is_claimed_and_a_second_run_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b"
    with claim_run_folder(out, kind="train", identity={"x": 1}) as f:
        (out / "model.zip").write_text("m")
        assert not f.resumed
    marker = json.loads((out / MARKER).read_text())
    assert marker["kind"] == "train" and marker["run_id"] == f.run_id
    with pytest.raises(RunFolderError, match=r"not empty.*--resume.*--overwrite"):
        claim_run_folder(out, kind="train", identity={"x": 1})
    assert (out / "model.zip").read_text() == "m"


def test_overwrite_replaces_only_run_folders(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with claim_run_folder(out, kind="simulate", identity={}):
        atomic_write_text(out / "old.txt", "old")  # the tool's writers list what they write
        record_output(out / "sub", is_dir=True)
        (out / "sub").mkdir()
    with claim_run_folder(out, kind="simulate", identity={}, overwrite=True) as f:
        assert not (out / "old.txt").exists() and not (out / "sub").exists()
    assert json.loads((out / MARKER).read_text())["run_id"] == f.run_id
    # A folder this tool did not write is never emptied.
    user = tmp_path / "user"
    user.mkdir()
    (user / "thesis.tex").write_text("precious")
    with pytest.raises(RunFolderError, match="not a consensus-env run folder"):
        claim_run_folder(user, kind="simulate", identity={}, overwrite=True)
    assert (user / "thesis.tex").read_text() == "precious"


def test_resume_checks_identity_and_changes_nothing_on_mismatch(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with claim_run_folder(out, kind="train", identity={"scenario": "ring10", "n_envs": 4}) as f:
        pass
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(RunFolderError, match="n_envs: folder has 4, this run has 8"):
        claim_run_folder(
            out, kind="train", identity={"scenario": "ring10", "n_envs": 8}, resume=True
        )
    with pytest.raises(RunFolderError, match="holds a 'train' run"):
        claim_run_folder(out, kind="compare", identity={}, resume=True)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    with claim_run_folder(
        out, kind="train", identity={"scenario": "ring10", "n_envs": 4}, resume=True
    ) as g:
        assert g.resumed and g.run_id == f.run_id
    with pytest.raises(FileNotFoundError, match="no run to continue"):
        claim_run_folder(tmp_path / "none", kind="train", identity={}, resume=True)
    assert not (tmp_path / "none").exists()
    with pytest.raises(RunFolderError, match="exclude each other"):
        claim_run_folder(out, kind="train", identity={}, resume=True, overwrite=True)


def test_lock_refuses_a_concurrent_writer(tmp_path: Path) -> None:
    out = tmp_path / "run"
    first = claim_run_folder(out, kind="train", identity={})
    try:
        with pytest.raises(RunFolderError, match="in use by another run"):
            claim_run_folder(out, kind="train", identity={}, resume=True)
    finally:
        first.release()
    claim_run_folder(out, kind="train", identity={}, resume=True).release()


def test_a_failure_before_any_output_undoes_the_claim(tmp_path: Path) -> None:
    out = tmp_path / "new" / "run"
    with pytest.raises(ValueError, match="late"), claim_run_folder(out, kind="x", identity={}):
        raise ValueError("late validation error")
    assert not (tmp_path / "new").exists()
    with claim_run_folder(out, kind="x", identity={}):
        pass


def test_not_a_folder(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(RunFolderError, match=r"--out: .* is not a folder"):
        claim_run_folder(f, kind="x", identity={})
    with pytest.raises(RunFolderError, match="is not a folder"):
        claim_run_folder(f / "sub", kind="x", identity={})


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("ring10", "ring10"),
        ("../..", None),
        ("/abs/path", "abs_path"),
        ("a/../b", "a_.._b"),
        (".hidden", "hidden"),
        ("", None),
        ("é", None),
    ],
)
def test_path_component(name: str, expected: str | None) -> None:
    if expected is None:
        with pytest.raises(ValueError, match="no usable folder name"):
            path_component(name)
    else:
        got = path_component(name)
        assert got == expected and "/" not in got and got not in (".", "..")
    with pytest.raises(TypeError, match="must be a string"):
        path_component(3)


def test_inside(tmp_path: Path) -> None:
    assert inside(tmp_path, tmp_path / "a" / "b") == (tmp_path / "a" / "b").resolve()
    with pytest.raises(ValueError, match="outside"):
        inside(tmp_path / "a", tmp_path / "a" / ".." / "b")


def test_strict_json() -> None:
    data = {"a": float("inf"), "b": [float("nan"), -float("inf"), 1.5], "c": Path("x")}
    assert json_safe(data)["b"] == [None, "-inf", 1.5]
    assert _strict_load(strict_json_dumps(data)) == {
        "a": "inf",
        "b": [None, "-inf", 1.5],
        "c": "x",
    }


def test_simulate_refuses_to_overwrite_and_writes_strict_json(tmp_path: Path, capsys) -> None:
    argv = ["simulate", "--paths", "8", "--horizon", "0.5", "--out", str(tmp_path / "s")]
    assert main(argv) == 0
    first = (tmp_path / "s" / "summary.json").read_text()
    _strict_load(first)
    assert main([*argv, "--seed", "5"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (tmp_path / "s" / "summary.json").read_text() == first
    assert main([*argv, "--seed", "5", "--overwrite"]) == 0
    # A diverging gain: non-finite summary values become null / "inf", never bare tokens.
    assert main([*argv, "--gain", "1e6", "--overwrite"]) == 0
    _strict_load((tmp_path / "s" / "summary.json").read_text())


def test_simulate_bad_step_arguments(tmp_path: Path, capsys) -> None:
    out = tmp_path / "s"
    assert main(["simulate", "--horizon", "1", "--dt", "5", "--out", str(out)]) == 2
    assert "dt must be <= horizon" in capsys.readouterr().err
    assert main(["simulate", "--horizon", "1e9", "--dt", "1e-9", "--out", str(out)]) == 2
    assert "max_steps" in capsys.readouterr().err
    assert not out.exists()  # nothing written before the arguments were valid


def test_evaluate_refuses_a_used_folder(tmp_path: Path, capsys) -> None:
    out = tmp_path / "e"
    argv = ["evaluate", "--policies", "k_star", "--episodes", "2", "--out", str(out)]
    assert main(argv) == 0
    assert main(argv) == 2
    assert "not empty" in capsys.readouterr().err
    assert main([*argv, "--overwrite"]) == 0


def test_sweep_name_from_file_stays_one_component(tmp_path: Path, monkeypatch) -> None:
    from training.sweeps.run import run_sweep
    from training.sweeps.spec import parse_sweep

    monkeypatch.chdir(tmp_path)
    spec = parse_sweep(
        {
            "name": "../../escape",
            "runs": [{"kind": "montecarlo", "paths": 4, "horizon": 0.2, "dt": 0.05}],
        }
    )
    res = run_sweep(spec, executor="serial", progress=False)
    assert res.out_dir == Path("results/sweeps/escape")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


def test_lock_holds_across_processes(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    code = (
        "import sys, time\n"
        "from training.rundir import claim_run_folder\n"
        f"f = claim_run_folder({str(out)!r}, kind='train', identity={{}})\n"
        "print('claimed', flush=True)\n"
        "time.sleep(60)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env)
    try:
        assert proc.stdout.readline().strip() == b"claimed"
        with pytest.raises(RunFolderError, match=f"in use by another run \\(pid {proc.pid}\\)"):
            claim_run_folder(out, kind="train", identity={}, resume=True)
    finally:
        proc.kill()
        proc.wait()
    time.sleep(0.05)
    # The kernel dropped the dead process's lock: no stale lock.
    claim_run_folder(out, kind="train", identity={}, resume=True).release()
