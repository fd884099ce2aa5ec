"""One registry of learners: the command line's choices, clear refusals, and the BenchMARL row."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.baselines import k_star_policy
from consensus_env.scenario.spec import get_scenario
from training.cli import build_parser
from training.compare.run import EVAL_SEED, compare
from training.env_factory import NOISY_CONSENSUS_ID
from training.learners import registry
from training.learners.registry import REGISTRY, get_learner, learner_names

FAST = dict(horizon=1.0, control_interval=0.1, substeps=5)


def _choices(command: str, option: str) -> tuple[str, ...]:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    parser = sub.choices[command]
    return tuple(next(a for a in parser._actions if option in a.option_strings).choices)


def test_the_command_line_offers_exactly_the_registry() -> None:
    assert _choices("compare", "--algo") == tuple(
        n for n, learner in REGISTRY.items() if learner.role == "learner"
    )
    assert _choices("compare", "--also") == ("cmaes",)
    assert _choices("train", "--algo") == ("ppo", "recurrent_ppo", "sac", "td3", "mappo")
    assert {"benchmarl:mappo", "benchmarl:ippo", "benchmarl:maddpg"} <= set(learner_names())


def test_unknown_learners_are_refused_with_the_list() -> None:
    with pytest.raises(ValueError, match=r"unknown algorithm 'dqn'.*'ppo'"):
        get_learner("dqn")
    with pytest.raises(ValueError, match=r"unknown extra learner 'ppo'.*'cmaes'"):
        get_learner("ppo", "search")


def test_a_per_agent_learner_refuses_a_central_scenario(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="needs per-agent actions"):
        compare(get_scenario("ring10", **FAST), algo="benchmarl:ippo", out_dir=tmp_path)
    assert not any(tmp_path.iterdir())


def test_benchmarl_absent_is_refused_before_any_folder(tmp_path: Path, monkeypatch) -> None:
    real = registry.importlib.util.find_spec
    monkeypatch.setattr(
        registry.importlib.util,
        "find_spec",
        lambda name, *a: None if name == "benchmarl" else real(name, *a),
    )
    sc = get_scenario("hetero_ring10", **FAST)
    with pytest.raises(ValueError, match=r"needs benchmarl.*pip install --no-deps benchmarl"):
        compare(sc, algo="benchmarl:mappo", out_dir=tmp_path, progress_bar=False)
    assert not any(tmp_path.iterdir())  # refused before the folder was claimed


@pytest.mark.parametrize(
    "algo",
    [
        "benchmarl:mappo",
        pytest.param("benchmarl:ippo", marks=pytest.mark.slow),
        pytest.param("benchmarl:maddpg", marks=pytest.mark.slow),
    ],
)
def test_the_benchmarl_row_shares_the_common_random_numbers(algo: str, tmp_path: Path) -> None:
    pytest.importorskip("benchmarl")
    from training.evaluate import evaluate

    sc = get_scenario("hetero_ring10", **FAST)
    res = compare(
        sc, algo=algo, budget=60, timesteps=400, episodes=6, out_dir=tmp_path, progress_bar=False
    )
    label = REGISTRY[algo].label
    names = [r["policy"] for r in res.report.rows]
    assert label in names and res.summary["train_env"] == NOISY_CONSENSUS_ID
    assert res.summary["learner"]["algorithm"] == algo.split(":")[1]
    assert 0 < res.summary["train_timesteps"] <= 400 + 10 * sc.num_agents
    assert (res.out_dir / res.summary["model"]).is_file()
    # Every row played the same episodes: the reference row alone, on the same
    # seeds, gives the same returns; the learned row is paired against it.
    ref = res.report.reference
    alone = evaluate(
        [k_star_policy(sc, multi_agent=True)], sc, episodes=6, seed=EVAL_SEED, multi_agent=True
    )
    np.testing.assert_array_equal(alone.rollouts[ref].returns, res.report.rollouts[ref].returns)
    pair = next(c for c in res.summary["comparisons"] if c["policy"] == label)
    diff = res.report.rollouts[label].returns - res.report.rollouts[ref].returns
    assert pair["against"] == ref and pair["mean_diff"] == pytest.approx(diff.mean())
    # BenchMARL's own folder was listed before it was written (removed by --overwrite).
    assert "train/benchmarl" in json.loads((res.out_dir / "run.json").read_text())["files"]
