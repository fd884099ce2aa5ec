"""The benchmark's report: per-row aggregates across draws, targets, flags, table, plot.

Across the held-out draws each row gets the mean, median, range and CVaR95 of
its normalised scores (CVaR95: the mean of the worst 5 % of draws, at least
the worst one), the number of draws where it scores below k* (0), and the
worst episode-tail score ``(CVaR95_row - CVaR95_k*) / gap``.  A learned or
adaptive row is *flagged* when it is not under the closed-loop certificate,
when it scores below k* on some draw, or when its episode CVaR95 is below k*'s
on some draw; the flag names the reason, and the targets list the rows that
miss them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from training.stats import cvar

__all__ = ["aggregate", "flag", "per_draw_table", "plot_scores", "score_table", "targets"]

#: Row kinds the targets judge.
JUDGED = ("learned", "adaptive")


def aggregate(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per row (policy name): the aggregates of the module docstring and its flag."""
    out: dict[str, dict[str, Any]] = {}
    for name in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == name]
        s = np.array([r["score"] for r in mine], dtype=np.float64)
        t = np.array([r["tail_score"] for r in mine], dtype=np.float64)
        ci = np.array([r["score_ci95"] for r in mine], dtype=np.float64)
        mc = np.array([r["score_mc"] for r in mine], dtype=np.float64)
        cert = [r.get("certified") for r in mine]
        out[name] = {
            "row_kind": mine[0]["row_kind"],
            "certified": None if cert[0] is None else bool(all(cert)),
            "draws": len(mine),
            "mean": float(np.mean(s)),
            "median": float(np.median(s)),
            "min": float(np.min(s)),
            "max": float(np.max(s)),
            "cvar95": cvar(s, 0.95),
            "median_mc": float(np.median(mc)),
            "min_mc": float(np.min(mc)),
            "draws_below_kstar": int(np.sum(s < 0)),
            "draws_below_kstar_significant": int(np.sum(s + ci < 0)),
            "worst_tail_score": float(np.min(t)),
            "draws_tail_below_kstar": int(np.sum(t < 0)),
            "max_diverged_fraction": float(max(r["diverged_fraction"] for r in mine)),
        }
        out[name]["flag"] = flag(out[name])
    return out


def flag(a: dict[str, Any]) -> str:
    """Why a learned or adaptive row's aggregate ``a`` misses the safety targets ("" if
    it does not, or if the row is not judged)."""
    if a["row_kind"] not in JUDGED:
        return ""
    why = []
    if a["certified"] is not True:
        why.append("not certified")
    if a["draws_below_kstar"]:
        why.append(
            f"below k* on {a['draws_below_kstar']} draw(s) "
            f"({a['draws_below_kstar_significant']} significant)"
        )
    if a["draws_tail_below_kstar"]:
        why.append(f"episode CVaR95 below k*'s on {a['draws_tail_below_kstar']} draw(s)")
    return "; ".join(why)


