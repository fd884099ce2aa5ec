"""The ``consensus-env`` command line.

Subcommands
-----------
compare
    The main job: the paper's k* and exact-optimal baselines against PPO on a
    scenario (default ``ring10``), on common-random-number episodes.
simulate
    Monte Carlo of the closed loop on a scenario (default: ring of 10
    agents, sigma = 0.5, k = k*); prints a summary and writes a PNG plot of
    the disagreement against time plus ``summary.json``.
verify
    Every claim of the paper checked against exact moments / Monte Carlo.
train
    PPO / SAC / TD3 on ``GainTuning-v0`` or shared-parameter PPO on
    ``NoisyConsensus-v0``, with checkpoints and ``--resume``.
evaluate
    Any set of policies (baselines and saved models) on the same episodes.
benchmark
    Normalised scores (0 = k*, 1 = the exact per-agent optimum) of baselines
    and learners on held-out random heterogeneous networks
    (:mod:`training.benchmark`).
sweep
    A grid of train+evaluate, Monte Carlo and verification runs from a YAML
    file, as Ray Tune trials, or an Optuna search of the grid (needs the
    ``ray`` extra).

Smoke runs
----------
With the environment variable ``CONSENSUS_ENV_SMOKE=1`` every command's work
is capped (:data:`SMOKE_CAPS`: seconds of budget, steps, episodes, paths), so
that a documented command runs as written in seconds.  The documentation test
sets it to execute the README's commands; results of a smoke run are not
results.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import pickle
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

__all__ = ["SMOKE_CAPS", "SMOKE_ENV", "build_parser", "main"]

#: The environment variable that turns every command into a smoke run.
SMOKE_ENV = "CONSENSUS_ENV_SMOKE"
#: Caps of a smoke run, by argument name (an absent optional cap is set).
SMOKE_CAPS: dict[str, float] = {"budget": 3.0, "timesteps": 1024, "episodes": 20, "paths": 64}


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` shows every option's default (argparse's own formatter).

    argparse prints defaults only for options with a help text; an option
    without one gets ``(default: ...)`` as its help, unless its default is
    ``None`` or it is a flag.
    """

    def _format_action(self, action: argparse.Action) -> str:
        if (
            action.help is None
            and action.option_strings
            and action.default is not None
            and action.default is not False
            and action.default is not argparse.SUPPRESS
        ):
            action = copy.copy(action)
            action.help = "(default: %(default)s)"
        return super()._format_action(action)

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False:  # nothing worth saying
            return action.help
        return super()._get_help_string(action)


def package_version() -> str:
    """The installed version of ``consensus-env`` (``unknown`` when not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("consensus-env")
    except PackageNotFoundError:
        return "unknown"


def _positive(text: str, kind: type, what: str, bounded: str) -> float:
    """``text`` as a finite ``kind`` > 0; else an argparse error saying ``what`` (not a
    number) or ``bounded`` (out of range) was expected."""
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, found {text!r}") from None
    if not np.isfinite(v) or v <= 0:
        found = repr(text) if kind is float else v
        raise argparse.ArgumentTypeError(f"expected {bounded}, found {found}")
    return v


def _positive_int(text: str) -> int:
    return int(_positive(text, int, "a positive integer", "a positive integer"))


def _positive_float(text: str) -> float:
    return float(_positive(text, float, "a positive number", "a finite positive number"))


def _subcommand(
    sub: argparse._SubParsersAction, name: str, help: str, description: str | None = None
) -> argparse.ArgumentParser:
    """A subcommand's parser with the help formatter every command shares."""
    return sub.add_parser(name, formatter_class=_HelpFormatter, help=help, description=description)


def _add_scenario(p: argparse.ArgumentParser, help: str | None = None) -> None:
    p.add_argument("--scenario", default="ring10", help=help)


def _add_trust_pickles(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--trust-pickles",
        action="store_true",
        help="unpickle statistics and checkpoint files (vecnormalize.pkl, state.pkl) even when "
        "no run.json of this tool lists their SHA-256; a crafted pickle runs code when loaded",
    )


