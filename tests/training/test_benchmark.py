"""Plumbing of the generalisation benchmark (tiny budgets, no learning curves)."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agents.adaptive import AdaptiveKStar
from agents.baselines import exact_optimal_agent_gains, policy_expected_return
from consensus_env.scenario.spec import resolve_scenario
from training.benchmark import BenchmarkConfig, draw_scenario, draw_split, run_benchmark
from training.benchmark.family import (
    GRAPH_KINDS,
    N_MAX,
    N_MIN,
    NOISY_SIGMA_RANGE,
    SIGMA_RANGE,
)
from training.benchmark.suite import KSTAR, OPT, exact_anchors, normalised_score
from training.benchmark.transfer import PRIOR_SIGMA2, THETA_KSTAR, LocalEstimateLaw
from training.evaluate import rollout
from training.rundir import RunFolderError

TINY = BenchmarkConfig(
    train_draws=1,
    heldout_draws=2,
    episodes=8,
    cmaes_generations=1,
    cmaes_episodes=4,
    cmaes_select_episodes=4,
    transfer_budget=0.01,
    transfer_generations=1,
    transfer_episodes=4,
)
#: Anchors and the adaptive row only (no training).
BARE = BenchmarkConfig(
    train_draws=0, heldout_draws=1, episodes=4, cmaes_generations=0, transfer_budget=0
)


def test_family_is_seeded_and_reproducible() -> None:
    a = [d.scenario.to_dict() for d in draw_split(6, split="heldout", seed=3)]
    b = [d.scenario.to_dict() for d in draw_split(6, split="heldout", seed=3)]
    assert a == b
    # a draw does not depend on how many others are made, nor on the order
    assert draw_scenario(4, split="heldout", seed=3).scenario.to_dict() == a[4]
    assert draw_split(2, split="heldout", seed=3, start=4)[0].scenario.to_dict() == a[4]
    # another seed or the other split gives other scenarios
    other = [d.scenario.to_dict() for d in draw_split(6, split="heldout", seed=4)]
    train = [d.scenario.to_dict() for d in draw_split(6, split="train", seed=3)]
    for x, y, z in zip(a, other, train, strict=True):
        assert x["sigma_links"] != y["sigma_links"]
        assert x["sigma_links"] != z["sigma_links"]


@pytest.mark.parametrize("split", ["train", "heldout"])
def test_family_graphs_are_connected_and_in_range(split: str) -> None:
    draws = draw_split(30, split=split, seed=0)
    assert [d.kind for d in draws[:5]] == list(GRAPH_KINDS)
    for d in draws:
        sc = d.scenario
        net = sc.build_network()
        assert net.is_connected
        assert N_MIN <= net.num_agents <= N_MAX
        adj = np.asarray(net.adjacency(sparse=False)) > 0
        links = {tuple(map(int, e)) for e in np.argwhere(np.triu(adj, 1))}
        assert {(int(i), int(j)) for i, j, _ in sc.sigma_links} == links
        sig = {(int(i), int(j)): s for i, j, s in sc.sigma_links}
        noisy = set(d.noisy_links)
        assert 1 <= len(noisy) <= 3
        for link, s in sig.items():
            lo, hi = NOISY_SIGMA_RANGE if link in noisy else SIGMA_RANGE
            assert lo - 1e-4 <= s <= hi + 1e-4
        assert sc.action_mode == "gain" and sc.noise == "channel" and sc.reward == "ms"
        # the scenario file round-trips to the same graph and noise
        again = resolve_scenario(json.loads(json.dumps(sc.to_dict())))
        assert np.array_equal(
            again.build_network().adjacency(sparse=False), net.adjacency(sparse=False)
        )


def test_family_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match="split"):
        draw_scenario(0, split="test")
    with pytest.raises(ValueError, match="index"):
        draw_scenario(-1)
    with pytest.raises(ValueError, match="seed"):
        draw_scenario(0, seed=1.5)  # type: ignore[arg-type]


def _small_draw():
    """The first held-out draw with N <= 8 (cheap exact optimum)."""
    for d in draw_split(10, split="heldout", seed=0):
        if d.scenario.num_agents <= 8:
            return d
    raise AssertionError("no small draw")


def test_exact_anchors_match_the_moment_engine_optimiser() -> None:
    sc = _small_draw().scenario
    kstar, opt, r_k, r_o = exact_anchors(sc)
    assert r_k == policy_expected_return(sc, kstar)
    assert r_o == policy_expected_return(sc, opt)
    assert r_o > r_k
    # an independent optimiser of the same exact return (agents.baselines)
    ref = exact_optimal_agent_gains(sc)
    assert r_o == pytest.approx(ref.exact_value, rel=1e-3)
    assert normalised_score(r_k, r_k, r_o) == 0.0
    assert normalised_score(r_o, r_k, r_o) == 1.0
    assert np.isnan(normalised_score(1.0, 2.0, 2.0))


def test_transfer_law_at_kstar_theta_is_adaptive_kstar() -> None:
    sc = _small_draw().scenario
    law = LocalEstimateLaw(sc, THETA_KSTAR, prior_sigma2=None, cap_links=False)
    ref = AdaptiveKStar(sc, multi_agent=True, scope="local")
    a = rollout(law, sc, episodes=6, seed=5, num_envs=6, multi_agent=True).returns
    b = rollout(ref, sc, episodes=6, seed=5, num_envs=6, multi_agent=True).returns
    np.testing.assert_allclose(a, b, rtol=1e-12)
    with pytest.raises(ValueError, match="theta"):
        LocalEstimateLaw(sc, [0.0, np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="prior_sigma2"):
        LocalEstimateLaw(sc, THETA_KSTAR, prior_sigma2=-1.0)


def test_config_is_validated() -> None:
    for bad in (
        {"heldout_draws": 0},
        {"episodes": 1},
        {"transfer_budget": -1.0},
        {"train_draws": 0, "transfer_budget": 5.0},
        {"seed": True},
        {"learner_seed": 900},  # its training episodes would reach the evaluation seeds
        {"learner_seed": -1},
        {"cmaes_select_episodes": -1},
    ):
        with pytest.raises(ValueError):
            BenchmarkConfig(**bad).validate()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    """One run of the :data:`TINY` suite, shared by the tests that read its folder."""
    out = tmp_path_factory.mktemp("tiny") / "bench"
    return out, run_benchmark(TINY, out_dir=out)


def test_results_folder(tiny_run: tuple[Path, Any]) -> None:
    out, res = tiny_run
    for name in ("summary.json", "scores.csv", "table.md", "scores.png"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= {"config", "heldout_draws", "rows", "targets", "timings_seconds"}
    assert summary["transfer"]["generations"] == 1
    with open(out / "scores.csv") as fh:
        rows = list(csv.DictReader(fh))
    names = list(dict.fromkeys(r["policy"] for r in rows))
    assert len(rows) == TINY.heldout_draws * len(names)
    assert {KSTAR, OPT, "best common gain", "CMA-ES per-agent"} <= set(names)
    assert "learned local law (transfer)" in names
    by = {(r["draw"], r["policy"]): r for r in res.rows}
    for d in summary["heldout_draws"]:
        assert by[(d["name"], KSTAR)]["score"] == 0.0
        assert by[(d["name"], OPT)]["score"] == 1.0
        # every draw's scenario file reloads as that scenario
        sc = resolve_scenario(out / "draws" / f"{d['name']}.json")
        assert sc.to_dict() == draw_scenario(d["index"], split="heldout").scenario.to_dict()
    assert summary["rows"][KSTAR]["median"] == 0.0
    assert summary["rows"][OPT]["cvar95"] == 1.0
    # a folder holds one run
    with pytest.raises(RunFolderError):
        run_benchmark(TINY, out_dir=out)


def test_cli_benchmark(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from training.cli import main

    out = tmp_path / "b"
    argv = [
        "benchmark",
        "--train-draws", "0",
        "--heldout-draws", "1",
        "--episodes", "4",
        "--cmaes-generations", "0",
        "--transfer-budget", "0",
        "--out", str(out),
    ]  # fmt: skip
    assert main(argv) == 0
    assert "k* (paper)" in capsys.readouterr().out
    assert (out / "summary.json").is_file()
    assert main(argv) == 2  # refused: the folder holds a run


@pytest.mark.slow
def test_ray_trials_give_the_serial_scores(tmp_path: Path) -> None:
    """One Tune trial per held-out draw reproduces the serial rows (about 1-2 min: Ray)."""
    pytest.importorskip("ray")
    cfg = replace(BARE, heldout_draws=2)
    serial = run_benchmark(cfg, out_dir=tmp_path / "serial")
    on_ray = run_benchmark(cfg, out_dir=tmp_path / "ray", ray=True)
    key = ("draw", "policy", "score", "score_mc", "tail_score", "exact_return")
    # Bit for bit: both run BLAS on one thread (run_benchmark), whatever the machine.
    assert [[r[k] for k in key] for r in on_ray.rows] == [[r[k] for k in key] for r in serial.rows]
    assert (tmp_path / "ray" / "scores.png").is_file()


def test_ppo_row_is_the_default_learner_of_compare(tmp_path: Path) -> None:
    cfg = replace(BARE, ppo_budget=0.5)
    res = run_benchmark(cfg, out_dir=tmp_path / "b")
    row = [r for r in res.rows if r["policy"] == "PPO (central, per draw)"]
    assert len(row) == 1 and row[0]["row_kind"] == "learned" and not row[0]["open_loop"]
    name = res.rows[0]["draw"]
    assert (tmp_path / "b" / "ppo" / name / "ppo_scaled.yml").is_file()
    assert np.isfinite(row[0]["score_mc"])


def test_transfer_law_cap_holds_the_noisiest_link_bound() -> None:
    """With the cap, no agent's gain ever exceeds N / ((N-1) sigma_hat_max^2) of its links,
    recomputed here from the estimator's per-link estimates."""
    sc = _small_draw().scenario
    law = LocalEstimateLaw(sc, [3.0, 0.0, 0.0, 0.0])  # exp(3) = 20: above the range
    ro = rollout(law, sc, episodes=4, seed=1, num_envs=4, multi_agent=True)
    free = rollout(
        LocalEstimateLaw(sc, [3.0, 0.0, 0.0, 0.0], cap_links=False),
        sc, episodes=4, seed=1, num_envs=4, multi_agent=True,
    )  # fmt: skip
    assert np.all(free.gains[:, 0] == sc.gain_range[1]) and free.diverged.all()
    n = sc.num_agents
    bound = n / ((n - 1) * PRIOR_SIGMA2)  # the prior while undetermined, at step 0
    np.testing.assert_allclose(ro.gains[:, 0], bound, rtol=1e-5)  # float32 actions
    assert np.all(ro.gains <= sc.gain_range[1]) and not ro.diverged.any()