def targets(agg: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The generalisation targets, met or missed, with the rows that miss them."""
    judged = [n for n, a in agg.items() if a["row_kind"] in JUDGED]
    learned = [n for n, a in agg.items() if a["row_kind"] == "learned"]
    below = [n for n in judged if agg[n]["draws_below_kstar"]]
    best = max(learned, key=lambda n: agg[n]["median"]) if learned else None
    tails = [n for n in learned if agg[n]["draws_tail_below_kstar"]]
    draw_tails = [n for n in learned if agg[n]["cvar95"] < 0]
    return {
        "every_learned_and_adaptive_row_at_least_kstar_on_every_draw": {
            "met": not below,
            "rows_missing": below,
        },
        "every_learned_and_adaptive_row_certified": {
            "met": all(agg[n]["certified"] is True for n in judged),
            "rows_missing": [n for n in judged if agg[n]["certified"] is not True],
        },
        "best_learned_median_at_least_0.9": {
            "met": bool(best is not None and agg[best]["median"] >= 0.9),
            "best_row": best,
            "median": None if best is None else agg[best]["median"],
        },
        "no_learned_cvar95_across_draws_below_kstar": {
            "met": not draw_tails,
            "rows_missing": draw_tails,
        },
        "no_learned_episode_cvar95_below_kstar_on_any_draw": {
            "met": not tails,
            "rows_missing": tails,
        },
    }


def score_table(
    agg: dict[str, dict[str, Any]], heldout: int, seed: int, episodes: int, wall: float
) -> str:
    """``table.md``: one line per row (aggregates across the held-out draws and flag)."""
    head = (
        f"Benchmark: {heldout} held-out draws (family seed {seed}), "
        f"{episodes} common-random-number episodes each; wall time {wall:.0f} s.\n"
        "Normalised score: 0 = k*, 1 = exact per-agent optimum. Tail: (CVaR95 - "
        "CVaR95 of k*) / gap, worst draw. MC: the score from the evaluation episodes alone "
        "(open-loop rows are scored exactly; their MC score shows what the episodes saw). "
        "Certified: every gain played lies in the closed-loop certificate.\n\n"
        "| row | kind | certified | mean | median | range | CVaR95 (draws) | draws < k* | "
        "MC median | MC worst | worst tail | flag |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    yes = {True: "yes", False: "no", None: "—"}
    lines = [
        f"| {n} | {a['row_kind']} | {yes[a['certified']]} | {a['mean']:.3g} | "
        f"{a['median']:.3f} | [{a['min']:.3g}, {a['max']:.3f}] | {a['cvar95']:.3g} | "
        f"{a['draws_below_kstar']} | {a['median_mc']:.3f} | {a['min_mc']:.3g} | "
        f"{a['worst_tail_score']:.3g} | {a['flag'] or '—'} |"
        for n, a in agg.items()
    ]
    return head + "\n".join(lines) + "\n"


def per_draw_table(rows: list[dict[str, Any]]) -> str:
    """Scores per draw (columns) and row (lines): ``score ± CI95`` (exact rows: no CI)."""
    draws = list(dict.fromkeys(r["draw"] for r in rows))
    names = list(dict.fromkeys(r["policy"] for r in rows))
    by = {(r["draw"], r["policy"]): r for r in rows}
    out = ["| row | " + " | ".join(draws) + " |", "|---|" + "---|" * len(draws)]
    for n in names:
        cells = []
        for d in draws:
            r = by.get((d, n))
            if r is None:
                cells.append("")
            elif r["score_ci95"]:
                cells.append(f"{r['score']:.3g} ± {r['score_ci95']:.2g}")
            else:
                cells.append(f"{r['score']:.3g}")
        out.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def plot_scores(rows: list[dict[str, Any]], png: Path) -> Path:
    """Score per draw per row, with 95 % CIs (symmetric-log axis: losses can be huge)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    draws = list(dict.fromkeys(r["draw"] for r in rows))
    names = list(dict.fromkeys(r["policy"] for r in rows))
    fig = Figure(figsize=(max(6.4, 0.9 * len(draws) + 3), 4.2), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(len(names), 1)
    markers = "os^vDx+*<>ph"
    for k, name in enumerate(names):
        mine = {r["draw"]: r for r in rows if r["policy"] == name}
        x = np.array([i for i, d in enumerate(draws) if d in mine], dtype=float)
        y = np.array([mine[d]["score"] for d in draws if d in mine])
        e = np.array([mine[d]["score_ci95"] for d in draws if d in mine])
        ax.errorbar(
            x - 0.4 + (k + 0.5) * width,
            np.maximum(y, -1e6),
            yerr=e,
            fmt=markers[k % len(markers)],
            ms=5,
            capsize=2,
            label=name,
        )
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.axhline(1.0, color="black", lw=0.8, ls="--")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xticks(range(len(draws)))
    ax.set_xticklabels(draws, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("normalised score (0 = k*, 1 = exact optimum)")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(png)
    return png
