"""The consensus-env command line: wiring, outputs and clear errors."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from training.cli import main


def test_simulate_writes_summary_and_plot(tmp_path: Path, capsys) -> None:
    rc = main(["simulate", "--paths", "64", "--horizon", "1", "--out", str(tmp_path)])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["gain"] == pytest.approx(summary["k_star"])
    assert summary["num_agents"] == 10 and summary["sigma_bar"] == 0.5
    assert (tmp_path / "disagreement.png").stat().st_size > 0
    assert "k_star" in capsys.readouterr().out


def test_evaluate_from_yaml_scenario(tmp_path: Path) -> None:
    cfg = tmp_path / "sc.yaml"
    cfg.write_text("preset: ring10\nhorizon: 1.0\nsubsteps: 4\nname: tiny\n")
    out = tmp_path / "eval"
    rc = main(
        [
            "evaluate",
            "--scenario",
            str(cfg),
            "--policies",
            "k_star",
            "fixed:1.0",
            "exact_constant",
            "--episodes",
            "20",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    rows = json.loads((out / "results.json").read_text())["policies"]
    assert [r["policy"] for r in rows] == ["k* (paper)", "fixed k=1", "exact-optimal constant"]
    assert rows[2]["exact_return"] is not None


def test_verify_wiring(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {}

    def fake(out_dir: Path, quick: bool, seed: int = 0):
        calls.update(out=out_dir, quick=quick, seed=seed)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "report.md").write_text("# report\n")
        return SimpleNamespace(files=[])  # a VerificationReport's written files

    monkeypatch.setattr("consensus_env.verify.run_verification", fake)
    assert main(["verify", "--quick", "--seed", "3", "--out", str(tmp_path)]) == 0
    assert calls == {"out": tmp_path, "quick": True, "seed": 3}


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--policies", "bogus", "--episodes", "2"], "unknown policy"),
        (["evaluate", "--policies", "fixed:abc", "--episodes", "2"], "fixed:<number>"),
        (["simulate", "--scenario", "missing.yaml"], "not found"),
        (["simulate", "--scenario", "nopreset"], "unknown scenario preset"),
        (["train", "--env", "CartPole-v1", "--timesteps", "10"], "unknown env id"),
        (["evaluate", "--policies", "model:missing/model.zip"], "not found"),
    ],
)
def test_bad_input_gives_clear_error(argv, message: str, capsys, tmp_path: Path) -> None:
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_argument_errors_exit_2() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--paths", "0"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        main(["train", "--algo", "dqn"])
