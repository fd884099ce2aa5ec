"""Fair evaluation of gain policies with common random numbers.

Every policy is run on the same episodes: episode ``j`` is seeded ``seed + j``
(``gymnasium.utils.seeding.np_random``), so all policies see the same initial
states, the same noise levels and -- because the number of random draws per
step never depends on the action -- the same Brownian increments.  Differences
between policies are therefore paired, and their confidence intervals are far
tighter than those of independent runs.

Central policies run on the native vector env of ``GainTuning-v0``
(observations exactly as in training); per-agent policies on the batched
per-agent view behind ``NoisyConsensus-v0``.  On a per-agent scenario with
``action_mode="gain"`` a policy whose ``multi_agent`` attribute is ``False``
(a central model of all ``N`` gains) runs on the central env: both envs draw
the same initial state and Brownian increments from an episode's seed, so
its returns stay paired with the per-agent policies'.

Metrics (per policy): mean return with a 95% CI; the paired difference against
a reference policy (the paper's ``k*``) with its 95% CI; ``E ||delta(t)||^2 /
||delta(0)||^2`` over time; the time to reach ``||delta||^2 / ||delta(0)||^2 <=
epsilon``; the consensus-value error ``E ||avg x(T) - avg x(0)||^2`` at the
horizon; the divergence rate; for open-loop policies with the ``ms``
reward, the exact expected return from the moment engine; and the wall
seconds the policy's evaluation took (``eval_seconds``).

Heavy tails (:mod:`training.stats`): beside the normal intervals every row
carries the bootstrap (BCa) interval of the mean return and the paired
bootstrap interval of the difference against the reference, the median, the
10 % and 1 % return quantiles (the 90 % / 99 % cost quantiles), ``CVaR_95``
of the return (mean of the worst 5 % of episodes) and the fraction of
episodes whose ``||delta||^2`` ever rose above its start.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Policy, StepContext
from consensus_env.plotting import label_axes, save_figure
from consensus_env.scenario.spec import Scenario
from training.outputs import atomic_write_text, record_output
from training.rundir import strict_json_dumps
from training.stats import bootstrap_ci, exceed_fraction, tail_summary

__all__ = ["EvaluationReport", "PolicyRollouts", "evaluate", "mean_ci", "rollout"]

Z95 = 1.959963984540054


def _bracket(low: float, high: float, fmt: str) -> str:
    """``[low, high]``, or a note when the interval is undefined (one episode)."""
    if not (np.isfinite(low) and np.isfinite(high)):
        return "(no CI: too few episodes)"
    return f"[{low:{fmt}}, {high:{fmt}}]"


def _csv_cell(value: Any) -> Any:
    if isinstance(value, float | np.floating) and np.isnan(value):
        return ""
    return value


@dataclass
class PolicyRollouts:
    """Per-episode records of one policy.

    Attributes
    ----------
    name : str
        Policy name.
    returns : ndarray, shape (E,)
        Episode returns (sum of rewards until the episode ended).
    rel_disagreement : ndarray, shape (E, T + 1)
        ``||delta(t_k)||^2 / ||delta(0)||^2`` at the control times (held at
        its last value after a divergence).
    drift_sq : ndarray, shape (E, T + 1)
        ``||avg x(t_k) - avg x(0)||^2``.
    gains : ndarray, shape (E, T) or (E, T, N)
        Gains applied.
    diverged : ndarray of bool, shape (E,)
        Episodes that ended by divergence.
    times : ndarray, shape (T + 1,)
        Control times.
    open_loop : bool
        Whether the policy is open loop.
    exact_return : float or None
        Exact expected return (open-loop policies, ``ms`` reward).
    wall_seconds : float
        Wall time of this policy's evaluation (its episodes and its exact
        return), set by :func:`evaluate`; ``nan`` for a bare :func:`rollout`.
    """

    name: str
    returns: np.ndarray
    rel_disagreement: np.ndarray
    drift_sq: np.ndarray
    gains: np.ndarray
    diverged: np.ndarray
    times: np.ndarray
    open_loop: bool = False
    oracle: bool = False
    exact_return: float | None = None
    wall_seconds: float = float("nan")


def mean_ci(x: np.ndarray) -> tuple[float, float]:
    """Mean and half-width of its normal 95% confidence interval."""
    x = np.asarray(x, dtype=np.float64)
    if x.size < 2:
        return float(x.mean()), float("nan")
    return float(x.mean()), float(Z95 * x.std(ddof=1) / np.sqrt(x.size))


def _pm(mean: float, ci: float, fmt: str, ci_fmt: str | None = None) -> str:
    """``mean ± ci``, or ``mean (no CI: 1 episode)`` when the CI is undefined."""
    if not np.isfinite(ci):
        return f"{mean:{fmt}} (no CI: 1 episode)"
    return f"{mean:{fmt}} ± {ci:{ci_fmt or fmt}}"


def _episode_rngs(seeds: Sequence[int]) -> list[np.random.Generator]:
    from gymnasium.utils import seeding

    return [seeding.np_random(int(s))[0] for s in seeds]


def rollout(
    policy: Policy,
    scenario: Scenario,
    *,
    episodes: int,
    seed: int = 0,
    num_envs: int = 256,
    multi_agent: bool = False,
    on_chunk: Callable[[int], None] | None = None,
) -> PolicyRollouts:
    """Run ``policy`` on episodes ``seed .. seed + episodes - 1``.

    Parameters
    ----------
    policy : Policy
        Central (``multi_agent=False``) or per-agent policy.
    scenario : Scenario
        The task.
    episodes : int
        Number of episodes.
    seed : int
        Episode ``j`` is seeded ``seed + j``.
    num_envs : int
        Episodes advanced together (does not change the result).
    multi_agent : bool
        Use the per-agent environment.
    on_chunk : callable, optional
        Called with the number of episodes of each finished chunk (progress).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, found {episodes}")
    steps = scenario.max_steps
    rets, dis, drift, gains, div = [], [], [], [], []
    for lo in range(0, episodes, num_envs):
        seeds = list(range(seed + lo, seed + min(episodes, lo + num_envs)))
        runner = _MultiAgentRunner if multi_agent else _CentralRunner
        out = runner(scenario, len(seeds)).run(policy, seeds, steps)
        rets.append(out[0])
        dis.append(out[1])
        drift.append(out[2])
        gains.append(out[3])
        div.append(out[4])
        if on_chunk is not None:
            on_chunk(len(seeds))
    times = np.arange(steps + 1) * scenario.control_interval
    return PolicyRollouts(
        name=policy.name,
        returns=np.concatenate(rets),
        rel_disagreement=np.concatenate(dis),
        drift_sq=np.concatenate(drift),
        gains=np.concatenate(gains),
        diverged=np.concatenate(div),
        times=times,
        open_loop=policy.open_loop,
        oracle=policy.oracle,
    )