def test_learned_and_adaptive_rows_are_certified_and_flags_name_the_misses(
    tiny_run: tuple[Path, Any],
) -> None:
    out, res = tiny_run
    agg = res.summary["rows"]
    for name, a in agg.items():
        if a["row_kind"] in ("learned", "adaptive"):
            assert a["certified"] is True, name
            assert "not certified" not in a["flag"]
    target = res.summary["targets"]["every_learned_and_adaptive_row_certified"]
    assert target == {"met": True, "rows_missing": []}
    table = (out / "table.md").read_text()
    assert "Scores per held-out draw" in table and "| flag |" in table


def test_flags_and_targets_from_hand_made_rows() -> None:
    """An independent check of the report: rows built by hand, flags and targets read off."""
    from training.benchmark.report import aggregate, targets

    def row(policy: str, kind: str, score: float, tail: float, cert: bool | None) -> dict:
        return {
            "policy": policy, "row_kind": kind, "certified": cert, "score": score,
            "score_ci95": 0.1, "score_mc": score, "tail_score": tail, "diverged_fraction": 0.0,
        }  # fmt: skip

    rows = [
        row("a", "learned", 0.95, 0.1, True),
        row("a", "learned", 0.91, 0.2, True),
        row("b", "learned", 0.5, -1.0, True),
        row("b", "learned", -0.5, 0.1, True),
        row("c", "adaptive", 0.1, 0.0, False),
        row("c", "adaptive", 0.2, 0.0, False),
        row("k", "anchor", 0.0, 0.0, None),
        row("k", "anchor", 0.0, 0.0, None),
    ]
    agg = aggregate(rows)
    assert agg["a"]["flag"] == "" and agg["k"]["flag"] == ""
    assert agg["b"]["flag"] == (
        "below k* on 1 draw(s) (1 significant); episode CVaR95 below k*'s on 1 draw(s)"
    )
    assert agg["c"]["flag"] == "not certified"
    assert agg["a"]["median"] == pytest.approx(0.93) and agg["b"]["cvar95"] == -0.5
    t = targets(agg)
    assert t["every_learned_and_adaptive_row_at_least_kstar_on_every_draw"]["rows_missing"] == [
        "b"
    ]
    assert t["every_learned_and_adaptive_row_certified"]["rows_missing"] == ["c"]
    assert t["best_learned_median_at_least_0.9"] == {
        "met": True, "best_row": "a", "median": pytest.approx(0.93)
    }  # fmt: skip
    assert t["no_learned_cvar95_across_draws_below_kstar"]["rows_missing"] == ["b"]
    assert t["no_learned_episode_cvar95_below_kstar_on_any_draw"]["rows_missing"] == ["b"]