def _add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the earlier run in --out (its files are deleted); without it a "
        "non-empty --out is refused",
    )


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = _subcommand(
        sub,
        "simulate",
        "Monte Carlo of the closed loop; summary + disagreement plot",
        "Monte Carlo of the noisy consensus SDE on a scenario. The default is "
        "the paper's setting: ring of 10 agents, homogeneous sigma = 0.5, k = k*.",
    )
    _add_scenario(p, "preset name or YAML/JSON file")
    p.add_argument("--sigma", type=float, default=None, help="override the scenario's sigma")
    p.add_argument(
        "--gain", type=float, default=None, help="constant gain k (default: k* of the scenario)"
    )
    p.add_argument("--paths", type=_positive_int, default=2000)
    p.add_argument("--horizon", type=_positive_float, default=10.0)
    p.add_argument("--dt", type=_positive_float, default=1e-2, help="Euler-Maruyama step")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/simulate"))
    p.add_argument(
        "--max-steps",
        type=_positive_int,
        default=None,
        help="allow more Euler-Maruyama steps per path than the default bound (10^7)",
    )
    _add_overwrite(p)
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from consensus_env.scenario.spec import resolve_scenario
    from training.outputs import atomic_write_text
    from training.rundir import claim_run_folder, json_safe
    from training.simulate import monte_carlo_summary, plot_disagreement

    console = Console()
    overrides = {} if args.sigma is None else {"sigma": args.sigma}
    sc = resolve_scenario(args.scenario, **overrides)
    ident = {k: getattr(args, k) for k in ("scenario", "sigma", "gain", "paths", "horizon", "dt")}
    with claim_run_folder(args.out, kind="simulate", identity=ident, overwrite=args.overwrite):
        summary, res = monte_carlo_summary(
            sc,
            args.gain,
            paths=args.paths,
            horizon=args.horizon,
            dt=args.dt,
            seed=args.seed,
            **({} if args.max_steps is None else {"max_steps": args.max_steps}),
        )
        atomic_write_text(args.out / "summary.json", json.dumps(json_safe(summary), indent=2))
        plot_disagreement(res, summary, args.out / "disagreement.png")
    table = Table(title=f"simulate: {sc.name} ({summary['graph']})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key, val in summary.items():
        table.add_row(key, f"{val:.6g}" if isinstance(val, float) else str(val))
    console.print(table)
    console.print(f"wrote {args.out / 'summary.json'} and {args.out / 'disagreement.png'}")
    return 0


def _add_verify(sub: argparse._SubParsersAction) -> None:
    p = _subcommand(sub, "verify", "check every claim of the paper; report.md + report.json")
    p.add_argument("--quick", action="store_true", help="CI mode (under two minutes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/verify"))
    _add_overwrite(p)
    p.set_defaults(func=_cmd_verify)


def _cmd_verify(args: argparse.Namespace) -> int:
    from consensus_env.verify import run_verification
    from training.outputs import record_output
    from training.rundir import claim_run_folder

    ident = {"quick": args.quick, "seed": args.seed}
    with claim_run_folder(args.out, kind="verify", identity=ident, overwrite=args.overwrite):
        for name in ("report.md", "report.json"):
            record_output(args.out / name)  # listed before they are written
        report = run_verification(args.out, quick=args.quick, seed=args.seed)
        for path in report.files:  # the plots and curves it wrote
            record_output(path)
    print((args.out / "report.md").read_text()[:4000])
    print(f"wrote {args.out}/report.md and report.json")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    from training.env_factory import GAIN_TUNING_ID
    from training.learners.registry import learner_names

    p = _subcommand(
        sub,
        "train",
        "train a gain tuner with stable-baselines3",
        "Train PPO/SAC/TD3 on GainTuning-v0 or shared-parameter PPO on "
        "NoisyConsensus-v0. Model files are pickles: load only trusted ones.",
    )
    p.add_argument(
        "--algo",
        default="ppo",
        choices=learner_names(cli_train=True),
        help="learner (training/learners/registry.py); mappo: TorchRL MAPPO on "
        "NoisyConsensus-v0 (training/learners/mappo.py)",
    )
    p.add_argument("--env", default=GAIN_TUNING_ID, help="env id")
    _add_scenario(p, "preset name or YAML/JSON file")
    p.add_argument("--hyperparams", type=Path, default=None, help="RL Zoo-format YAML file")
    p.add_argument("--timesteps", type=_positive_int, default=None)
    p.add_argument("--budget", type=_positive_float, default=None, help="wall-time seconds")
    p.add_argument("--n-envs", type=_positive_int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint-every", type=_positive_int, default=50_000)
    p.add_argument("--eval-every", type=int, default=20_000)
    p.add_argument("--out", type=Path, default=Path("runs/train"))
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its latest state: the end of a finished run, "
        "else the last checkpoint (algorithm, env, scenario, number of envs and "
        "hyperparameters must match)",
    )
    _add_overwrite(p)
    _add_trust_pickles(p)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    from training.learners.registry import get_learner

    return get_learner(args.algo).train_cli(args)