class _Runner:
    def __init__(self, scenario: Scenario, batch: int) -> None:
        self.scenario, self.batch = scenario, batch

    def _record(
        self,
        steps: int,
        first: Callable[[], tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]],
        measurements: Callable[[], np.ndarray],
        advance: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, Any]],
        policy: Policy,
        gain_shape: tuple[int, ...],
    ) -> tuple[np.ndarray, ...]:
        b = self.batch
        obs, delta0, priv = first()
        rets = np.zeros(b)
        dis = np.ones((b, steps + 1))
        drift = np.zeros((b, steps + 1))
        gains = np.zeros((b, steps, *gain_shape))
        alive = np.ones(b, dtype=bool)
        diverged = np.zeros(b, dtype=bool)
        policy.reset(b)
        for t in range(steps):
            ctx = StepContext(step=np.full(b, t), privileged=priv, measurements=measurements())
            action = policy.act(obs, ctx)
            obs, reward, done, (delta_sq, drift_sq, gain, div) = advance(action)
            rets[alive] += reward[alive]
            dis[:, t + 1] = np.where(alive, delta_sq / delta0, dis[:, t])
            drift[:, t + 1] = np.where(alive, drift_sq, drift[:, t])
            gains[:, t] = np.where(alive.reshape(-1, *([1] * len(gain_shape))), gain, 0.0)
            diverged |= alive & div
            alive &= ~done
            if not alive.any():
                dis[:, t + 2 :] = dis[:, t + 1 : t + 2]
                drift[:, t + 2 :] = drift[:, t + 1 : t + 2]
                break
        return rets, dis, drift, gains, diverged


class _CentralRunner(_Runner):
    def run(self, policy: Policy, seeds: list[int], steps: int) -> tuple[np.ndarray, ...]:
        from consensus_env.envs.vector import GainTuningVectorEnv

        env = GainTuningVectorEnv(self.batch, self.scenario)
        state: dict[str, Any] = {}

        def first():
            obs, info = env.reset(seed=seeds)
            state["delta0"] = np.maximum(info["delta_sq"], 1e-300)
            return obs, state["delta0"], {"sigma": np.asarray(info["sigma"])}

        def advance(action):
            obs, reward, term, trunc, info = env.step(action)
            done = term | trunc
            extra = (info["delta_sq"], info["drift_sq"], info["gain"], info["diverged"])
            return obs, np.asarray(reward, dtype=np.float64), done, extra

        try:
            return self._record(
                steps,
                first,
                lambda: env.engine.measurements.copy(),
                advance,
                policy,
                _gain_shape(self.scenario),
            )
        finally:
            env.close()


