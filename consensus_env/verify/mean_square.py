"""Check recipes of the mean-square family: Theorems 3.1, 3.2, 4.1, 4.2, Corollary 4.1.

Each recipe compares the paper's claim (:mod:`consensus_env.theory`) on one
:class:`~consensus_env.verify.cases.Case` with the exact second-moment engine
(:mod:`consensus_env.exact.dense`) -- or Monte Carlo for a nonlinear intensity --
and hands the numbers to ``add`` (:meth:`~consensus_env.verify.judge.CheckList.add`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from consensus_env import theory as th
from consensus_env.exact import dense as mom
from consensus_env.model.noise import BoundNoise
from consensus_env.sim.dynamics import simulate
from consensus_env.verify.cases import Case
from consensus_env.verify.judge import Adder

__all__ = [
    "check_kstar",
    "check_ms_thresholds",
    "check_nonlinear_ms_bound",
    "check_rates_and_errors",
]


def check_ms_thresholds(case: Case, add: Adder) -> None:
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


def check_rates_and_errors(case: Case, gain: float, label: str, add: Adder, seed: int) -> None:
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
    at = _At(where, add, x0, d0)
    if st.stable or t41.condition.holds:
        _check_rate_sandwich(at, eng, kmat, st.rate, t41)
    if t41.condition.holds and st.stable:
        cve = eng.consensus_value_error(kmat, x0)
        _check_steady_state(at, case, bound, gain, cve, t41)


@dataclass(frozen=True)
class _At:
    """Where a check is made: its label, the recorder, the initial state and ``||delta0||^2``."""

    where: str
    add: Adder
    x0: np.ndarray
    d0: float


def _check_rate_sandwich(
    at: _At, eng: mom.MomentEngine, kmat: np.ndarray, rate: float, t41: th.Theorem41
) -> None:
    """Thm 4.1 (7): the exact rate and ``E||delta(t)||^2`` between the two exponentials."""
    where, add, x0, d0 = at.where, at.add, at.x0, at.d0
    add(
        "Thm 4.1 (7): m.s. rate <= lambda_max(Psi_K)",
        "Thm 4.1 eq. (7) lower",
        where,
        "upper",
        t41.lambda_max,
        rate,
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
            rate,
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


def _check_steady_state(
    at: _At, case: Case, bound: BoundNoise, gain: float, cve: float, t41: th.Theorem41
) -> None:
    """Thm 4.1 (8) against the exact ``E||x* - avg x(0)||^2`` (``cve``), and its remarks."""
    where, add, x0, d0 = at.where, at.add, at.x0, at.d0
    net, n = case.network, case.state_dim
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


def check_kstar(case: Case, add: Adder) -> None:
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


def check_nonlinear_ms_bound(case: Case, add: Adder, quick: bool, seed: int) -> None:
    """Thm 3.1 (5) for a nonlinear intensity, by Monte Carlo at half Thm 3.2's bound."""
    net = case.network
    k_nl = 0.5 * th.small_gain_condition(net, case.noise, 1.0).numbers["upper"]
    t31 = th.theorem_3_1(net, case.noise, k_nl, 1, case.delta0_sq(seed))
    paths = 2000 if quick else 20000
    sim = simulate(
        net,
        case.noise,
        k_nl,
        x0=case.x0(seed),
        paths=paths,
        horizon=2.0,
        dt=0.005,
        record_every=100,
        seed=seed,
    )
    bound_t = t31.ms_bound(sim.times, case.delta0_sq(seed))
    worst = int(np.argmax(sim.msd[1:] / bound_t[1:])) + 1
    add(
        "Thm 3.1 (5): E||delta(t)||^2 <= ||delta0||^2 e^{-2 lambda_min(Psi^f) t} (nonlinear f)",
        "Thm 3.1 eq. (5)",
        f"{case.name}, k=0.5 N/((N-1)s^2)",
        "upper",
        bound_t[worst],
        sim.msd[worst],
        sim.msd_se[worst],
        f"Monte Carlo, {paths} paths, t={sim.times[worst]:g}",
    )
