"""The verification machinery on claims known to be true and known to be false."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from consensus_env import HomogeneousNoise, make_network
from consensus_env import theory as th
from consensus_env import verify as vf
from consensus_env.exact import dense as mom


def test_judge_relations() -> None:
    assert vf.judge("upper", 1.0, 0.99) == ("holds", pytest.approx(1 / 0.99))
    verdict, ratio = vf.judge("upper", 3.0, 1.0)
    assert verdict == "holds but loose" and ratio == pytest.approx(3.0)
    assert vf.judge("upper", 1.0, 1.2)[0] == "fails"
    assert vf.judge("lower", 1.0, 0.8)[0] == "fails"
    assert vf.judge("lower", 1.0, 1.1)[0] == "holds"
    # Exponents (negative): bound -0.5 on an exponent of -2 holds, 4x loose.
    verdict, ratio = vf.judge("upper", -0.5, -2.0)
    assert verdict == "holds but loose" and ratio == pytest.approx(4.0)
    assert vf.judge("upper", -0.5, -0.4)[0] == "fails"
    # Monte Carlo: a violation within 3 s.e. is not a failure; beyond it is.
    assert vf.judge("upper", 1.0, 1.05, se=0.02)[0] == "holds"
    assert vf.judge("upper", 1.0, 1.07, se=0.02)[0] == "fails"
    assert vf.judge("equal", 2.0, 2.0 + 1e-9)[0] == "holds"
    assert vf.judge("equal", 2.0, 2.01)[0] == "fails"
    assert vf.judge("equal", 2.0, 2.01, se=0.01)[0] == "holds"
    assert vf.judge("bool", True, False)[0] == "fails"
    assert vf.judge("upper", 1.0, math.nan)[0] == "fails"
    with pytest.raises(ValueError, match="relation"):
        vf.judge("less", 1.0, 2.0)


def test_constructed_true_and_false_claims() -> None:
    """A true claim (Thm 4.1's upper bound, homogeneous ring) and a false one (the same
    bound with the rate doubled) evaluated with the exact engine."""
    net = make_network("ring", num_agents=6)
    noise = HomogeneousNoise(0.8)
    k = 0.5
    x0 = np.random.default_rng(0).standard_normal((6, 1))
    d0 = float(((x0 - x0.mean()) ** 2).sum())
    t41 = th.theorem_4_1(net, noise, k, 1, d0)
    times = np.linspace(0.1, 3.0, 20)
    exact = mom.expected_disagreement(net, noise, times, k, x0=x0)
    true_claim = vf.Check(
        "true",
        "test",
        "ring",
        "upper",
        1.0,
        float(np.max(exact / t41.upper(times, d0))),
        0.0,
        "exact",
    )
    false_bound = d0 * np.exp(-2 * t41.lambda_max * times)
    false_claim = vf.Check(
        "false", "test", "ring", "upper", 1.0, float(np.max(exact / false_bound)), 0.0, "exact"
    )
    assert true_claim.verdict in ("holds", "holds but loose")
    assert false_claim.verdict == "fails"
    # A false m.s. threshold: 1.1 x Cor 4.1's bound is not the exact threshold.
    kc = mom.ms_gain_threshold(net, noise)
    upper = th.corollary_4_1(net, noise, k).numbers["upper"]
    assert vf.Check("c", "r", "ring", "equal", upper, kc, 0.0, "exact").verdict == "holds"
    assert vf.Check("c", "r", "ring", "equal", 1.1 * upper, kc, 0.0, "exact").verdict == "fails"


def test_check_sections_and_report_files(tmp_path: Path) -> None:
    checks = vf.CheckList()
    add = checks.add
    case = vf.Case("path(2)", make_network("path", num_agents=2), HomogeneousNoise(0.8))
    vf.mean_square.check_ms_thresholds(case, add)
    vf.mean_square.check_rates_and_errors(case, 0.5, "k=0.5", add, seed=0)
    verdicts = {c.claim: c.verdict for c in checks}
    assert verdicts["Cor 4.1: m.s. consensus iff 0 < k < N/(sigma^2 (N-1))"] == "holds"
    assert verdicts["two agents: bound (8) is tight"] == "holds"
    # Thm 3.1's steady-state bound (4) is half the exact two-agent value: fails.
    assert verdicts["Thm 3.1 (4): E||x*-avg x(0)||^2 bound"] == "fails"
    report = vf.VerificationReport(list(checks), tmp_path, [], 0.1, True, 0)
    vf.report.write_reports(report)
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["counts"]["fails"] == sum(c.verdict == "fails" for c in checks)
    assert "fails" in (tmp_path / "report.md").read_text()


@pytest.mark.slow
def test_run_verification_quick(tmp_path: Path) -> None:
    report = vf.run_verification(tmp_path, quick=True, seed=0)
    assert (tmp_path / "report.md").exists() and (tmp_path / "report.json").exists()
    assert len(list(tmp_path.glob("*.png"))) >= 3
    counts = report.counts()
    assert counts["fails"] > 0 and counts["holds"] > 0
    sim_rows = [c for c in report.checks if c.reference == "simulator oracle"]
    assert sim_rows and all(c.verdict == "holds" for c in sim_rows)


def test_catalogue_names_every_case_the_run_picks() -> None:
    from consensus_env.verify.run import ENGINE_CASES

    for quick in (True, False):
        cat = vf.catalogue(quick, seed=0)
        for name in ENGINE_CASES[quick]:
            assert cat[name].name == name
        for group, names in cat.groups.items():
            assert names and all(cat[n].name == n for n in names), group
    quick = vf.catalogue(True, seed=0)
    assert [c.name for c in quick.group("independent_as")][:2] == [
        "path(2), homogeneous sigma=0.8, independent",
        "ring(6), homogeneous sigma=0.8, independent",
    ]
    with pytest.raises(KeyError, match="no case named"):
        quick["ring(7), homogeneous sigma=0.8, independent"]


def test_plots_leave_the_matplotlib_backend_alone(tmp_path: Path) -> None:
    import matplotlib

    before = matplotlib.rcParams["backend"]
    cat = vf.catalogue(True, seed=0)
    files = vf.report.write_plots(tmp_path, cat.group("mean_square"), {}, seed=0)
    assert [f.name for f in files] == ["rate_vs_gain.png", "two_agent_exponent.png"]
    assert all(f.stat().st_size > 1000 for f in files)
    assert matplotlib.rcParams["backend"] == before