def _gain_shape(sc: Scenario) -> tuple[int, ...]:
    if sc.action_mode == "matrix":
        return (sc.state_dim, sc.state_dim)
    if sc.action_mode == "gain":
        return (sc.num_agents,)
    return ()


class _MultiAgentRunner(_Runner):
    def run(self, policy: Policy, seeds: list[int], steps: int) -> tuple[np.ndarray, ...]:
        from consensus_env.envs.agent_batch import AgentBatch

        # A learned policy sees the observation options it was trained with.
        ab = AgentBatch(
            self.scenario, self.batch, observation=getattr(policy, "observation_options", None)
        )
        eng = ab.engine

        def first():
            ab.reset(np.arange(self.batch), _episode_rngs(seeds))
            delta0 = np.maximum(eng.delta_sq.copy(), 1e-300)
            return ab.observe(), delta0, {"sigma": eng.sigma.copy()}

        def advance(action):
            out, _ = ab.step(action)
            done = out.terminated | out.truncated
            extra = (out.delta_sq, out.drift_sq, ab.gains.copy(), out.terminated)
            return ab.observe(), out.reward, done, extra

        return self._record(
            steps,
            first,
            lambda: eng.measurements.copy(),
            advance,
            policy,
            (self.scenario.num_agents,),
        )


