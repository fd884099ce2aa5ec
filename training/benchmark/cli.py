"""The ``benchmark`` subcommand of ``consensus-env`` (parser and command)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_benchmark"]


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, found {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, found {v}")
        return v

    return parse


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, found {text!r}") from None
    if not (v >= 0 and v < 1e9):
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, found {text!r}")
    return v


def add_benchmark(
    sub: argparse._SubParsersAction, formatter_class: type = argparse.HelpFormatter
) -> None:
    """Add ``benchmark`` to the subcommands ``sub``."""
    p = sub.add_parser(
        "benchmark",
        formatter_class=formatter_class,
        help="normalised scores (0 = k*, 1 = exact optimum) on held-out random networks",
        description="Draw a seeded family of random heterogeneous networks (Erdős–Rényi, "
        "random geometric, Watts–Strogatz, random trees, grids; N 6-16; log-uniform link "
        "noise with a few very noisy links), train the transfer law on the training split, "
        "score every baseline and learner on the held-out draws on common-random-number "
        "episodes and write a results folder. The defaults are the small suite (a few "
        "minutes on 2 cores; run with OMP_NUM_THREADS=1 on a shared machine).",
    )
    counts = (
        ("--seed", 0, 0, "family seed (the draws; also the learners' unless --learner-seed)"),
        ("--learner-seed", None, 0, "seed of CMA-ES, the transfer law and PPO (training seeds "
         "on the same draws; < 900)"),
        ("--train-draws", 5, 0, None),
        ("--heldout-draws", 6, 1, None),
        ("--episodes", 500, 2, "common-random-number evaluation episodes per draw"),
        ("--cmaes-generations", 12, 0, "CMA-ES generations on each held-out draw (0: no "
         "CMA-ES row)"),
        ("--cmaes-episodes", 32, 2, None),
        ("--cmaes-select-episodes", 256, 0, "fresh episodes on which CMA-ES keeps its mean or "
         "falls back to k* (0: the mean)"),
        ("--transfer-generations", 20, 0, "CMA-ES generations of the transfer law (0: the "
         "budget alone decides)"),
        ("--transfer-episodes", 32, 2, None),
    )  # fmt: skip
    for flag, default, low, text in counts:
        p.add_argument(flag, type=_int_at_least(low), default=default, help=text)
    p.add_argument(
        "--transfer-budget",
        type=_seconds,
        default=600.0,
        help="cap in seconds on training the transfer law on the training split (0: no row)",
    )
    p.add_argument(
        "--cmaes-select-tail",
        action="store_true",
        help="CMA-ES keeps a candidate only if its episode CVaR95 on the selection episodes "
        "is at least k*'s (else a blend toward k*, or k*)",
    )
    p.add_argument(
        "--transfer-no-layer",
        action="store_true",
        help="train the transfer law without the safety layer and report it alone (the "
        "decentralised law, uncertified) beside its play under the layer",
    )
    p.add_argument(
        "--transfer-warmup",
        action="store_true",
        help="the transfer law also learns its warm-up (prior noise level, rise limit)",
    )
    p.add_argument(
        "--adaptive-exact",
        action="store_true",
        help="add the adaptive exact-optimal row (slow for large N)",
    )
    p.add_argument(
        "--ppo-budget",
        type=_seconds,
        default=0.0,
        help="seconds of the default learner of compare (central PPO) on each held-out "
        "draw (0: no row)",
    )
    p.add_argument(
        "--ray", action="store_true", help="run the held-out draws as Ray Tune trials, one each"
    )
    p.add_argument("--address", default=None, help="Ray cluster to join (with --ray)")
    p.add_argument("--out", type=Path, default=Path("results/benchmark"))
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the earlier run in --out (its files are deleted); without it a "
        "non-empty --out is refused",
    )
    p.set_defaults(func=_cmd_benchmark)


def _cmd_benchmark(args: argparse.Namespace) -> int:
    from training.benchmark.suite import BenchmarkConfig, run_benchmark

    cfg = BenchmarkConfig(
        seed=args.seed,
        train_draws=args.train_draws,
        heldout_draws=args.heldout_draws,
        episodes=args.episodes,
        cmaes_generations=args.cmaes_generations,
        cmaes_episodes=args.cmaes_episodes,
        transfer_budget=args.transfer_budget,
        transfer_generations=args.transfer_generations or None,
        transfer_episodes=args.transfer_episodes,
        transfer_layer=not args.transfer_no_layer,
        transfer_warmup=args.transfer_warmup,
        adaptive_exact=args.adaptive_exact,
        ppo_budget=args.ppo_budget,
        learner_seed=args.learner_seed,
        cmaes_select_episodes=args.cmaes_select_episodes,
        cmaes_select_tail=args.cmaes_select_tail,
    )
    if args.address is not None and not args.ray:
        raise ValueError("--address joins a Ray cluster: it needs --ray")
    res = run_benchmark(
        cfg, out_dir=args.out, overwrite=args.overwrite, ray=args.ray, address=args.address
    )
    print((res.out_dir / "table.md").read_text())
    print(json.dumps(res.summary["targets"], indent=1, ensure_ascii=False))
    print(f"wrote {res.out_dir}")
    return 0