POLICY_HELP = (
    "policies: k_star, small_gain, exact_constant, exact_schedule, exact_agents, oracle, "
    "adaptive_k_star (k* at the online sigma estimate: pooled, or each agent's own links in "
    "per-agent scenarios), adaptive_k_star_pooled, adaptive_exact (exact-optimal gains at the "
    "estimate), certified_adaptive_k_star (k* at a confidence-weighted estimate, from k*(σ̄) "
    "up, inside the closed-loop certificate), fixed:<k>, model:<path to .zip> (played with the "
    "normalisation statistics saved with it: <name>_vecnormalize.pkl, or vecnormalize.pkl "
    "beside a model.zip, from the same folder) or model:<path to mappo.pt>, "
    "safe:<any of these> (behind the safety layer)"
)


def _policy_from_spec(spec: str, sc, trust_pickles: bool = False):
    from agents import baselines as b
    from agents.adaptive import AdaptiveExact, AdaptiveKStar
    from agents.adaptive_certified import CertifiedAdaptiveKStar
    from training.env_factory import is_multi_agent
    from training.learners.sb3_policy import load_rl_policy, vecnormalize_for

    multi = is_multi_agent(sc)
    if spec.startswith("safe:"):
        from agents.safety import SafetyLayer

        inner = _policy_from_spec(spec[5:], sc, trust_pickles)
        # A central model of a per-agent scenario keeps its central actions.
        return SafetyLayer(inner, sc, multi_agent=getattr(inner, "multi_agent", multi))
    local = "local" if multi and sc.noise == "channel" else "central"
    named = {
        "adaptive_k_star": lambda: AdaptiveKStar(sc, multi_agent=multi, scope=local),
        "adaptive_k_star_pooled": lambda: AdaptiveKStar(sc, multi_agent=multi),
        "adaptive_exact": lambda: AdaptiveExact(sc, multi_agent=multi),
        "certified_adaptive_k_star": lambda: CertifiedAdaptiveKStar(
            sc, multi_agent=multi, scope=local
        ),
        "k_star": lambda: b.k_star_policy(sc, multi_agent=multi),
        "small_gain": lambda: b.small_gain_policy(sc, multi_agent=multi),
        "exact_constant": lambda: b.exact_optimal_constant(sc, multi_agent=multi),
        "exact_schedule": lambda: b.exact_optimal_schedule(sc, multi_agent=multi),
        "exact_agents": lambda: b.exact_optimal_agent_gains(sc),
        "oracle": lambda: b.oracle_k_star_policy(sc, multi_agent=multi),
    }
    if spec in named:
        try:
            return named[spec]()
        except ValueError as exc:
            raise ValueError(f"policy {spec!r} does not apply: {exc}") from None
    if spec.startswith("fixed:"):
        try:
            k = float(spec.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"bad policy {spec!r}: expected fixed:<number>") from None
        return b.fixed_gain_policy(sc, k, multi_agent=multi)
    if spec.startswith("model:") and spec.endswith(".pt"):
        from training.learners.mappo import load_mappo_policy

        return load_mappo_policy(Path(spec.split(":", 1)[1]))
    if spec.startswith("model:"):
        path = Path(spec.split(":", 1)[1])
        return load_rl_policy(
            path, vecnormalize_for(path), sc, name=path.stem, trust_pickles=trust_pickles
        )
    raise ValueError(f"unknown policy {spec!r}; {POLICY_HELP}")


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = _subcommand(sub, "evaluate", "evaluate policies on common random numbers")
    _add_scenario(p)
    p.add_argument("--policies", nargs="+", default=["k_star", "exact_constant"], help=POLICY_HELP)
    p.add_argument("--episodes", type=_positive_int, default=1000)
    p.add_argument("--seed", type=int, default=1_000_000)
    p.add_argument("--epsilon", type=_positive_float, default=1e-2)
    p.add_argument("--out", type=Path, default=Path("results/evaluate"))
    _add_overwrite(p)
    _add_trust_pickles(p)
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from agents.baselines import policy_expected_return
    from consensus_env.scenario.spec import resolve_scenario
    from training.env_factory import is_multi_agent
    from training.evaluate import evaluate
    from training.rundir import claim_run_folder

    sc = resolve_scenario(args.scenario)
    policies = [_policy_from_spec(s, sc, args.trust_pickles) for s in args.policies]
    ident = {k: getattr(args, k) for k in ("scenario", "policies", "episodes", "seed", "epsilon")}
    with claim_run_folder(args.out, kind="evaluate", identity=ident, overwrite=args.overwrite):
        report = evaluate(
            policies,
            sc,
            episodes=args.episodes,
            seed=args.seed,
            epsilon=args.epsilon,
            multi_agent=is_multi_agent(sc),
            exact_return=lambda p: policy_expected_return(sc, p),
        )
        report.write(args.out)
    print(report.table())
    print(f"wrote {args.out}")
    return 0


