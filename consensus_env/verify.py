"""Verification suite: every claim of sections III-IV against exact moments or Monte Carlo.

Each check compares a *prediction* (a quantity of :mod:`consensus_env.theory`)
with a *measurement* (the exact second-moment engine
:mod:`consensus_env.moments`, a closed form derived here, or Monte Carlo of
the one integrator with a standard error), and :func:`judge` turns the
numbers into a verdict -- ``holds``, ``holds but loose`` (with the ratio) or
``fails``.  No verdict is written by hand.

Entry point: :func:`run_verification` (``consensus-env verify``), which
writes ``report.md``, ``report.json`` and PNG plots.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from consensus_env import moments as mom
from consensus_env import theory as th
from consensus_env.dynamics import simulate
from consensus_env.lyapunov import sample_lyapunov_exponent
from consensus_env.network import Network, make_network
from consensus_env.noise import ChannelNoise, FunctionNoise, HomogeneousNoise, MatrixNoise

__all__ = [
    "RELATIONS",
    "Check",
    "VerificationReport",
    "benchmark_moment_engine",
    "judge",
    "run_verification",
]

#: Relations a check can assert between measured and predicted values.
RELATIONS = ("upper", "lower", "equal", "bool")
#: A holding bound is "loose" when its ratio exceeds this.
LOOSE_RATIO = 1.25
#: Monte Carlo deviations beyond this many standard errors count as failures.
Z_FAIL = 3.0


def _ratio(big: float, small: float) -> float:
    """Looseness of ``small <= big`` as a ratio >= 1 when it holds (sign-aware)."""
    if big == small:
        return 1.0
    if big > 0 and small > 0:
        return big / small
    if big < 0 and small < 0:
        return small / big
    return math.inf


def judge(
    relation: str,
    predicted: float,
    measured: float,
    se: float = 0.0,
    *,
    rtol: float = 1e-6,
    atol: float = 1e-12,
    z: float = Z_FAIL,
    loose: float = LOOSE_RATIO,
) -> tuple[str, float]:
    """The one verdict function.

    Parameters
    ----------
    relation : {"upper", "lower", "equal", "bool"}
        ``"upper"``: the claim is ``measured <= predicted`` (``predicted`` an
        upper bound); ``"lower"``: ``measured >= predicted``; ``"equal"``:
        ``measured == predicted``; ``"bool"``: the truth values agree.
    predicted, measured : float
        The claim's value and the measurement.
    se : float
        Standard error of ``measured`` (0 for exact computations).
    rtol, atol : float
        Numerical tolerance of exact comparisons.
    z : float
        A violation counts only beyond ``z`` standard errors.
    loose : float
        A holding bound with ratio above this is "holds but loose".

    Returns
    -------
    verdict : {"holds", "holds but loose", "fails"}
    ratio : float
        ``predicted / measured`` for an upper bound (sign-aware, >= 1 when
        holding exactly), ``measured / predicted`` for a lower bound and for
        equality; ``1`` or ``0`` for ``"bool"``.
    """
    if relation not in RELATIONS:
        raise ValueError(f"relation must be one of {RELATIONS}, found {relation!r}")
    if relation == "bool":
        ok = bool(predicted) == bool(measured)
        return ("holds" if ok else "fails"), float(ok)
    p, m = float(predicted), float(measured)
    if math.isnan(p) or math.isnan(m):
        return "fails", math.nan
    scale = max(abs(p), abs(m)) if math.isfinite(max(abs(p), abs(m))) else 0.0
    tol = z * float(se) + rtol * scale + atol
    if relation == "upper":
        ok = m <= p + tol
        ratio = _ratio(p, m)
    elif relation == "lower":
        ok = m >= p - tol
        ratio = _ratio(m, p)
    else:
        ok = abs(m - p) <= tol or (m == p)
        ratio = m / p if p != 0 else (1.0 if m == 0 else math.inf)
        return ("holds" if ok else "fails"), ratio
    if not ok:
        return "fails", ratio
    return ("holds but loose" if ratio > loose else "holds"), ratio


@dataclass
class Check:
    """One verified claim on one case (a row of the report)."""

    claim: str
    reference: str
    case: str
    relation: str
    predicted: float
    measured: float
    se: float
    method: str
    verdict: str = ""
    ratio: float = math.nan
    note: str = ""

    def __post_init__(self) -> None:
        self.verdict, self.ratio = judge(self.relation, self.predicted, self.measured, self.se)

    @property
    def verdict_text(self) -> str:
        """Verdict with the ratio for a loose bound."""
        if self.verdict == "holds but loose":
            return f"holds but loose (ratio {self.ratio:.3g})"
        return self.verdict


@dataclass
class VerificationReport:
    """Result of :func:`run_verification`.

    Attributes
    ----------
    checks : list of Check
        Every row.
    out_dir : Path
        Where ``report.md``, ``report.json`` and the plots were written.
    files : list of Path
        The files written.
    elapsed : float
        Wall time in seconds.
    quick : bool
        Quick (CI) or full mode.
    """

    checks: list[Check]
    out_dir: Path
    files: list[Path] = field(default_factory=list)
    elapsed: float = 0.0
    quick: bool = True
    seed: int = 0
    benchmarks: list[dict[str, Any]] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        """Number of checks per verdict."""
        out = {"holds": 0, "holds but loose": 0, "fails": 0}
        for c in self.checks:
            out[c.verdict] += 1
        return out

    @property
    def failed(self) -> list[Check]:
        """Checks whose verdict is ``fails``."""
        return [c for c in self.checks if c.verdict == "fails"]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary."""

        def clean(v: Any) -> Any:
            if isinstance(v, float) and not math.isfinite(v):
                return str(v)
            return v

        return {
            "mode": "quick" if self.quick else "full",
            "seed": self.seed,
            "elapsed_s": self.elapsed,
            "counts": self.counts(),
            "benchmarks": self.benchmarks,
            "checks": [
                {k: clean(v) for k, v in {**asdict(c), "verdict_text": c.verdict_text}.items()}
                for c in self.checks
            ],
        }