def test_transfer_law_under_the_certificate_plays_certified_gains() -> None:
    """Every gain vector the law plays, switching with its estimates, is in C_alpha; the
    fifth feature (worst link against the agent's links) changes the gains."""
    from training.benchmark.transfer import certificate_for

    sc = _small_draw().scenario
    cert = certificate_for(sc)
    theta = [1.5, 1.0, 0.5, 0.3, -0.5]
    ro = rollout(
        LocalEstimateLaw(sc, theta, certificate=cert),
        sc, episodes=4, seed=2, num_envs=4, multi_agent=True,
    )  # fmt: skip
    g = ro.gains.reshape(-1, sc.num_agents)
    # certified rate r_P(k) >= alpha (to float32 rounding of the actions)
    assert np.all(cert.certified_rate(g) >= 0.99 * cert.rate)
    free = rollout(
        LocalEstimateLaw(sc, [*theta[:4], 0.0], certificate=cert),
        sc, episodes=4, seed=2, num_envs=4, multi_agent=True,
    )  # fmt: skip
    assert not np.array_equal(free.gains, ro.gains)
    with pytest.raises(TypeError, match="certificate"):
        LocalEstimateLaw(sc, theta, certificate="yes")  # type: ignore[arg-type]


def test_transfer_law_learns_its_warm_up() -> None:
    """Seven parameters: theta_5 scales the prior, theta_6 the rise limit; zeros are the
    five-parameter law bit for bit."""
    sc = _small_draw().scenario
    base = [3.0, 0.0, 0.0, 0.0, 0.0]  # exp(3) = 20: the cap binds at step 0
    kw = {"episodes": 4, "seed": 1, "num_envs": 4, "multi_agent": True}
    five = rollout(LocalEstimateLaw(sc, base), sc, **kw)
    seven = rollout(LocalEstimateLaw(sc, [*base, 0.0, 0.0]), sc, **kw)
    np.testing.assert_array_equal(five.gains, seven.gains)
    np.testing.assert_array_equal(five.returns, seven.returns)
    law = LocalEstimateLaw(sc, [*base, np.log(0.25), np.log(4.0)])
    assert law.prior_sigma2 == pytest.approx(0.25 * PRIOR_SIGMA2)
    assert law.max_rise == pytest.approx(3.0)
    ro = rollout(law, sc, **kw)
    n = sc.num_agents
    bound = n / ((n - 1) * 0.25 * PRIOR_SIGMA2)  # the cap at the scaled prior, at step 0
    np.testing.assert_allclose(ro.gains[:, 0], min(bound, sc.gain_range[1]), rtol=1e-5)
    with pytest.raises(ValueError, match="theta"):
        LocalEstimateLaw(sc, [0.0] * 6)