def _add_compare(sub: argparse._SubParsersAction) -> None:
    from training.learners.registry import learner_names

    p = _subcommand(
        sub,
        "compare",
        "the main job: k* and exact optima against PPO-tuned gains",
        "Compute the baselines, train PPO within a wall-time budget, evaluate "
        "everything on common-random-number episodes, print the table and write a results "
        "folder. Scenarios: a=ring10 (default), b=hetero_ring10, c=unknown_sigma, "
        "d=speed_vs_error, or a YAML/JSON file.",
    )
    _add_scenario(p)
    p.add_argument("--budget", type=_positive_float, default=300.0, help="PPO seconds")
    p.add_argument("--timesteps", type=_positive_int, default=None, help="cap on PPO steps")
    p.add_argument("--episodes", type=_positive_int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/compare"))
    p.add_argument("--hyperparams", type=Path, default=None, help="RL Zoo-format PPO file")
    p.add_argument(
        "--algo",
        default="ppo",
        choices=learner_names(),
        help="learner (training/learners/registry.py); benchmarl:mappo, benchmarl:ippo and "
        "benchmarl:maddpg train BenchMARL's algorithms on NoisyConsensus-v0 (needs "
        "pip install --no-deps benchmarl)",
    )
    searches = learner_names("search")
    p.add_argument(
        "--also",
        nargs="*",
        default=[],
        choices=searches,
        help=f"further learners ({', '.join(searches)})",
    )
    p.add_argument(
        "--env",
        default=None,
        help="env id the learner trains on (default: consensus_env/GainTuning-v0, one "
        "central policy of all N gains with scaled PPO settings, on a per-agent scenario "
        "with action_mode 'gain'; the scenario's own env otherwise); "
        "consensus_env/NoisyConsensus-v0 trains the decentralised shared policy",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted comparison in --out with the same settings: a model "
        "whose training finished is reused, the rest is redone",
    )
    _add_overwrite(p)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args: argparse.Namespace) -> int:
    from training.compare.run import compare, format_summary

    names = ("budget", "episodes", "seed", "timesteps", "hyperparams", "algo", "overwrite")
    settings = {k: getattr(args, k) for k in (*names, "env", "resume")}
    settings.update(out_dir=args.out, progress_bar=not args.no_progress, also=tuple(args.also))
    res = compare(args.scenario, **settings)
    print(res.report.table())
    print(format_summary(res.summary))
    print(f"wrote {res.out_dir}")
    return 0


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        formatter_class=_HelpFormatter,
        help="a grid of train/evaluate, Monte Carlo and verify runs on Ray Tune",
        description="Run every run of a sweep file (YAML: name, defaults, grid, runs; see "
        "training/sweeps/spec.py and training/sweeps/tiny.yml) as Ray Tune trials, or search "
        "its grid with Optuna (--search optuna). Each run writes OUT/<run_id>/ (metrics.json, "
        "model, plots); the driver writes OUT/results.csv, OUT/results.md and "
        "OUT/plots/<metric>.png; Tune's experiment is OUT/tune/. --resume restores it (failed "
        "runs are retried). One sweep per folder: a non-empty OUT needs --resume or --overwrite, "
        "and a sweep running in OUT locks it against a second one. "
        'Needs Ray: pip install -e ".[ray]".',
    )
    p.add_argument("sweep_file", type=Path, metavar="SWEEP.yml", help="sweep file")
    p.add_argument("--address", default=None, help="Ray cluster address (default: local)")
    p.add_argument("--resume", action="store_true", help="skip runs already complete")
    p.add_argument(
        "--overwrite", action="store_true", help="delete the earlier sweep in --out first"
    )
    p.add_argument("--out", type=Path, default=None, help="default: results/sweeps/<name>")
    p.add_argument("--num-cpus", type=_positive_int, default=None, help="CPUs of local Ray")
    p.add_argument(
        "--max-failures",
        type=int,
        default=0,
        help="retries of a failed run within the sweep (Tune's FailureConfig)",
    )
    p.add_argument(
        "--search",
        choices=("grid", "optuna"),
        default="grid",
        help="run the whole grid, or sample it with Optuna (needs --metric and --mode)",
    )
    p.add_argument("--metric", default=None, help="metric a search optimises")
    p.add_argument("--mode", choices=("min", "max"), default=None, help="direction of --metric")
    p.add_argument("--num-samples", type=_positive_int, default=8, help="trials of a search")
    p.add_argument("--search-seed", type=int, default=0, help="seed of the search's sampler")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from training.sweeps.run import run_sweep

    try:
        res = run_sweep(
            args.sweep_file,
            args.out,
            resume=args.resume,
            overwrite=args.overwrite,
            address=args.address,
            num_cpus=args.num_cpus,
            progress=not args.no_progress,
            max_failures=args.max_failures,
            search=args.search,
            metric=args.metric,
            mode=args.mode,
            num_samples=args.num_samples,
            seed=args.search_seed,
        )
    except ImportError as exc:
        print(f"consensus-env sweep: error: {exc}", file=sys.stderr)
        return 2
    if (res.out_dir / "results.md").is_file():
        print((res.out_dir / "results.md").read_text()[:4000])
    print(
        f"{len(res.executed)} runs executed ({len(res.failed)} failed), "
        f"{len(res.skipped)} skipped as complete, {res.wall_seconds:.1f} s; "
        f"wrote {res.out_dir}/results.csv, results.md and plots/"
    )
    if res.best is not None:
        print(
            f"best of the search: {res.best['metric']} = {res.best['value']} at "
            f"{res.best['point']} (run {res.best['run_id']}); all trials in "
            f"{res.out_dir}/search.csv"
        )
    return 1 if res.failed else 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="consensus-env",
        description="Multi-agent consensus with relative-state-dependent measurement noise.",
        formatter_class=_HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_compare(sub)
    _add_simulate(sub)
    _add_verify(sub)
    _add_train(sub)
    _add_evaluate(sub)
    _add_sweep(sub)
    from training.benchmark.cli import add_benchmark

    add_benchmark(sub, _HelpFormatter)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``consensus-env`` console script.

    Every command but ``simulate`` runs BLAS on one thread (``threadpoolctl``):
    their matrices are small (moment operators of a few hundred rows), where
    a second thread only adds hand-offs, and their exact numbers then do not
    depend on the machine's thread count.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if os.environ.get(SMOKE_ENV, "") not in ("", "0"):
        _smoke(args)
    try:
        if args.command == "simulate":  # large dense batches: BLAS threads pay off
            return int(args.func(args) or 0)
        with threadpool_limits(limits=1, user_api="blas"):
            return int(args.func(args) or 0)
    except (ValueError, TypeError, OSError, pickle.UnpicklingError) as exc:
        # OSError: PermissionError, NotADirectoryError, ... carry the path in the message.
        print(f"consensus-env {args.command}: error: {_describe(exc)}", file=sys.stderr)
        return 2


def _smoke(args: argparse.Namespace) -> None:
    """Cap ``args`` at :data:`SMOKE_CAPS` (module docstring: smoke runs)."""
    for name, cap in SMOKE_CAPS.items():
        if not hasattr(args, name):
            continue
        value = getattr(args, name)
        kind = type(cap)
        setattr(args, name, kind(cap) if value is None else min(value, kind(cap)))
    print(
        f"consensus-env: {SMOKE_ENV} is set: a smoke run, capped at {SMOKE_CAPS}", file=sys.stderr
    )


def _describe(exc: BaseException) -> str:
    """An error message that names the file for an ``OSError``."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.strerror}: {exc.filename}"
    if isinstance(exc, pickle.UnpicklingError):
        return f"a pickle file is corrupt or not from this tool: {exc}"
    return str(exc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