# ------------------------------------------------------------------ cases
@dataclass(frozen=True)
class Case:
    """A network, a noise model and a state dimension."""

    name: str
    network: Network
    noise: Any
    state_dim: int = 1

    def x0(self, seed: int) -> np.ndarray:
        """A fixed initial state (N, n) drawn from ``seed``."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
        return rng.standard_normal((self.network.num_agents, self.state_dim))

    def delta0_sq(self, seed: int) -> float:
        x = self.x0(seed)
        return float(((x - x.mean(axis=0)) ** 2).sum())


def _hetero_sigma(network: Network, lo: float, hi: float, seed: int, symmetric: bool) -> Any:
    """Per-channel intensities ``U(lo, hi)``; with ``symmetric``, ``sigma_ji = sigma_ij``."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 3]))
    if symmetric:
        return rng.uniform(lo, hi, network.num_links)[network.channel_link]
    return rng.uniform(lo, hi, network.num_channels)


def _networks(quick: bool, seed: int) -> dict[str, Network]:
    nets = {
        "path(2)": make_network("path", num_agents=2),
        "ring(6)": make_network("ring", num_agents=6),
        "star(5)": make_network("star", num_agents=5),
        "path(8)": make_network("path", num_agents=8),
        "grid(3x3)": make_network("grid", rows=3, cols=3),
        "ring(10)": make_network("ring", num_agents=10),
    }
    if not quick:
        nets["complete(6)"] = make_network("complete", num_agents=6)
        for s in range(seed, seed + 100):  # first connected draw
            try:
                er = make_network("erdos_renyi", num_agents=14, p=0.3, seed=s)
                break
            except ValueError:
                continue
        nets["erdos_renyi(14,0.3)"] = er
        nets["random_regular(16,3)"] = make_network(
            "random_regular", num_agents=16, degree=3, seed=seed
        )
        nets["ring(24)"] = make_network("ring", num_agents=24)
        nets["path(20)"] = make_network("path", num_agents=20)
    return nets


# ----------------------------------------------------------------- checks
Adder = Callable[..., None]


def _lyap(case: Case, gain: Any, quick: bool, seed: int, gain_matrix: Any = None) -> Any:
    """Lyapunov estimate with a step chosen from the noise scale (Richardson-corrected)."""
    bound = case.noise.bind(case.network, case.state_dim)
    kn = (
        abs(float(gain))
        if gain_matrix is None
        else float(np.linalg.norm(np.asarray(gain_matrix), 2))
    )
    scale = kn * max(bound.sigma_bar, 1e-3) * 2 * case.network.max_degree
    dt = float(min(1e-2, 0.02 / max(scale, 1e-9) ** 2))
    horizon = 15.0 if quick else 40.0
    interval = max(dt, 0.25)
    return sample_lyapunov_exponent(
        case.network,
        bound,
        gain if gain_matrix is None else None,
        gain_matrix=gain_matrix,
        state_dim=case.state_dim,
        paths=64 if quick else 200,
        horizon=horizon,
        dt=dt,
        interval=interval,
        seed=seed,
    )


def _check_ms_thresholds(case: Case, add: Adder) -> None:
    """Thm 3.2, Thm 4.2, Cor 4.1 and the two-agent m.s. iff: exact k_c vs the claims."""
    bound = case.noise.bind(case.network, case.state_dim)
    if bound.coupling != "independent" or bound.kind == "function":
        return
    net, n = case.network, case.state_dim
    kc = mom.ms_gain_threshold(net, bound, state_dim=n)
    big_n = net.num_agents
    small = th.small_gain_condition(net, bound, 0.5 * kc, n).numbers["upper"]
    add(
        "Thm 3.2: 0<k<N/((N-1)sigma_bar^2) suffices for m.s. consensus",
        "Thm 3.2",
        case.name,
        "lower",
        small,
        kc,
        0.0,
        "exact k_c (bisection of spectral abscissa)",
    )
    if bound.kind != "scalar":
        return
    _suff, nec = th.theorem_4_2(net, bound, 0.5 * kc, n)
    add(
        "Thm 4.2: k < N/(sigma_min^2 (N-1)) is necessary for m.s. consensus",
        "Thm 4.2",
        case.name,
        "upper",
        nec.numbers["upper"],
        kc,
        0.0,
        "exact k_c",
    )
    neg = mom.ms_decay_rate(net, bound, -0.05 * kc, state_dim=n).stable
    add(
        "Thm 4.2/Cor 4.1: k <= 0 is not m.s. stable",
        "Thm 4.2",
        case.name,
        "bool",
        False,
        neg,
        0.0,
        "exact spectral abscissa at k = -0.05 k_c",
    )
    if bound.is_homogeneous:
        cor = th.corollary_4_1(net, bound, 0.5 * kc, n).numbers["upper"]
        add(
            "Cor 4.1: m.s. consensus iff 0 < k < N/(sigma^2 (N-1))",
            "Cor 4.1",
            case.name,
            "equal",
            cor,
            kc,
            0.0,
            "exact k_c",
        )
    if big_n == 2:
        s = bound.sigma
        add(
            "two agents: m.s. iff 4k - k^2 (s12^2+s21^2) > 0",
            "Remark (two agents)",
            case.name,
            "equal",
            4.0 / float(s @ s),
            kc,
            0.0,
            "exact k_c",
        )