@dataclass
class EvaluationReport:
    """Metrics of every evaluated policy (see the module docstring)."""

    scenario: str
    episodes: int
    seed: int
    reference: str
    epsilon: float
    rows: list[dict[str, Any]] = field(default_factory=list)
    rollouts: dict[str, PolicyRollouts] = field(default_factory=dict)
    #: Theorem 4.1's sandwich for the reference gain: (lambda_min, lambda_max) of Psi_K.
    paper_bounds: tuple[float, float] | None = None

    def table(self) -> str:
        """A markdown table of the main metrics."""
        head = (
            "| policy | mean return ± 95% CI | paired diff vs "
            f"{self.reference} ± 95% CI | exact E[return] | diverged | "
            f"median time to ε={self.epsilon:g} | E‖avg(T)−avg(0)‖² | eval s |\n"
            "|---|---|---|---|---|---|---|---|\n"
        )
        lines = []
        for r in self.rows:
            exact = "—" if r["exact_return"] is None else f"{r['exact_return']:.4f}"
            lines.append(
                f"| {r['policy']}{' (oracle)' if r['oracle'] else ''} | "
                f"{_pm(r['mean_return'], r['return_ci'], '.4f')} | "
                f"{_pm(r['paired_diff'], r['paired_ci'], '+.4f', '.4f')} | {exact} | "
                f"{100 * r['diverged_fraction']:.1f}% | {r['median_time_to_eps']:.3g} | "
                f"{_pm(r['consensus_error'], r['consensus_error_ci'], '.4g', '.2g')} | "
                f"{r['eval_seconds']:.3g} |"
            )
        return head + "\n".join(lines) + "\n"

    def tail_table(self) -> str:
        """A markdown table of the heavy-tail metrics (see :mod:`training.stats`)."""
        head = (
            "| policy | mean return, bootstrap 95% CI | paired diff vs "
            f"{self.reference}, paired bootstrap 95% CI | median | q10 | q01 | CVaR95 | "
            "P(‖δ‖² ever > start) |\n|---|---|---|---|---|---|---|---|\n"
        )
        lines = [
            f"| {r['policy']} | {_bracket(r['return_boot_low'], r['return_boot_high'], '.4f')} | "
            f"{_bracket(r['paired_boot_low'], r['paired_boot_high'], '+.4f')} | "
            f"{r['return_median']:.4f} | {r['return_q10']:.4f} | {r['return_q01']:.4f} | "
            f"{r['return_cvar95']:.4f} | {100 * r['exceed_start_fraction']:.1f}% |"
            for r in self.rows
        ]
        return head + "\n".join(lines) + "\n"

    def write(self, out_dir: Path) -> list[Path]:
        """Write ``table.md``, ``results.csv``, ``results.json`` and PNG plots."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        # Each file atomically: a full disk leaves the earlier file or none, never
        # a truncated one in a folder that looks finished; results.json last.
        atomic_write_text(
            out / "table.md",
            f"Scenario `{self.scenario}`, {self.episodes} common-random-number episodes "
            f"(seeds {self.seed}..{self.seed + self.episodes - 1}).\n\n"
            + self.table()
            + "\nTails (returns are rewards: q10/q01 are the 90 %/99 % cost quantiles, "
            "CVaR95 the mean of the worst 5 % of episodes).\n\n" + self.tail_table(),
        )
        buf = io.StringIO(newline="")
        writer = csv.DictWriter(buf, fieldnames=list(self.rows[0]))
        writer.writeheader()
        # An undefined entry (a CI of one episode) is empty, as results.json's null.
        writer.writerows({k: _csv_cell(v) for k, v in r.items()} for r in self.rows)
        atomic_write_text(out / "results.csv", buf.getvalue())
        atomic_write_text(
            out / "results.json",
            strict_json_dumps(
                {
                    "scenario": self.scenario,
                    "episodes": self.episodes,
                    "seed": self.seed,
                    "reference": self.reference,
                    "epsilon": self.epsilon,
                    "policies": self.rows,
                    "curves": {
                        name: {
                            "times": ro.times.tolist(),
                            "mean_rel_disagreement": ro.rel_disagreement.mean(0).tolist(),
                            "mean_gain": ro.gains.reshape(ro.gains.shape[0], ro.gains.shape[1], -1)
                            .mean(axis=(0, 2))
                            .tolist(),
                        }
                        for name, ro in self.rollouts.items()
                    },
                },
                indent=2,
                default=float,
            ),
        )
        plots = _plots(self, out)
        for png in plots:  # written by matplotlib: listed in the run folder's run.json
            record_output(png)
        return [out / "table.md", out / "results.csv", out / "results.json", *plots]


def _time_to_eps(ro: PolicyRollouts, eps: float) -> np.ndarray:
    hit = ro.rel_disagreement <= eps
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
    return np.where(first >= 0, ro.times[np.maximum(first, 0)], np.inf)


def evaluate(
    policies: Sequence[Policy],
    scenario: Scenario,
    *,
    episodes: int = 1000,
    seed: int = 0,
    num_envs: int = 250,
    reference: str | None = None,
    epsilon: float = 1e-2,
    multi_agent: bool = False,
    exact_return: Callable[[Policy], float | None] | None = None,
    progress: bool = False,
) -> EvaluationReport:
    """Evaluate ``policies`` on the same episodes; see the module docstring.

    Parameters
    ----------
    policies : sequence of Policy
        Policies with distinct names.
    scenario : Scenario
        The task.
    episodes, seed, num_envs :
        Episodes ``seed .. seed + episodes - 1``, ``num_envs`` at a time.
    reference : str, optional
        Name of the policy the paired differences are taken against
        (default: the first).
    epsilon : float
        Disagreement level for the time-to-epsilon metric.
    multi_agent : bool
        Run on the per-agent environment; a policy with ``multi_agent = False``
        runs on the central one regardless (see the module docstring).
    exact_return : callable, optional
        ``policy -> exact expected return`` (``None`` where not applicable).
    progress : bool
        Show an ``evaluate`` bar on stderr (episodes of all policies).
    """
    names = [p.name for p in policies]
    reference = _check_policies(policies, scenario, reference, multi_agent)
    report = EvaluationReport(scenario.name, episodes, seed, reference, epsilon)
    from training.progress import progress_bar

    bar = progress_bar(
        len(policies) * episodes, desc="evaluate", unit="episode", disable=not progress
    )
    for p in policies:
        bar.set_postfix_str(p.name, refresh=False)
        start = time.perf_counter()
        ro = rollout(
            p,
            scenario,
            episodes=episodes,
            seed=seed,
            num_envs=num_envs,
            multi_agent=multi_agent and getattr(p, "multi_agent", True),
            on_chunk=bar.update,
        )
        if exact_return is not None and p.open_loop:
            ro.exact_return = exact_return(p)
        ro.wall_seconds = time.perf_counter() - start
        report.rollouts[p.name] = ro
    bar.close()
    report.paper_bounds = _theorem_4_1_rates(policies[names.index(reference)], scenario)
    ref = report.rollouts[reference].returns
    for name, ro in report.rollouts.items():
        report.rows.append(_row(name, ro, ref, name == reference, epsilon))
    return report


def _check_policies(
    policies: Sequence[Policy], scenario: Scenario, reference: str | None, multi_agent: bool
) -> str:
    """Refuse duplicate names, no policies, a per-agent policy on a central scenario
    and an unknown ``reference``; the reference's name (default: the first policy)."""
    names = [p.name for p in policies]
    if len(set(names)) != len(names):
        raise ValueError(f"policy names must be distinct, found {names}")
    if not policies:
        raise ValueError("no policies to evaluate")
    # A central policy may play a per-agent scenario (on its central twin, all N
    # gains at once); a per-agent policy has no env to act on in a central one.
    for p in policies:
        if getattr(p, "multi_agent", False) and not multi_agent:
            raise ValueError(
                f"policy {p.name!r} acts on the per-agent env, but scenario "
                f"{scenario.name!r} is central (action_mode {scenario.action_mode!r})"
            )
    reference = reference or names[0]
    if reference not in names:
        raise ValueError(f"reference policy {reference!r} is not among {names}")
    return reference