def test_layer_alone_is_the_projected_top_of_the_range() -> None:
    """The control row: hi 1 projected along the ray to the certified centre, a constant
    inside C_alpha, scored exactly."""
    from training.benchmark.suite import LAYER, layer_alone
    from training.benchmark.transfer import certificate_for

    sc = _small_draw().scenario
    cert = certificate_for(sc)
    pol = layer_alone(sc, cert)
    assert pol.name == LAYER and pol.open_loop
    hi = sc.gain_range[1]
    np.testing.assert_array_equal(pol.values, cert.project(np.full((1, sc.num_agents), hi))[0])
    assert cert.contains(pol.values[None])[0]
    u = pol.values - cert.centre
    assert np.all(u >= -1e-12) and np.any(u > 0)  # on the ray from the centre towards hi 1


def test_transfer_law_without_the_layer_is_reported_uncertified(tmp_path: Path) -> None:
    cfg = replace(
        BARE,
        train_draws=1,
        transfer_budget=0.01,
        transfer_generations=1,
        transfer_episodes=2,
        transfer_layer=False,
        transfer_warmup=True,
    )
    res = run_benchmark(cfg, out_dir=tmp_path / "b")
    assert len(res.summary["transfer"]["theta"]) == 7
    agg = res.summary["rows"]
    free = agg["learned local law (transfer, no layer)"]
    assert free["certified"] is False and "not certified" in free["flag"]
    assert agg["learned local law (transfer)"]["certified"] is True
    assert agg["safety layer alone (top of range)"]["row_kind"] == "baseline"
    with pytest.raises(ValueError, match="transfer_layer"):
        replace(BARE, transfer_layer=1).validate()


def test_zero_shot_plays_a_runs_law_with_and_without_the_layer(tmp_path: Path) -> None:
    from training.benchmark.zero_shot import main

    sc = _small_draw().scenario
    (tmp_path / "sc.json").write_text(json.dumps(sc.to_dict()))
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps({"transfer": {"theta": [3.0, 0.0, 0.0, 0.0, 0.0]}}))
    argv = [str(summary), "--scenario", str(tmp_path / "sc.json"), "--episodes", "4"]
    res = main([*argv, "--out", str(tmp_path / "z.json")])
    assert json.loads((tmp_path / "z.json").read_text()) == res
    assert set(res) >= {"no layer", "layer", "layer alone"}
    for row in ("no layer", "layer", "layer alone"):
        assert np.isfinite(res[row]["score"]) and res[row]["ci95"] >= 0
    # the layer alone is a constant: the same on every episode as its exact counterpart
    assert res["layer alone"]["diverged_fraction"] == 0.0
    summary.write_text(json.dumps({"transfer": None}))
    with pytest.raises(ValueError, match="no transfer law"):
        main(argv)