def _check_rates_and_errors(case: Case, gain: float, label: str, add: Adder, seed: int) -> None:
    """Thm 3.1, Thm 4.1 (rate sandwich, bound (8)), and the remarks after Cor 4.1."""
    bound = case.noise.bind(case.network, case.state_dim)
    net, n = case.network, case.state_dim
    if bound.coupling != "independent":
        return
    where = f"{case.name}, {label}"
    eng = mom.MomentEngine(net, bound, n)
    kmat = eng.gains(gain)
    st = eng.stability(kmat)
    x0 = case.x0(seed)
    d0 = case.delta0_sq(seed)
    t31 = th.theorem_3_1(net, bound, gain, n, d0)
    if t31.condition.holds and st.stable:
        add(
            "Thm 3.1 (5): m.s. rate of E||delta||^2 >= 2 lambda_min(Psi^f)",
            "Thm 3.1 eq. (5)",
            where,
            "lower",
            -t31.ms_exponent,
            st.rate,
            0.0,
            "exact spectral abscissa",
        )
        cve = eng.consensus_value_error(kmat, x0)
        add(
            "Thm 3.1 (4): E||x*-avg x(0)||^2 bound",
            "Thm 3.1 eq. (4)",
            where,
            "upper",
            t31.steady_state_bound,
            cve,
            0.0,
            "exact moments",
        )
    if bound.kind == "function":
        return
    t41 = th.theorem_4_1(net, bound, gain, n, d0)
    if st.stable or t41.condition.holds:
        add(
            "Thm 4.1 (7): m.s. rate <= lambda_max(Psi_K)",
            "Thm 4.1 eq. (7) lower",
            where,
            "upper",
            t41.lambda_max,
            st.rate,
            0.0,
            "exact spectral abscissa",
        )
        if t41.condition.holds:
            add(
                "Thm 4.1 (7): m.s. rate >= lambda_min(Psi_K)",
                "Thm 4.1 eq. (7) upper",
                where,
                "lower",
                t41.lambda_min,
                st.rate,
                0.0,
                "exact spectral abscissa",
            )
        times = np.linspace(0.05, 3.0, 30) / max(t41.lambda_max, 1e-3)
        exact = eng.msd(kmat, times, x0)
        add(
            "Thm 4.1 (7): E||delta(t)||^2 >= ||delta0||^2 e^{-lambda_max t} (worst t)",
            "Thm 4.1 eq. (7) lower",
            where,
            "lower",
            1.0,
            float(np.min(exact / t41.lower(times, d0))),
            0.0,
            "exact E||delta(t)||^2 / bound",
        )
        if t41.condition.holds:
            add(
                "Thm 4.1 (7): E||delta(t)||^2 <= ||delta0||^2 e^{-lambda_min t} (worst t)",
                "Thm 4.1 eq. (7) upper",
                where,
                "upper",
                1.0,
                float(np.max(exact / t41.upper(times, d0))),
                0.0,
                "exact E||delta(t)||^2 / bound",
            )
    if t41.condition.holds and st.stable:
        cve = eng.consensus_value_error(kmat, x0)
        add(
            "Thm 4.1 (8): E||x*-avg x(0)||^2 <= lambda_max(Phi)/(N(N-1)lambda_min(Psi))||d0||^2",
            "Thm 4.1 eq. (8)",
            where,
            "upper",
            t41.steady_state_bound,
            cve,
            0.0,
            "exact moments",
        )
        if bound.is_homogeneous:
            coef = th.steady_state_coefficient(net, bound, gain, n)
            add(
                "Remark after Cor 4.1: closed form of the (8) coefficient",
                "Remark (steady state)",
                where,
                "equal",
                coef * d0,
                t41.steady_state_bound,
                0.0,
                "algebra vs eigenvalues",
            )
            asy = th.asymptotic_steady_state_bound(net, bound, gain, n)
            add(
                "Remark (asymptotics): E||x*-avg||^2 <= s^2 k d(N-1)/(2N^2(1-(N-1)s^2 k/N)) d0^2",
                "Remark (degree/diameter)",
                where,
                "upper",
                asy["coefficient"] * d0,
                cve,
                0.0,
                "exact moments",
            )
        if net.num_agents == 2 and bound.kind == "scalar":
            s12 = bound.sigma[net.channel_index(1, 0)]
            s21 = bound.sigma[net.channel_index(0, 1)]
            diff = float(((x0[0] - x0[1]) ** 2).sum())
            ta = th.two_agent(s12, s21, gain, diff)
            add(
                "two agents: E||x*-avg||^2 = k s^2 ||x1-x2||^2 / (4(4-k s^2))",
                "Remark (two agents)",
                where,
                "equal",
                ta.steady_state_error,
                cve,
                0.0,
                "exact moments",
            )
            add(
                "two agents: bound (8) is tight",
                "Remark (two agents)",
                where,
                "equal",
                ta.steady_state_error,
                t41.steady_state_bound,
                0.0,
                "theory vs theory",
            )