def _row(
    name: str, ro: PolicyRollouts, ref: np.ndarray, is_reference: bool, epsilon: float
) -> dict[str, Any]:
    """One row of the report: returns with normal and bootstrap 95% intervals, the
    paired difference against the reference's returns ``ref``, time to ``epsilon``,
    consensus error and tails."""
    mean, ci = mean_ci(ro.returns)
    dmean, dci = mean_ci(ro.returns - ref)
    tte = _time_to_eps(ro, epsilon)
    cerr, cci = mean_ci(ro.drift_sq[:, -1])
    boot = bootstrap_ci(ro.returns)
    pboot = (0.0, 0.0) if is_reference else bootstrap_ci(ro.returns, ref)
    return {
        "policy": name,
        "oracle": ro.oracle,
        "open_loop": ro.open_loop,
        "mean_return": mean,
        "return_ci": ci,
        "paired_diff": dmean,
        "paired_ci": 0.0 if is_reference else dci,
        "exact_return": ro.exact_return,
        "diverged_fraction": float(ro.diverged.mean()),
        "median_time_to_eps": float(np.median(tte)),
        "reached_eps_fraction": float(np.isfinite(tte).mean()),
        "consensus_error": cerr,
        "consensus_error_ci": cci,
        "final_rel_disagreement": float(ro.rel_disagreement[:, -1].mean()),
        "mean_gain": float(ro.gains.mean()),
        "return_boot_low": boot[0],
        "return_boot_high": boot[1],
        "paired_boot_low": pboot[0],
        "paired_boot_high": pboot[1],
        **tail_summary(ro.returns),
        "exceed_start_fraction": exceed_fraction(ro.rel_disagreement),
        "eval_seconds": ro.wall_seconds,
    }


def _theorem_4_1_rates(policy: Policy, sc: Scenario) -> tuple[float, float] | None:
    """``(lambda_min, lambda_max)`` of ``Psi_K`` for a constant central gain, where
    Theorem 4.1 applies (linear noise, independent channels, fixed graph)."""
    from agents.base import ConstantGain
    from consensus_env.theory import theorem_4_1

    if not isinstance(policy, ConstantGain) or sc.resample_graph or sc.sigma_range:
        return None
    try:
        net = sc.build_network()
        th = theorem_4_1(net, sc.build_noise(net), policy.gain, sc.state_dim)
    except (TypeError, ValueError):
        return None
    return th.lambda_min, th.lambda_max


def _plots(report: EvaluationReport, out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    paths = []
    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    ax = fig.subplots()
    for name, ro in report.rollouts.items():
        ax.semilogy(ro.times, ro.rel_disagreement.mean(axis=0), label=name)
    if report.paper_bounds is not None:
        t = next(iter(report.rollouts.values())).times
        lo_rate, hi_rate = report.paper_bounds
        ax.fill_between(
            t,
            np.exp(-hi_rate * t),
            np.exp(-lo_rate * t),
            color="0.85",
            zorder=0,
            label=f"Thm 4.1 bounds for {report.reference}",
        )
    title = f"{report.scenario}: disagreement ({report.episodes} CRN episodes)"
    label_axes(ax, "t", "E ||delta(t)||^2 / ||delta(0)||^2", title, title_size=9)
    paths.append(save_figure(fig, out / "disagreement.png"))
    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    ax = fig.subplots()
    for name, ro in report.rollouts.items():
        g = ro.gains.reshape(ro.gains.shape[0], ro.gains.shape[1], -1).mean(axis=2)
        ax.step(ro.times[1:], g.mean(axis=0), where="pre", label=name)
    label_axes(ax, "t", "mean gain chosen", f"{report.scenario}: gains", title_size=9)
    paths.append(save_figure(fig, out / "gains.png"))
    return paths
