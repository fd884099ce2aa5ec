"""The verdicts of ``compare``: paired differences of every learned row against its targets.

For rows ``a`` and ``b`` evaluated on the same common-random-number episodes,
:func:`summarize` reports the mean paired difference ``mean(R_a - R_b)`` with
its normal 95% interval (:func:`~training.evaluate.mean_ci`) and the paired
bootstrap interval (:func:`~training.stats.bootstrap_ci`); a difference is
*significant* when both intervals exclude zero.  :func:`format_summary` prints
them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from consensus_env.scenario.spec import Scenario
from training.evaluate import EvaluationReport, mean_ci
from training.stats import bootstrap_ci

__all__ = ["format_summary", "summarize"]


def _paired(report: EvaluationReport, a: str, b: str) -> dict[str, float]:
    ra, rb = report.rollouts[a].returns, report.rollouts[b].returns
    diff, ci = mean_ci(ra - rb)
    blo, bhi = bootstrap_ci(ra, rb)
    ref = float(np.mean(rb))
    return {
        "policy": a,
        "against": b,
        "mean_diff": diff,
        "ci95": ci,
        "relative_gap": diff / abs(ref) if ref else float("nan"),
        "relative_ci95": ci / abs(ref) if ref else float("nan"),
        "excludes_zero": bool(abs(diff) > ci),
        "boot_low": blo,
        "boot_high": bhi,
        "boot_excludes_zero": bool(blo > 0 or bhi < 0),
        "significant": bool(abs(diff) > ci and (blo > 0 or bhi < 0)),
    }


def summarize(report: EvaluationReport, sc: Scenario, learned: list[str]) -> dict[str, Any]:
    """Each learned row against the reference, the exact and adaptive targets that
    were evaluated, and the CMA-ES row of ``--also`` (if any)."""
    names = list(report.rollouts)
    ref = report.reference
    out: dict[str, Any] = {
        "scenario": sc.name,
        "episodes": report.episodes,
        "reference": ref,
        "comparisons": [],
    }
    for rl in learned:
        out["comparisons"].extend(_targets(report, names, rl, ref))
    # The RL rows against the policy search (CMA-ES, the last learned row of --also).
    search = [n for n in learned if n.startswith("CMA-ES")]
    for rl in learned:
        if search and not rl.startswith("CMA-ES"):
            out["comparisons"].append(_paired(report, rl, search[0]))
    return out


def _targets(report: EvaluationReport, names: list[str], rl: str, ref: str) -> list[dict]:
    found = [_paired(report, rl, ref)]
    for target in (
        "exact-optimal constant",
        "exact-optimal schedule",
        "exact-optimal per-agent",
        "adaptive k* (σ̂)",
        "adaptive k* (local σ̂_i)",
        "adaptive exact-optimal (σ̂)",
        "exact-optimal constant (σ-avg)",
        "exact-optimal schedule (σ-avg)",
    ):
        if target in names:
            found.append(_paired(report, rl, target))
    if "oracle k*(true σ)" in names:
        found.append(_paired(report, rl, "oracle k*(true σ)"))
    return found


def format_summary(summary: dict[str, Any]) -> str:
    """Human-readable lines for the paired comparisons."""
    lines = []
    for c in summary["comparisons"]:
        verdict = "better" if c["mean_diff"] > 0 else "worse"
        sig = "significant" if c.get("significant", c["excludes_zero"]) else "not significant"
        boot = (
            f"; paired bootstrap [{c['boot_low']:+.4f}, {c['boot_high']:+.4f}]"
            if "boot_low" in c
            else ""
        )
        lines.append(
            f"{c['policy']} vs {c['against']}: {c['mean_diff']:+.4f} ± {c['ci95']:.4f} "
            f"({100 * c['relative_gap']:+.2f}% ± {100 * c['relative_ci95']:.2f}%{boot}; "
            f"{verdict}, {sig})"
        )
    return "\n".join(lines)