def _check_kstar(case: Case, add: Adder) -> None:
    """Remark after Cor 4.1: k* maximises the m.s. convergence rate."""
    bound = case.noise.bind(case.network, case.state_dim)
    if bound.coupling != "independent" or not bound.is_homogeneous:
        return
    net, n = case.network, case.state_dim
    ks = th.k_star(net, bound, n)
    best = mom.optimal_constant_gain(net, bound, objective="rate", state_dim=n)
    rate_ks = mom.ms_decay_rate(net, bound, ks, state_dim=n).rate
    add(
        "Remark after Cor 4.1: k* = N/(2(N-1)sigma^2) maximises the exact m.s. rate",
        "Remark (k*)",
        case.name,
        "equal",
        ks,
        best.gain,
        0.0,
        "exact rate maximiser (grid + Brent)",
        note=f"rate(k*) = {rate_ks:.4g}, best rate = {best.value:.4g}",
    )
    add(
        "Remark after Cor 4.1: rate at k* is the optimal rate",
        "Remark (k*)",
        case.name,
        "equal",
        best.value,
        rate_ks,
        0.0,
        "exact spectral abscissa",
        rtol=1e-3,
    )
    spec = net.spectrum()
    diam = th.asymptotic_steady_state_bound(net, bound, ks, n)
    add(
        "Remark (asymptotics): l_2(L) >= 4/diam(G)",
        "Remark (degree/diameter)",
        case.name,
        "lower",
        diam["lambda2_claimed_lower"],
        spec.lambda2,
        0.0,
        "dense eigenvalues",
        note=f"Abreu's bound 4/(N diam) = {diam['lambda2_abreu_lower']:.4g}",
    )
    add(
        "Remark (asymptotics): l_N(L) <= 2 d(G)",
        "Remark (degree/diameter)",
        case.name,
        "upper",
        2 * net.max_degree,
        spec.lambdaN,
        0.0,
        "dense eigenvalues",
    )


def _check_as(
    case: Case, gains: list[tuple[float, str]], add: Adder, quick: bool, seed: int
) -> None:
    """Thm 3.1 (6), Thm 4.3 (mu, lambda_K), Thm 4.4 / Cor 4.2, two agents: sample exponents."""
    bound = case.noise.bind(case.network, case.state_dim)
    net, n = case.network, case.state_dim
    for gain, label in gains:
        where = f"{case.name}, {label}"
        est = _lyap(case, gain, quick, seed)
        ell, se = est.extrapolated
        method = f"sample Lyapunov exponent, {len(est.per_path)} paths, T={est.horizon:g}, "
        method += f"dt={est.dt:.2g} & dt/2 (Richardson)"
        exact_2 = None
        mats = bound.linear_matrices()
        diagonal = np.allclose(mats, np.einsum("eaa->ea", mats)[:, :, None] * np.eye(n))
        if net.num_agents == 2 and diagonal:
            # Components decouple into scalar GBMs; the exponent of ||delta|| is their max.
            m12, m21 = mats[net.channel_index(1, 0)], mats[net.channel_index(0, 1)]
            exact_2 = max(
                th.two_agent_exact(
                    abs(m12[a, a]), abs(m21[a, a]), gain, bound.coupling
                ).lyapunov_exponent
                if bound.coupling == "independent" or m12[a, a] * m21[a, a] >= 0
                else th.two_agent_exact(
                    abs(m12[a, a]), -abs(m21[a, a]), gain, "symmetric"
                ).lyapunov_exponent
                for a in range(n)
            )
            note = ""
            if bound.kind == "matrix":
                # Degenerate top exponent (components share the Brownian motions with
                # opposite signs): log||delta|| ~ ell t + k s |B_t|, a finite-T bias
                # k s sqrt(2 / (pi T)) that averaging over paths does not remove.
                s_eff = float(np.sqrt(np.sum(np.einsum("eaa->ea", mats)[:, 0] ** 2)))
                bias = abs(gain) * s_eff * np.sqrt(2 / (np.pi * est.horizon))
                note = f"expected finite-T estimator bias ~ +{bias:.3g} (degenerate exponent)"
            add(
                "derived: two-agent exponent -2k - k^2 s^2/2 (GBM)",
                "derived (this project)",
                where,
                "equal",
                exact_2,
                ell,
                se,
                method,
                note=note,
            )
        meas, mse, mmethod = (
            (exact_2, 0.0, "exact (two-agent GBM)") if exact_2 is not None else (ell, se, method)
        )
        if bound.coupling == "independent":
            t31 = th.theorem_3_1(net, bound, gain, n)
            if t31.condition.holds:
                add(
                    "Thm 3.1 (6): a.s. exponent <= -lambda_min(Psi^f)",
                    "Thm 3.1 eq. (6)",
                    where,
                    "upper",
                    t31.as_exponent,
                    meas,
                    mse,
                    mmethod,
                )
            m = th.mu(net, bound, gain, n, restarts=8 if quick else 30, seed=seed)
            add(
                "Remark after Thm 4.3: mu >= lambda_K",
                "Remark (lambda_K)",
                where,
                "lower",
                m.lambda_k,
                m.mu,
                0.0,
                "numerical infimum on the sphere (multi-start)",
            )
            if m.condition.holds:
                add(
                    "Thm 4.3: a.s. exponent <= -mu/2",
                    "Thm 4.3",
                    where,
                    "upper",
                    -m.mu / 2,
                    meas,
                    mse,
                    mmethod,
                )
            if m.lambda_k > 0:
                add(
                    "Remark after Thm 4.3: a.s. exponent <= -lambda_K/2",
                    "Remark (lambda_K)",
                    where,
                    "upper",
                    -m.lambda_k / 2,
                    meas,
                    mse,
                    mmethod,
                )
            if exact_2 is not None and bound.kind == "scalar":
                s2 = float(bound.sigma @ bound.sigma)
                add(
                    "two agents: a.s. iff 2k + k^2 s^2/2 > 0",
                    "Remark (two agents)",
                    where,
                    "bool",
                    2 * gain + 0.5 * gain**2 * s2 > 0,
                    ell < 0,
                    0.0,
                    method,
                )
        elif bound.kind == "scalar":
            t44 = th.theorem_4_4(net, bound, gain, n)
            ref = "Cor 4.2" if bound.is_homogeneous else "Thm 4.4"
            add(
                f"{ref}: a.s. exponent <= -lambda_min(A_L(K))",
                ref,
                where,
                "upper",
                t44.exponent_upper,
                meas,
                mse,
                mmethod,
            )
            add(
                f"{ref}: a.s. exponent >= -lambda_max(A_L(K))",
                ref,
                where,
                "lower",
                t44.exponent_lower,
                meas,
                mse,
                mmethod,
            )
            if bound.is_homogeneous:
                cond, _ = th.corollary_4_2(net, bound, gain, n)
                if cond.holds:
                    add(
                        "Cor 4.2: k + k^2 sigma^2/2 > 0 gives a.s. consensus (exponent < 0)",
                        "Cor 4.2",
                        where,
                        "bool",
                        True,
                        meas < 0,
                        0.0,
                        mmethod,
                    )


