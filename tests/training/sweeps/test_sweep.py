"""Sweeps: file validation, deterministic ids, a Ray sweep with a failure, --resume."""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from training.cli import main
from training.rundir import RunFolderError, claim_run_folder
from training.sweeps.run import load_metrics, run_sweep
from training.sweeps.spec import load_sweep, parse_sweep

MC = {"kind": "montecarlo", "paths": 64, "horizon": 2.0, "dt": 0.02}

FOUR_RUNS = """
name: four
defaults:
  kind: montecarlo
  montecarlo: {paths: 64, horizon: 2.0, dt: 0.02, seed: 3}
  train_eval: {total_timesteps: 256, n_envs: 4, evaluation: {episodes: 8}}
runs:
  - {sigma: 0.3}
  - {sigma: 0.5, gain: 1.5}
  - {kind: train_eval, scenario: ring10}
  - {scenario: no_such_scenario}
"""


# ----------------------------------------------------------------- the file
def test_grid_is_the_cartesian_product_in_file_order() -> None:
    spec = parse_sweep(
        {"defaults": MC, "grid": {"sigma": [0.3, 0.5, 0.7], "seed": [0, 1]}}, default_name="g"
    )
    assert [(r.params["sigma"], r.params["seed"]) for r in spec.runs] == [
        (s, k) for s in (0.3, 0.5, 0.7) for k in (0, 1)
    ]
    assert all(r.params["paths"] == 64 for r in spec.runs)
    assert spec.runs[0].label == {"sigma": 0.3, "seed": 0}


def test_run_ids_are_deterministic_and_depend_on_parameters_only() -> None:
    a = parse_sweep({"defaults": MC, "grid": {"sigma": [0.3, 0.5]}})
    b = parse_sweep({"defaults": MC, "grid": {"sigma": [0.3, 0.5]}})
    assert [r.run_id for r in a.runs] == [r.run_id for r in b.runs]
    assert len({r.run_id for r in a.runs}) == 2
    # Writing out a default or a resource does not change the id; a parameter does.
    explicit = parse_sweep({"runs": [{**MC, "sigma": 0.3, "seed": 0, "num_cpus": 2}]})
    assert explicit.runs[0].run_id.split("-")[-1] == a.runs[0].run_id.split("-")[-1]
    other = parse_sweep({"runs": [{**MC, "sigma": 0.3, "seed": 1}]})
    assert other.runs[0].run_id.split("-")[-1] != a.runs[0].run_id.split("-")[-1]
    assert explicit.runs[0].num_cpus == 2.0


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"runs": [{**MC, "sigmaa": 0.3}]}, r"unknown key\(s\) \['sigmaa'\]; valid keys are"),
        ({"runs": [MC], "grids": {}}, r"unknown top-level key\(s\) \['grids'\]"),
        ({"runs": [{"kind": "train"}]}, "kind: expected one of"),
        ({"runs": [{**MC, "paths": "many"}]}, "paths: expected int"),
        ({"runs": [{**MC, "paths": True}]}, "paths: expected int"),
        ({"runs": [{**MC, "gain": "huge"}]}, "gain: expected a number, 'k_star'"),
        ({"defaults": MC, "grid": {"sigma": []}}, "grid: sigma: expected a non-empty list"),
        ({"defaults": MC}, "expected a `grid` mapping and/or a `runs` list"),
        ({"runs": [MC, dict(MC)]}, "repeats runs"),
        (
            {"runs": [{"kind": "train_eval", "evaluation": {"episode": 3}}]},
            r"evaluation: unknown key\(s\) \['episode'\]",
        ),
        ({"runs": [{**MC, "num_cpus": -1}]}, "num_cpus: expected a number >= 0"),
        ([1, 2], "top level: expected a mapping"),
    ],
)
def test_bad_sweep_files_are_rejected_clearly(data, message) -> None:
    with pytest.raises(ValueError, match=message):
        parse_sweep(data)


