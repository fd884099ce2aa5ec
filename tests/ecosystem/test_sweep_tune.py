"""Sweeps on Ray Tune: the Tune experiment, FailureConfig retries,
``Tuner.restore`` on --resume, Optuna search, and the plots left out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from training.sweeps.run import load_metrics, run_sweep
from training.sweeps.spec import parse_sweep

MC = {"kind": "montecarlo", "paths": 32, "horizon": 1.0, "dt": 0.05, "seed": 1}


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.tune")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_grid_runs_as_tune_trials(tmp_path: Path, local_ray, monkeypatch) -> None:
    from ray import tune

    # A scenario file named relative to the working folder (a trial runs elsewhere).
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sc.yml").write_text("preset: ring10\nsigma: 0.4\n")
    spec = parse_sweep({"defaults": MC, "grid": {"sigma": [0.3, 0.5], "scenario": ["sc.yml"]}})
    res = run_sweep(spec, tmp_path / "out", progress=False)
    tmp_path = tmp_path / "out"
    assert res.executed == [r.run_id for r in spec.runs] and not res.failed
    assert load_metrics(tmp_path / spec.runs[0].run_id)["params"]["scenario"] == "sc.yml"
    exp = tmp_path / "tune"
    assert tune.Tuner.can_restore(str(exp))
    frame = res.tune_results.get_dataframe()  # ray.tune.ResultGrid
    assert sorted(frame["sweep_run_id"]) == sorted(res.executed)
    for _, row in frame.iterrows():  # Tune's results are the runs' records
        rec = load_metrics(tmp_path / row["sweep_run_id"])
        assert row["msd_final_relative"] == rec["metrics"]["msd_final_relative"]
        assert row["config/run/params/sigma"] == rec["params"]["sigma"]


def test_failure_config_retries_a_failing_run(tmp_path: Path, local_ray) -> None:
    spec = parse_sweep({"runs": [{**MC, "scenario": "no_such_scenario"}, MC]})
    res = run_sweep(spec, tmp_path, progress=False, max_failures=2)
    bad, good = (load_metrics(tmp_path / r.run_id) for r in spec.runs)
    assert bad["status"] == "failed" and bad["attempt"] == 3  # 1 + max_failures
    assert good["status"] == "ok" and good["attempt"] == 1
    assert res.failed == [spec.runs[0].run_id]
    with pytest.raises(ValueError, match="max_failures"):
        run_sweep(spec, tmp_path / "x", max_failures=-1)


def test_resume_restores_the_experiment_and_reruns_a_removed_run(
    tmp_path: Path, local_ray
) -> None:
    import shutil

    spec = parse_sweep({"defaults": MC, "grid": {"sigma": [0.3, 0.5, 0.7]}})
    first = run_sweep(spec, tmp_path, progress=False)
    assert len(first.executed) == 3
    kept, gone = spec.runs[0].run_id, spec.runs[1].run_id
    stamp = (tmp_path / kept / "metrics.json").stat().st_mtime_ns
    shutil.rmtree(tmp_path / gone)
    again = run_sweep(spec, tmp_path, progress=False, resume=True)
    assert again.executed == [gone]
    assert sorted(again.skipped) == sorted([kept, spec.runs[2].run_id])
    assert (tmp_path / kept / "metrics.json").stat().st_mtime_ns == stamp
    assert load_metrics(tmp_path / gone)["status"] == "ok"
    assert (tmp_path / "tune-2").is_dir()  # the removed run ran in a new experiment


def test_a_search_metric_no_run_reports_is_named(tmp_path: Path, local_ray) -> None:
    """Tune stops with a TuneError holding the whole result dict; the sweep names the
    metric and lists those the runs report (a one-line CLI error, not a traceback)."""
    pytest.importorskip("optuna")
    spec = parse_sweep({"defaults": MC, "grid": {"sigma": [0.3, 0.6]}})
    with pytest.raises(
        ValueError,
        match=r"--metric 'msd_final_relativ' is not a metric.*"
        r"'msd_final_relative'",
    ):
        run_sweep(
            spec,
            tmp_path / "o",
            progress=False,
            search="optuna",
            metric="msd_final_relativ",
            mode="min",
            num_samples=2,
        )


def test_optuna_search_samples_the_grid(tmp_path: Path, local_ray) -> None:
    pytest.importorskip("optuna")
    data = {"defaults": MC, "grid": {"sigma": [0.3, 0.6], "gain": [0.5, 2.0, 8.0]}}
    spec = parse_sweep(data)
    res = run_sweep(
        spec,
        tmp_path,
        progress=False,
        search="optuna",
        metric="msd_final_relative",
        mode="min",
        num_samples=4,
    )
    lines = (tmp_path / "search.csv").read_text().splitlines()
    assert len(lines) == 1 + 4  # header + one row per trial (ResultGrid.get_dataframe)
    points = {(r.params["sigma"], r.params["gain"]) for r in spec.runs}
    recs = [load_metrics(tmp_path / i) for i in res.records]
    assert recs and all((r["params"]["sigma"], r["params"]["gain"]) in points for r in recs)
    # Each record's id is the id the grid expansion gives the same point.
    ids = {r.run_id for r in spec.runs}
    assert set(res.records) <= ids
    best = min(recs, key=lambda r: r["metrics"]["msd_final_relative"])
    assert res.best["value"] == best["metrics"]["msd_final_relative"]
    assert res.best["point"] == {"sigma": best["params"]["sigma"], "gain": best["params"]["gain"]}


@pytest.mark.parametrize(
    ("data", "kw", "message"),
    [
        ({"defaults": MC, "grid": {"sigma": [0.3]}}, {"mode": "min"}, "--metric"),
        ({"defaults": MC, "grid": {"sigma": [0.3]}}, {"metric": "m", "mode": "up"}, "--mode"),
        ({"runs": [MC]}, {"metric": "m", "mode": "min"}, "has none"),
        (
            {"defaults": MC, "grid": {"sigma": [0.3]}, "runs": [MC]},
            {"metric": "m", "mode": "min"},
            "explicit `runs`",
        ),
        ({"defaults": MC, "grid": {"sigma": [0.3]}}, {"executor": "serial"}, "Ray Tune"),
    ],
)
def test_search_options_are_checked(tmp_path: Path, data, kw, message) -> None:
    with pytest.raises(ValueError, match=message):
        run_sweep(parse_sweep(data), tmp_path, search="optuna", progress=False, **kw)
    with pytest.raises(ValueError, match="search must be one of"):
        run_sweep(parse_sweep(data), tmp_path, search="random", progress=False)


def test_point_run_matches_the_grid_expansion() -> None:
    data = {"defaults": MC, "grid": {"sigma": [0.3, 0.5], "evaluation.episodes": [4]}}
    data["defaults"] = {**MC, "kind": "train_eval"}
    data["defaults"].pop("paths"), data["defaults"].pop("horizon"), data["defaults"].pop("dt")
    spec = parse_sweep(data)
    for run in spec.runs:
        point = {"sigma": run.params["sigma"], "evaluation.episodes": 4}
        same = spec.point_run(point)
        assert same.params == run.params
        assert same.run_id.rsplit("-", 1)[1] == run.run_id.rsplit("-", 1)[1]
    with pytest.raises(ValueError, match="unknown key"):
        spec.point_run({"seed": 3})


def test_plots_leave_out_metrics_that_never_vary(tmp_path: Path) -> None:
    spec = parse_sweep({"defaults": MC, "grid": {"sigma": [0.3, 0.5]}})
    run_sweep(spec, tmp_path, executor="serial", progress=False)
    plots = {p.stem for p in (tmp_path / "plots").glob("*.png")}
    assert {"msd_final_relative", "k_star", "sigma_bar"} <= plots  # they vary with sigma
    # Fixed by the scenario or the file: the graph's eigenvalues, paths, horizon, dt.
    assert not plots & {"lambda2", "lambdaN", "num_agents", "paths", "horizon", "dt"}
    rec = json.loads((tmp_path / spec.runs[0].run_id / "metrics.json").read_text())
    assert "lambda2" in rec["metrics"]  # still recorded, only not plotted