def _check_engine(case: Case, gain: float, add: Adder, quick: bool, seed: int) -> list[Any]:
    """Simulator vs the exact EM recursion (same h) and EM vs the continuous moments."""
    net, n = case.network, case.state_dim
    bound = case.noise.bind(net, n)
    x0 = case.x0(seed)
    h, horizon = 0.01, 2.0
    steps = round(horizon / h)
    paths = 2000 if quick else 20000
    sim = simulate(
        net,
        bound,
        gain,
        state_dim=n,
        x0=x0,
        paths=paths,
        horizon=horizon,
        dt=h,
        record_every=steps // 4,
        seed=seed,
    )
    em = mom.em_second_moment(net, bound, gain, state_dim=n, x0=x0, h=h, steps=steps)
    where = f"{case.name}, k={gain:.3g}"
    add(
        "simulator: E||delta(T)||^2 = EM recursion at the same h",
        "simulator oracle",
        where,
        "equal",
        em.msd[-1],
        sim.msd[-1],
        sim.msd_se[-1],
        f"Monte Carlo, {paths} paths",
    )
    drift = ((sim.average - sim.average[:, :1]) ** 2).sum(axis=-1)[:, -1]
    add(
        "simulator: E||avg(T)-avg(0)||^2 = EM recursion at the same h",
        "simulator oracle",
        where,
        "equal",
        em.drift_ms[-1],
        float(drift.mean()),
        float(drift.std(ddof=1) / np.sqrt(paths)),
        f"Monte Carlo, {paths} paths",
    )
    fine = mom.em_second_moment(net, bound, gain, state_dim=n, x0=x0, h=h / 50, steps=50 * steps)
    cont = mom.expected_disagreement(net, bound, [horizon], gain, state_dim=n, x0=x0)[0]
    add(
        "engine: EM recursion (h/50) -> continuous moments (relative gap < 1%)",
        "engine",
        where,
        "equal",
        cont,
        fine.msd[-1],
        0.0,
        "EM recursion h = 2e-4",
        rtol=1e-2,
    )
    return [sim, em]


def _sigma_matrix(n: int) -> np.ndarray:
    return np.array([[0.6, 0.35], [-0.25, 0.5]])[:n, :n]