def test_yaml_is_read_with_the_safe_loader(tmp_path: Path) -> None:
    path = tmp_path / "evil.yml"
    path.write_text("runs: !!python/object/apply:os.system ['echo hacked']\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_sweep(path)
    with pytest.raises(FileNotFoundError, match="sweep file not found"):
        load_sweep(tmp_path / "missing.yml")


def test_bundled_sweep_files_parse() -> None:
    root = Path(__file__).resolve().parents[3] / "training" / "sweeps"
    files = sorted(root.glob("*.yml"))
    assert any(f.name == "tiny.yml" for f in files)
    for f in files:
        assert load_sweep(f).runs


def test_sweep_without_ray_says_how_to_install(tmp_path, monkeypatch, capsys) -> None:
    path = tmp_path / "s.yml"
    path.write_text(FOUR_RUNS)
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert 'pip install -e ".[ray]"' in err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------ serial engine
def test_a_rerun_and_overwrite_keep_a_users_files(tmp_path: Path) -> None:
    """A retried run drops only its earlier attempt's files; ``--overwrite`` deletes
    the sweep's files and keeps what a user saved into its run folders or beside them."""
    out = tmp_path / "sweep"
    spec = parse_sweep({"defaults": MC, "grid": {"sigma": [0.3, 0.5]}})
    run_sweep(spec, out, executor="serial", progress=False)
    first = spec.runs[0].run_id
    (out / first / "notes.md").write_text("mine")
    (out / "notes.md").write_text("mine too")
    (out / first / "metrics.json").unlink()  # the run is incomplete: --resume reruns it
    again = run_sweep(spec, out, executor="serial", progress=False, resume=True)
    assert again.executed == [first]
    assert (out / first / "notes.md").read_text() == "mine"
    with claim_run_folder(out, kind="sweep", identity={}, overwrite=True):
        pass
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert left == [".lock", f"{first}/notes.md", "notes.md", "run.json"]


def test_incomplete_or_missing_metrics_are_rerun_on_resume(tmp_path: Path) -> None:
    spec = parse_sweep({"defaults": MC, "grid": {"sigma": [0.3, 0.5, 0.7]}})
    first = run_sweep(spec, tmp_path, executor="serial", progress=False)
    assert first.executed == [r.run_id for r in spec.runs] and not first.failed
    a, b, c = (tmp_path / r.run_id / "metrics.json" for r in spec.runs)
    a.write_text(a.read_text()[:50])  # a driver killed mid-write (without the atomic rename)
    b.unlink()
    with pytest.raises(RunFolderError, match="--resume"):
        run_sweep(spec, tmp_path, executor="serial", progress=False)
    again = run_sweep(spec, tmp_path, executor="serial", progress=False, resume=True)
    assert again.skipped == [spec.runs[2].run_id]
    assert again.executed == [spec.runs[0].run_id, spec.runs[1].run_id]
    assert all(load_metrics(p.parent) is not None for p in (a, b, c))


def test_one_sweep_per_folder_and_one_writer_at_a_time(tmp_path: Path) -> None:
    spec = parse_sweep({"name": "a", "defaults": MC, "grid": {"sigma": [0.3, 0.5]}})
    out = tmp_path / "out"
    run_sweep(spec, out, executor="serial", progress=False)
    assert json.loads((out / "run.json").read_text())["kind"] == "sweep"
    ident = {"name": "a", "search": "grid", "metric": None, "mode": None}
    # A second writer while the first holds the folder (here: a claim of this process).
    with claim_run_folder(out, kind="sweep", identity=ident, resume=True):
        with pytest.raises(RunFolderError, match="in use by another run"):
            run_sweep(spec, out, executor="serial", progress=False, resume=True)
        with pytest.raises(RunFolderError, match="in use by another run"):
            run_sweep(spec, out, executor="serial", progress=False, overwrite=True)
    # Another sweep cannot resume into it, nor start in it without --overwrite.
    other = parse_sweep({"name": "b", "defaults": MC, "grid": {"sigma": [0.7]}})
    with pytest.raises(RunFolderError, match="name: folder has 'a', this run has 'b'"):
        run_sweep(other, out, executor="serial", progress=False, resume=True)
    with pytest.raises(RunFolderError, match=r"not empty.*--overwrite"):
        run_sweep(other, out, executor="serial", progress=False)
    res = run_sweep(other, out, executor="serial", progress=False, overwrite=True)
    assert sorted(p.parent.name for p in out.glob("*/metrics.json")) == res.executed
    # A folder of another command is never a sweep folder.
    with pytest.raises(RunFolderError, match="holds a 'sweep' run, not a 'train' run"):
        claim_run_folder(out, kind="train", identity={}, resume=True)
    # --resume needs a sweep to continue.
    with pytest.raises(FileNotFoundError, match="no run to continue"):
        run_sweep(spec, tmp_path / "fresh", executor="serial", progress=False, resume=True)


# --------------------------------------------------------------- on Ray
@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _rows(out: Path) -> dict[str, dict[str, str]]:
    with open(out / "results.csv", newline="") as fh:
        return {row["run_id"]: row for row in csv.DictReader(fh)}


def test_four_run_sweep_on_ray_records_failure_and_resumes(tmp_path, local_ray, capsys) -> None:
    from consensus_env.scenario.spec import get_scenario
    from consensus_env.sim.dynamics import simulate

    path = tmp_path / "four.yml"
    path.write_text(FOUR_RUNS)
    out = tmp_path / "out"
    spec = load_sweep(path)
    ids = [r.run_id for r in spec.runs]
    # One failing run: the sweep goes on, and the exit status says something failed.
    assert main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 1
    assert "4 runs executed (1 failed), 0 skipped" in capsys.readouterr().out

    rows = _rows(out)
    assert list(rows) == ids  # one row per run, in sweep order
    assert [rows[i]["status"] for i in ids] == ["ok", "ok", "ok", "failed"]
    bad = rows[ids[3]]
    assert "unknown scenario preset 'no_such_scenario'" in bad["error"]
    assert "ValueError" in (out / ids[3] / "traceback.txt").read_text()
    md = (out / "results.md").read_text()
    assert "4 runs: 3 ok, 1 failed" in md and all(i in md for i in ids)

    # The Monte Carlo runs ran the parameters they were given (same seed: bit-identical).
    for run in spec.runs[:2]:
        rec = load_metrics(out / run.run_id)
        assert rec["host"].rsplit(":", 1)[1] != str(os.getpid())  # in a Ray worker
        sc = get_scenario("ring10", sigma=run.params["sigma"])
        net = sc.build_network(np.random.default_rng(0))
        k_star = 10 / (2 * 9 * run.params["sigma"] ** 2)
        gain = k_star if run.params["gain"] == "k_star" else run.params["gain"]
        ref = simulate(net, sc.build_noise(net), gain, paths=64, horizon=2.0, dt=0.02, seed=3)
        assert rec["metrics"]["k_star"] == pytest.approx(k_star, rel=1e-12)
        assert rec["metrics"]["gain"] == pytest.approx(gain, rel=1e-12)
        assert rec["metrics"]["msd_final_relative"] == ref.msd[-1] / ref.msd[0]
        assert float(rows[run.run_id]["msd_final_relative"]) == pytest.approx(
            ref.msd[-1] / ref.msd[0], rel=1e-9
        )
    # The train+evaluate run left its model and its evaluation on CRN episodes.
    te = load_metrics(out / ids[2])["metrics"]
    assert (out / ids[2] / "train" / "model.zip").is_file()
    assert (out / ids[2] / "eval" / "table.md").is_file()
    assert te["train_timesteps"] >= 256
    assert te["paired_diff"] == pytest.approx(te["rl_mean_return"] - te["k_star_mean_return"])
    for metric in ("msd_final_relative", "paired_diff", "rl_mean_return"):
        assert (out / "plots" / f"{metric}.png").stat().st_size > 1000

    # Without --resume the folder is protected; with it, the 3 complete runs are
    # skipped (files untouched) and the failed one is retried (attempt 2).
    assert main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 2
    stamps = {i: (out / i / "metrics.json").stat().st_mtime_ns for i in ids[:3]}
    res = run_sweep(path, out, resume=True, progress=False)
    assert res.skipped == ids[:3]
    assert res.executed == res.failed == [ids[3]]
    assert {i: (out / i / "metrics.json").stat().st_mtime_ns for i in ids[:3]} == stamps
    assert json.loads((out / ids[3] / "metrics.json").read_text())["attempt"] == 2
    assert list(_rows(out)) == ids  # the table still lists every run


def test_verify_kind_and_a_job_error_in_process(tmp_path: Path, monkeypatch) -> None:
    from types import SimpleNamespace

    import consensus_env.verify as verify

    calls = []

    def fake(out_dir: Path, quick: bool, seed: int = 0):
        calls.append((quick, seed))
        out_dir.mkdir(parents=True)
        (out_dir / "report.md").write_text("# report\n")
        checks = [SimpleNamespace(verdict=v) for v in ("holds", "holds", "fails")]
        return verify.VerificationReport(checks=checks, out_dir=out_dir, elapsed=0.5)

    monkeypatch.setattr(verify, "run_verification", fake)
    spec = parse_sweep(
        {"runs": [{"kind": "verify", "seed": 4}, {"kind": "train_eval", "algo": "sac"}]}
    )
    res = run_sweep(spec, tmp_path, executor="serial", progress=False)
    ok, bad = (load_metrics(tmp_path / r.run_id) for r in spec.runs)
    assert calls == [(True, 4)]
    assert ok["metrics"] == {
        "checks": 3,
        "holds": 2,
        "holds_but_loose": 0,
        "fails": 1,
        "verify_seconds": 0.5,
    }
    assert (tmp_path / spec.runs[0].run_id / "verify" / "report.md").is_file()
    assert res.failed == [spec.runs[1].run_id]
    assert "evaluates PPO models only" in bad["error"]
