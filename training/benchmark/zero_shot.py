"""The transfer law of a benchmark run, played zero-shot on any per-agent scenario.

``python -m training.benchmark.zero_shot RUN/summary.json --scenario hetero_ring10``
plays the law with the run's ``theta`` (:class:`~training.benchmark.transfer.LocalEstimateLaw`)
without the safety layer, under it, and the layer's own control
(:func:`~training.benchmark.suite.layer_alone`) on ``episodes`` common-random-number
episodes (seeds from :data:`~training.benchmark.suite.EVAL_SEED`), each paired against
k* on the same episodes.  Per row: the normalised score
``(mean R - mean R_k*) / (R_opt - R_k*) `` with its 95 % CI, the distance from the
exact per-agent optimum ``(R - R_opt) / |R_opt|`` (``R = R_k* + mean(R - R_k*)``),
the episode tail score ``(CVaR95 - CVaR95_k*) / gap`` and the divergence rate.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from consensus_env.scenario.spec import Scenario, resolve_scenario
from training.benchmark.suite import EVAL_SEED, exact_anchors, layer_alone
from training.benchmark.transfer import LocalEstimateLaw, certificate_for
from training.evaluate import rollout
from training.stats import cvar

__all__ = ["main", "play_zero_shot"]


def play_zero_shot(sc: Scenario, theta: Any, episodes: int = 1000) -> dict[str, Any]:
    """The rows of the module docstring on ``sc`` for the law ``theta``."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 2:
        raise ValueError(f"episodes must be an integer >= 2, found {episodes!r}")
    theta = np.asarray(theta, dtype=np.float64)
    kstar, _, r_k, r_o = exact_anchors(sc)
    gap = r_o - r_k
    kw = {"episodes": episodes, "seed": EVAL_SEED, "num_envs": 250, "multi_agent": True}
    ref = rollout(kstar, sc, **kw).returns
    cert = certificate_for(sc)
    out: dict[str, Any] = {"scenario": sc.name, "episodes": episodes, "theta": theta.tolist()}
    for tag, pol in (
        ("no layer", LocalEstimateLaw(sc, theta)),
        ("layer", LocalEstimateLaw(sc, theta, certificate=cert)),
        ("layer alone", layer_alone(sc, cert)),
    ):
        ro = rollout(pol, sc, **kw)
        d = ro.returns - ref
        ci = 1.959963984540054 * float(np.std(d, ddof=1)) / np.sqrt(episodes)
        value = r_k + float(np.mean(d))
        out[tag] = {
            "score": float(np.mean(d)) / gap,
            "ci95": ci / gap,
            "from_optimum": (value - r_o) / abs(r_o),
            "from_optimum_ci95": ci / abs(r_o),
            "tail_score": (cvar(ro.returns, 0.95) - cvar(ref, 0.95)) / gap,
            "diverged_fraction": float(ro.diverged.mean()),
        }
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Command line of the module docstring; prints and optionally writes the rows."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("summary", type=Path, help="summary.json of a benchmark run")
    p.add_argument("--scenario", default="hetero_ring10", help="preset name or scenario file")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    args = p.parse_args(argv)
    transfer = json.loads(args.summary.read_text()).get("transfer")
    if not transfer:
        raise ValueError(f"{args.summary} holds no transfer law (a run with --transfer-budget 0?)")
    res = play_zero_shot(resolve_scenario(args.scenario), transfer["theta"], args.episodes)
    text = json.dumps(res, indent=1)
    print(text)
    if args.out is not None:
        args.out.write_text(text)
    return res


if __name__ == "__main__":  # pragma: no cover
    main()