def run_verification(out_dir: Path, quick: bool, seed: int = 0) -> VerificationReport:
    """Run every check, write ``report.md``, ``report.json`` and PNG plots to ``out_dir``.

    Parameters
    ----------
    out_dir : Path
        Output folder (created).
    quick : bool
        CI mode (a few small cases, short Monte Carlo; under two minutes on two
        cores) or the full grid.
    seed : int
        Seeds initial states, random graphs, heterogeneous intensities and
        Monte Carlo.

    Returns
    -------
    VerificationReport
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    checks: list[Check] = []

    def add(
        claim: str,
        ref: str,
        case: str,
        relation: str,
        predicted: Any,
        measured: Any,
        se: float,
        method: str,
        note: str = "",
        rtol: float = 1e-6,
    ) -> None:
        if relation == "bool":
            predicted, measured = bool(predicted), bool(measured)
        c = Check(
            claim,
            ref,
            case,
            relation,
            float(predicted),
            float(measured),
            float(se),
            method,
            note=note,
        )
        if rtol != 1e-6:
            c.verdict, c.ratio = judge(relation, c.predicted, c.measured, c.se, rtol=rtol)
        checks.append(c)

    nets = _networks(quick, seed)
    sigma = 0.8
    cases: list[Case] = []
    for name, net in nets.items():
        cases.append(
            Case(f"{name}, homogeneous sigma={sigma}, independent", net, HomogeneousNoise(sigma))
        )
    for name in ("path(2)", "ring(6)", "grid(3x3)") + (() if quick else ("erdos_renyi(14,0.3)",)):
        net = nets[name]
        cases.append(
            Case(
                f"{name}, heterogeneous sigma in [0.4,1.2], independent",
                net,
                ChannelNoise(_hetero_sigma(net, 0.4, 1.2, seed, False)),
            )
        )
    for name in ("path(2)", "ring(6)") + (() if quick else ("star(5)",)):
        cases.append(
            Case(
                f"{name}, matrix Sigma (n=2), independent",
                nets[name],
                MatrixNoise(_sigma_matrix(2)),
                2,
            )
        )
    # Thresholds and rates.
    for case in cases:
        _check_ms_thresholds(case, add)
        bound = case.noise.bind(case.network, case.state_dim)
        kc = mom.ms_gain_threshold(case.network, bound, state_dim=case.state_dim)
        fracs = (0.25, 0.5, 0.9) if quick else (0.1, 0.25, 0.5, 0.75, 0.9, 0.99)
        for f in fracs:
            _check_rates_and_errors(case, f * kc, f"k={f:g} k_c", add, seed)
        _check_kstar(case, add)
    # A nonlinear intensity (Thm 3.1 / 3.2 only), by Monte Carlo.
    net = nets["ring(6)"]

    def wavy(rel: np.ndarray) -> np.ndarray:
        return 0.8 * rel * np.cos(np.linalg.norm(rel, axis=-1, keepdims=True))

    nl = Case(
        "ring(6), nonlinear f = 0.8 x cos||x||, independent",
        net,
        FunctionNoise(wavy, sigma_bar=0.8),
    )
    k_nl = 0.5 * th.small_gain_condition(net, nl.noise, 1.0).numbers["upper"]
    t31 = th.theorem_3_1(net, nl.noise, k_nl, 1, nl.delta0_sq(seed))
    paths = 2000 if quick else 20000
    sim = simulate(
        net,
        nl.noise,
        k_nl,
        x0=nl.x0(seed),
        paths=paths,
        horizon=2.0,
        dt=0.005,
        record_every=100,
        seed=seed,
    )
    bound_t = t31.ms_bound(sim.times, nl.delta0_sq(seed))
    worst = int(np.argmax(sim.msd[1:] / bound_t[1:])) + 1
    add(
        "Thm 3.1 (5): E||delta(t)||^2 <= ||delta0||^2 e^{-2 lambda_min(Psi^f) t} (nonlinear f)",
        "Thm 3.1 eq. (5)",
        f"{nl.name}, k=0.5 N/((N-1)s^2)",
        "upper",
        bound_t[worst],
        sim.msd[worst],
        sim.msd_se[worst],
        f"Monte Carlo, {paths} paths, t={sim.times[worst]:g}",
    )
    # Almost-sure claims.
    sym_cases = [
        Case(
            "path(2), homogeneous sigma=0.8, symmetric",
            nets["path(2)"],
            HomogeneousNoise(sigma, "symmetric"),
        ),
        Case(
            "ring(6), homogeneous sigma=0.8, symmetric",
            nets["ring(6)"],
            HomogeneousNoise(sigma, "symmetric"),
        ),
        Case(
            "path(2), homogeneous sigma=2.5, symmetric",
            nets["path(2)"],
            HomogeneousNoise(2.5, "symmetric"),
        ),
        Case(
            "ring(6), homogeneous sigma=2.5, symmetric",
            nets["ring(6)"],
            HomogeneousNoise(2.5, "symmetric"),
        ),
        Case(
            "ring(6), heterogeneous symmetric sigma_ij in [0.4,1.2]",
            nets["ring(6)"],
            ChannelNoise(_hetero_sigma(nets["ring(6)"], 0.4, 1.2, seed, True), "symmetric"),
        ),
    ]
    if not quick:
        sym_cases.append(
            Case(
                "grid(3x3), homogeneous sigma=0.8, symmetric",
                nets["grid(3x3)"],
                HomogeneousNoise(sigma, "symmetric"),
            )
        )
    for case in sym_cases:
        s = case.noise.bind(case.network, 1).sigma_bar
        gains = [(0.5, "k=0.5")]
        if s > 2:
            gains.append((-2.4 / s**2, "k=-2.4/sigma^2 (k sigma^2/2 < -1)"))
        _check_as(case, gains, add, quick, seed)
    ind_cases = [cases[0], cases[1]]  # path(2), ring(6) homogeneous independent
    ind_cases += [c for c in cases if "heterogeneous" in c.name and "path(2)" in c.name]
    ind_cases += [c for c in cases if "matrix" in c.name]
    # Sigma + Sigma^T indefinite: hat-lambda_min > 0 although (x^T M x)^2 vanishes somewhere.
    ind_cases.append(
        Case(
            "path(2), matrix Sigma = diag(0.8, -0.8) (n=2), independent",
            nets["path(2)"],
            MatrixNoise(np.diag([0.8, -0.8])),
            2,
        )
    )
    for case in ind_cases:
        bound = case.noise.bind(case.network, case.state_dim)
        kc = mom.ms_gain_threshold(case.network, bound, state_dim=case.state_dim)
        gains = [(0.5 * kc, "k=0.5 k_c"), (1.3 * kc, "k=1.3 k_c (m.s. unstable)")]
        if case.network.num_agents == 2 and case.state_dim == 1:
            s2 = float(bound.sigma @ bound.sigma)
            gains.append((-4.4 / s2, "k=-4.4/s^2 (two-agent a.s. region)"))
        _check_as(case, gains, add, quick, seed)
    # Simulator and engine oracles.
    sims = {}
    for case in (cases[1], cases[-1]) if quick else (cases[1], cases[5], cases[-1], sym_cases[1]):
        bound = case.noise.bind(case.network, case.state_dim)
        kc = (
            mom.ms_gain_threshold(case.network, bound, state_dim=case.state_dim)
            if (bound.coupling == "independent")
            else 1.0
        )
        sims[case.name] = (case, 0.5 * kc, _check_engine(case, 0.5 * kc, add, quick, seed))
    files = _write_outputs(out_dir, checks, cases, sims, quick, seed)
    benches = [benchmark_moment_engine(nets["ring(10)"], HomogeneousNoise(sigma), 0.5, seed=seed)]
    if not quick:
        big = make_network("ring", num_agents=100)
        mid = make_network("ring", num_agents=40)
        benches.append(benchmark_moment_engine(mid, HomogeneousNoise(sigma), 0.5, seed=seed))
        benches.append(benchmark_moment_engine(big, HomogeneousNoise(sigma), 0.5, seed=seed))
    for b, name in zip(benches, ("ring(10)", "ring(40)", "ring(100)"), strict=False):
        b["network"] = name
    report = VerificationReport(
        checks, out_dir, files, time.perf_counter() - t0, quick, seed, benches
    )
    _write_reports(report)
    return report


# ---------------------------------------------------------------- outputs
def _write_outputs(
    out_dir: Path, checks: list[Check], cases: list[Case], sims: dict, quick: bool, seed: int
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: list[Path] = []
    # 1. E||delta(t)||^2 against the theorem bounds (+ Monte Carlo).
    for cname, (case, gain, (sim, _em)) in sims.items():
        bound = case.noise.bind(case.network, case.state_dim)
        x0, d0 = case.x0(seed), case.delta0_sq(seed)
        t = np.linspace(0, sim.times[-1] * 2, 80)
        exact = mom.expected_disagreement(
            case.network, bound, t, gain, state_dim=case.state_dim, x0=x0
        )
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.semilogy(t, exact, "k-", label="exact E||delta(t)||^2 (moment ODE)")
        ax.errorbar(
            sim.times,
            sim.msd,
            yerr=2 * sim.msd_se,
            fmt="o",
            ms=4,
            label="Monte Carlo (+-2 s.e.), EM dt=0.01",
        )
        if bound.coupling == "independent":
            t41 = th.theorem_4_1(case.network, bound, gain, case.state_dim, d0)
            ax.semilogy(t, t41.upper(t, d0), "r--", label="Thm 4.1 upper e^{-lmin(Psi_K) t}")
            ax.semilogy(t, t41.lower(t, d0), "b--", label="Thm 4.1 lower e^{-lmax(Psi_K) t}")
            t31 = th.theorem_3_1(case.network, bound, gain, case.state_dim, d0)
            if t31.condition.holds:
                ax.semilogy(t, t31.ms_bound(t, d0), "m:", label="Thm 3.1 e^{-2 lmin(Psi^f) t}")
        ax.set_xlabel("t")
        ax.set_ylabel("E||delta(t)||^2")
        ax.set_title(f"{cname}\nk = {gain:.3g}", fontsize=8)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"msd_{len(files)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    # 2. Exact m.s. rate against k, with the Psi_K bounds and k*.
    case = next(c for c in cases if c.name.startswith("ring(10), homogeneous"))
    bound = case.noise.bind(case.network, 1)
    kc = mom.ms_gain_threshold(case.network, bound)
    ks = np.linspace(0.02, 0.999, 40) * kc
    rates = [mom.ms_decay_rate(case.network, bound, k).rate for k in ks]
    lo = [th.theorem_4_1(case.network, bound, k).lambda_min for k in ks]
    hi = [th.theorem_4_1(case.network, bound, k).lambda_max for k in ks]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(ks, rates, "k-", label="exact m.s. rate (-spectral abscissa)")
    ax.plot(ks, lo, "r--", label="lambda_min(Psi_K) (Thm 4.1)")
    ax.plot(ks, hi, "b--", label="lambda_max(Psi_K) (Thm 4.1)")
    ax.axvline(th.k_star(case.network, bound), color="g", ls=":", label="k* (paper)")
    best = mom.optimal_constant_gain(case.network, bound, objective="rate")
    ax.axvline(best.gain, color="k", ls=":", label="exact optimum")
    ax.set_ylim(bottom=0, top=max(rates) * 1.6)
    ax.set_xlabel("k")
    ax.set_ylabel("decay rate of E||delta||^2")
    ax.set_title(case.name, fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "rate_vs_gain.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)
    # 3. Two-agent symmetric exponent vs gain: exact, Cor 4.2 band.
    net2 = make_network("path", num_agents=2)
    s = 2.5
    ks = np.linspace(-1.0, 1.0, 81)
    exact = [th.two_agent_exact(s, s, k, "symmetric").lyapunov_exponent for k in ks]
    paper = [-(k + k**2 * s**2 / 2) * 2 for k in ks]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(ks, exact, "k-", label="exact exponent (GBM), symmetric w")
    ax.plot(ks, paper, "r--", label="Cor 4.2: -(k + k^2 s^2/2) l_2 (= l_N)")
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_xlabel("k")
    ax.set_ylabel("lim log||delta||/t")
    ax.set_title(f"{net2.name}, sigma = {s}", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "two_agent_exponent.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)
    return files


def _fmt(v: float) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return f"{v:.5g}"


def _write_reports(report: VerificationReport) -> None:
    out = report.out_dir
    counts = report.counts()
    lines = [
        f"# Verification report ({'quick' if report.quick else 'full'} mode, seed {report.seed})",
        "",
        f"{len(report.checks)} checks: {counts['holds']} hold, {counts['holds but loose']} hold "
        f"but are loose (ratio > {LOOSE_RATIO}), {counts['fails']} fail. "
        f"Elapsed {report.elapsed:.1f} s.",
        "",
        "Verdicts are computed by `consensus_env.verify.judge` from the numbers: an upper bound "
        "holds when measured <= predicted (+ 3 s.e. for Monte Carlo), a lower bound when "
        "measured >= predicted, an equality within 3 s.e. (or 1e-6 relative for exact values); "
        "ratio = predicted/measured for upper bounds, measured/predicted otherwise "
        "(sign-aware for exponents).",
        "",
        "## Summary by claim",
        "",
        "| claim | holds | loose | fails | worst case |",
        "|---|---|---|---|---|",
    ]
    by_claim: dict[str, list[Check]] = {}
    for c in report.checks:
        by_claim.setdefault(c.claim, []).append(c)
    for claim, cs in by_claim.items():
        n_h = sum(c.verdict == "holds" for c in cs)
        n_l = sum(c.verdict == "holds but loose" for c in cs)
        n_f = sum(c.verdict == "fails" for c in cs)
        bad = [c for c in cs if c.verdict == "fails"] or [
            c for c in cs if c.verdict == "holds but loose"
        ]
        worst = f"{bad[0].case}: {bad[0].verdict_text}" if bad else ""
        lines.append(f"| {claim} | {n_h} | {n_l} | {n_f} | {worst} |")
    lines += ["", "## Every failed check", ""]
    fails = [c for c in report.checks if c.verdict == "fails"]
    lines += [
        f"- {c.claim} -- {c.case}: predicted {_fmt(c.predicted)}, measured {_fmt(c.measured)}"
        + (f" ± {_fmt(c.se)}" if c.se else "")
        for c in fails
    ] or ["none"]
    lines += ["", "## Loose bounds (ratio range per claim)", ""]
    for claim, cs in by_claim.items():
        loose = [c for c in cs if c.verdict == "holds but loose"]
        if loose:
            rs = [c.ratio for c in loose]
            cases = "; ".join(sorted({c.case.split(",")[0] for c in loose}))
            lines.append(
                f"- {claim}: {len(loose)} of {len(cs)} checks, ratio {min(rs):.3g} to "
                f"{max(rs):.3g} (graphs: {cases})"
            )
    lines += [
        "",
        "## All checks",
        "",
        "| claim | case | predicted | measured ± s.e. | verdict | method | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in report.checks:
        se = f" ± {_fmt(c.se)}" if c.se else ""
        lines.append(
            f"| {c.claim} | {c.case} | {_fmt(c.predicted)} | {_fmt(c.measured)}{se} | "
            f"{c.verdict_text} | {c.method} | {c.note} |"
        )
    lines += [
        "",
        "## Benchmark: exact engine vs Monte Carlo for E||delta(T)||^2 (T = 5, k = 0.5)",
        "",
        "| network | engine s | engine rel. gap to 2nd exact route | MC paths for 1% | MC s "
        "| MC rel. s.e. | EM bias at dt=0.01 |",
        "|---|---|---|---|---|---|---|",
    ]
    for b in report.benchmarks:
        lines.append(
            f"| {b['network']} | {b['engine_seconds']:.3g} | {b['engine_rel_gap']:.2g} | "
            f"{b['mc_paths']} | {b['mc_seconds']:.3g} | {b['mc_rel_se']:.2g} | "
            f"{b['em_bias_rel']:.2g} |"
        )
    lines += ["", "## Plots", ""]
    lines += [f"![{p.stem}]({p.name})" for p in report.files]
    md = out / "report.md"
    md.write_text("\n".join(lines) + "\n")
    js = out / "report.json"
    js.write_text(json.dumps(report.to_dict(), indent=1))
    report.files.extend([md, js])


# -------------------------------------------------------------- benchmark
def benchmark_moment_engine(
    network: Network,
    noise: Any,
    gain: float,
    *,
    horizon: float = 5.0,
    dt: float = 1e-2,
    target_rel: float = 1e-2,
    max_paths: int = 200_000,
    seed: int = 0,
) -> dict[str, float]:
    """Time the exact engine for ``E||delta(T)||^2`` against Monte Carlo to ``target_rel``.

    The engine's value is cross-checked against a second exact route (dense
    ``scipy.linalg.expm`` of the generator when dense, the matrix-free
    operator otherwise); ``engine_rel_gap`` is their relative difference
    (the accuracy claim, ~1e-8 or better).  Monte Carlo uses a pilot of
    2000 paths to size the run for a relative standard error
    ``target_rel`` (capped at ``max_paths``; the EM bias at ``dt`` is
    reported separately via the exact EM recursion).
    """
    import scipy.linalg as sla

    n = 1
    x0 = np.random.default_rng(seed).standard_normal((network.num_agents, n))
    eng = mom.MomentEngine(network, noise, n)
    km = eng.gains(gain)
    t = time.perf_counter()
    value = float(eng.msd(km, [horizon], x0)[0])
    t_engine = time.perf_counter() - t
    if eng.dense:
        d = eng.d
        p0 = eng.initial_z_moment(x0)[:d, :d].reshape(-1)
        ref = float(np.eye(d).reshape(-1) @ sla.expm(eng.generator(km, "dd") * horizon) @ p0)
        eng.dense = False  # the independent matrix-free route (structured noise action)
        ref2 = float(eng._msd_matrix_free(km, np.array([horizon]), x0)[0])
        eng.dense = True
        if abs(ref2 - value) > abs(ref - value):
            ref = ref2
    else:
        # Three-level Richardson extrapolation of the exact EM recursion (error O(h^3)).
        lv = [eng.em_moments(km, x0, horizon / m, m).msd[-1] for m in (1000, 2000, 4000)]
        r1 = [2 * lv[1] - lv[0], 2 * lv[2] - lv[1]]
        ref = float((4 * r1[1] - r1[0]) / 3)
    pilot = simulate(
        network,
        noise,
        gain,
        x0=x0,
        paths=2000,
        horizon=horizon,
        dt=dt,
        record_every=round(horizon / dt),
        seed=seed,
    )
    rel_sd = float(pilot.disagreement[:, -1].std(ddof=1) / pilot.disagreement[:, -1].mean())
    paths = int(min(max_paths, max(2000, math.ceil((rel_sd / target_rel) ** 2))))
    t = time.perf_counter()
    sim = simulate(
        network,
        noise,
        gain,
        x0=x0,
        paths=paths,
        horizon=horizon,
        dt=dt,
        record_every=round(horizon / dt),
        seed=seed + 1,
        chunk_paths=8192,
    )
    t_mc = time.perf_counter() - t
    em = mom.em_second_moment(network, noise, gain, x0=x0, h=dt, steps=round(horizon / dt))
    return {
        "N": network.num_agents,
        "engine_value": value,
        "engine_seconds": t_engine,
        "engine_rel_gap": abs(value - ref) / abs(ref),
        "mc_value": float(sim.msd[-1]),
        "mc_rel_se": float(sim.msd_se[-1] / sim.msd[-1]),
        "mc_paths": paths,
        "mc_seconds": t_mc,
        "em_bias_rel": float(abs(em.msd[-1] - value) / value),
    }
