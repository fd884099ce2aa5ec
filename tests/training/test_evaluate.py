"""Evaluation harness: common random numbers, batch invariance, RL round trip, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.base import ConstantGain
from agents.baselines import k_star_policy
from consensus_env.scenario.spec import get_scenario
from training.compare.run import compare, load_rl_policy
from training.evaluate import evaluate, rollout
from training.learners.sb3 import TrainConfig, train

FAST = dict(horizon=1.0, control_interval=0.1, substeps=5)


def test_identical_policies_have_zero_paired_difference() -> None:
    sc = get_scenario("ring10", **FAST)
    a, b = ConstantGain(sc, 2.0, name="a"), ConstantGain(sc, 2.0, name="b")
    c = ConstantGain(sc, 1.0, name="c")
    rep = evaluate([a, b, c], sc, episodes=64, seed=3)
    rows = {r["policy"]: r for r in rep.rows}
    assert rows["b"]["paired_diff"] == 0.0 and rows["b"]["paired_ci"] == 0.0
    assert rows["c"]["paired_diff"] != 0.0
    np.testing.assert_array_equal(rep.rollouts["a"].returns, rep.rollouts["b"].returns)


def test_rollout_independent_of_batching_and_multi_agent_crn() -> None:
    sc = get_scenario("ring10", **FAST)
    pol = ConstantGain(sc, 1.5)
    r1 = rollout(pol, sc, episodes=10, seed=5, num_envs=10)
    r2 = rollout(pol, sc, episodes=10, seed=5, num_envs=3)
    np.testing.assert_array_equal(r1.returns, r2.returns)
    np.testing.assert_array_equal(r1.rel_disagreement, r2.rel_disagreement)
    het = get_scenario("hetero_ring10", **FAST)
    p = ConstantGain(het, 0.5, multi_agent=True)
    m1 = rollout(p, het, episodes=6, seed=1, num_envs=6, multi_agent=True)
    m2 = rollout(p, het, episodes=6, seed=1, num_envs=4, multi_agent=True)
    np.testing.assert_array_equal(m1.returns, m2.returns)


def test_divergence_and_report_files(tmp_path: Path) -> None:
    sc = get_scenario("ring10", sigma=2.0, gain_high=40.0, **FAST)
    rep = evaluate(
        [k_star_policy(sc), ConstantGain(sc, 40.0, name="huge")], sc, episodes=32, seed=0
    )
    rows = {r["policy"]: r for r in rep.rows}
    assert rows["huge"]["diverged_fraction"] > 0
    assert np.isfinite(rows["huge"]["mean_return"])
    files = rep.write(tmp_path)
    assert all(f.exists() for f in files)
    assert "k* (paper)" in (tmp_path / "table.md").read_text()


def test_bad_inputs() -> None:
    sc = get_scenario("ring10", **FAST)
    a = ConstantGain(sc, 1.0, name="same")
    with pytest.raises(ValueError, match="distinct"):
        evaluate([a, ConstantGain(sc, 2.0, name="same")], sc, episodes=4)
    with pytest.raises(ValueError, match="reference"):
        evaluate([a], sc, episodes=4, reference="missing")
    with pytest.raises(ValueError, match="episodes"):
        rollout(a, sc, episodes=0)
    with pytest.raises(FileNotFoundError):
        load_rl_policy(Path("nope/model.zip"), None, sc)


def test_train_save_load_evaluate_round_trip(tmp_path: Path) -> None:
    sc_dict = get_scenario("ring10", **FAST).to_dict()
    res = train(
        TrainConfig(
            scenario=sc_dict,
            out_dir=tmp_path,
            total_timesteps=400,
            n_envs=4,
            eval_every=0,
            progress_bar=False,
            checkpoint_every=10**9,
        )
    )
    sc = get_scenario("ring10", **FAST)
    pol = load_rl_policy(res.model_path, res.vecnormalize_path, sc, name="ppo")
    r1 = rollout(pol, sc, episodes=8, seed=2)
    r2 = rollout(pol, sc, episodes=8, seed=2)
    np.testing.assert_array_equal(r1.returns, r2.returns)  # deterministic playback
    assert r1.gains.std() >= 0 and np.all(np.isfinite(r1.returns))


@pytest.mark.parametrize("scenario", ["a", "b"])
def test_compare_end_to_end_tiny(tmp_path: Path, scenario: str) -> None:
    overrides = dict(FAST)
    from consensus_env.scenario.spec import get_scenario as gs
    from training.compare.run import ALIASES

    sc = gs(ALIASES[scenario], **overrides)
    res = compare(sc, budget=60, timesteps=400, episodes=16, out_dir=tmp_path, progress_bar=False)
    out = res.out_dir
    for name in ("table.md", "results.csv", "results.json", "summary.json", "disagreement.png"):
        assert (out / name).exists(), name
    names = [r["policy"] for r in res.report.rows]
    # the default learner: central PPO of all N gains on a per-agent scenario
    assert ("PPO (central)" if scenario == "b" else "PPO") in names and "k* (paper)" in names
    assert any(c["against"].startswith("exact-optimal") for c in res.summary["comparisons"])
    # Every row's evaluation wall time, in summary.json and in the table.
    rows = json.loads((out / "summary.json").read_text())["timings_seconds"]["evaluation_rows"]
    assert set(rows) == set(names) and all(v > 0 for v in rows.values())
    assert "| eval s |" in (out / "table.md").read_text()


def test_each_row_carries_its_evaluation_wall_seconds(tmp_path: Path) -> None:
    sc = get_scenario("ring10", **FAST)
    rep = evaluate([ConstantGain(sc, 2.0, name="a"), k_star_policy(sc)], sc, episodes=8)
    for r in rep.rows:
        assert r["eval_seconds"] == rep.rollouts[r["policy"]].wall_seconds > 0
    assert np.isnan(rollout(ConstantGain(sc, 2.0), sc, episodes=2).wall_seconds)
    rep.write(tmp_path)
    assert "eval_seconds" in (tmp_path / "results.csv").read_text().splitlines()[0]


def test_rows_carry_tail_metrics_consistent_with_rollouts(tmp_path: Path) -> None:
    from training.stats import cvar

    sc = get_scenario("ring10", **FAST)
    rep = evaluate(
        [ConstantGain(sc, 2.0, name="a"), ConstantGain(sc, 6.0, name="b")], sc, episodes=64, seed=0
    )
    rows = {r["policy"]: r for r in rep.rows}
    rb = rep.rollouts["b"].returns
    assert rows["b"]["return_median"] == pytest.approx(np.median(rb))
    assert rows["b"]["return_cvar95"] == pytest.approx(cvar(rb))
    assert rows["b"]["return_boot_low"] < rows["b"]["mean_return"] < rows["b"]["return_boot_high"]
    d = rb - rep.rollouts["a"].returns
    assert rows["b"]["paired_boot_low"] < d.mean() < rows["b"]["paired_boot_high"]
    assert rows["a"]["paired_boot_low"] == rows["a"]["paired_boot_high"] == 0.0
    rel = rep.rollouts["b"].rel_disagreement
    assert rows["b"]["exceed_start_fraction"] == pytest.approx((rel[:, 1:] > 1).any(1).mean())
    rep.write(tmp_path)
    assert "CVaR95" in (tmp_path / "table.md").read_text()
