"""Check recipes of the almost-sure family: Theorems 3.1 (6), 4.3, 4.4, Corollary 4.2.

The measurement is a sample Lyapunov exponent of the one integrator
(:func:`consensus_env.sim.lyapunov.sample_lyapunov_exponent`, Richardson-corrected
in the step), or the exact exponent of the two-agent geometric Brownian motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus_env import theory as th
from consensus_env.model.noise import BoundNoise
from consensus_env.sim.lyapunov import sample_lyapunov_exponent
from consensus_env.verify.cases import Case
from consensus_env.verify.judge import Adder

__all__ = ["check_almost_sure"]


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


@dataclass(frozen=True)
class _Exponent:
    """The exponent a claim is judged on: ``value`` with standard error ``se`` by ``method``."""

    value: float
    se: float
    method: str


def check_almost_sure(
    case: Case, gains: list[tuple[float, str]], add: Adder, quick: bool, seed: int
) -> None:
    """Thm 3.1 (6), Thm 4.3 (mu, lambda_K), Thm 4.4 / Cor 4.2, two agents: sample exponents."""
    bound = case.noise.bind(case.network, case.state_dim)
    for gain, label in gains:
        where = f"{case.name}, {label}"
        est = _lyap(case, gain, quick, seed)
        ell, se = est.extrapolated
        method = f"sample Lyapunov exponent, {len(est.per_path)} paths, T={est.horizon:g}, "
        method += f"dt={est.dt:.2g} & dt/2 (Richardson)"
        sample = _Exponent(ell, se, method)
        exact_2 = _check_two_agent_exponent(case, bound, gain, est.horizon, sample, where, add)
        judged = sample if exact_2 is None else _Exponent(exact_2, 0.0, "exact (two-agent GBM)")
        if bound.coupling == "independent":
            _check_independent(case, bound, gain, judged, where, add, quick, seed)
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
            _check_symmetric(case, bound, gain, judged, where, add)


def _check_two_agent_exponent(
    case: Case,
    bound: BoundNoise,
    gain: float,
    horizon: float,
    sample: _Exponent,
    where: str,
    add: Adder,
) -> float | None:
    """Two agents with diagonal intensities: the exact GBM exponent against the sample one.

    Returns the exact exponent, or ``None`` where there is no closed form.
    """
    net, n = case.network, case.state_dim
    mats = bound.linear_matrices()
    diagonal = np.allclose(mats, np.einsum("eaa->ea", mats)[:, :, None] * np.eye(n))
    if not (net.num_agents == 2 and diagonal):
        return None
    # Components decouple into scalar GBMs; the exponent of ||delta|| is their max.
    m12, m21 = mats[net.channel_index(1, 0)], mats[net.channel_index(0, 1)]
    exact_2 = max(
        th.two_agent_exact(abs(m12[a, a]), abs(m21[a, a]), gain, bound.coupling).lyapunov_exponent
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
        bias = abs(gain) * s_eff * np.sqrt(2 / (np.pi * horizon))
        note = f"expected finite-T estimator bias ~ +{bias:.3g} (degenerate exponent)"
    add(
        "derived: two-agent exponent -2k - k^2 s^2/2 (GBM)",
        "derived (this project)",
        where,
        "equal",
        exact_2,
        sample.value,
        sample.se,
        sample.method,
        note=note,
    )
    return exact_2


def _check_independent(
    case: Case,
    bound: BoundNoise,
    gain: float,
    m: _Exponent,
    where: str,
    add: Adder,
    quick: bool,
    seed: int,
) -> None:
    """Independent channels: Thm 3.1 (6), Thm 4.3 and the remark on ``lambda_K``."""
    net, n = case.network, case.state_dim
    t31 = th.theorem_3_1(net, bound, gain, n)
    if t31.condition.holds:
        add(
            "Thm 3.1 (6): a.s. exponent <= -lambda_min(Psi^f)",
            "Thm 3.1 eq. (6)",
            where,
            "upper",
            t31.as_exponent,
            m.value,
            m.se,
            m.method,
        )
    mu = th.mu(net, bound, gain, n, restarts=8 if quick else 30, seed=seed)
    add(
        "Remark after Thm 4.3: mu >= lambda_K",
        "Remark (lambda_K)",
        where,
        "lower",
        mu.lambda_k,
        mu.mu,
        0.0,
        "numerical infimum on the sphere (multi-start)",
    )
    bounds = (
        (mu.condition.holds, "Thm 4.3: a.s. exponent <= -mu/2", "Thm 4.3", -mu.mu / 2),
        (
            mu.lambda_k > 0,
            "Remark after Thm 4.3: a.s. exponent <= -lambda_K/2",
            "Remark (lambda_K)",
            -mu.lambda_k / 2,
        ),
    )
    for holds, claim, ref, predicted in bounds:
        if holds:
            add(claim, ref, where, "upper", predicted, m.value, m.se, m.method)


def _check_symmetric(
    case: Case, bound: BoundNoise, gain: float, m: _Exponent, where: str, add: Adder
) -> None:
    """Symmetric scalar noise: Thm 4.4 / Cor 4.2 sandwich and Cor 4.2's a.s. condition."""
    net, n = case.network, case.state_dim
    t44 = th.theorem_4_4(net, bound, gain, n)
    ref = "Cor 4.2" if bound.is_homogeneous else "Thm 4.4"
    for relation, predicted, side in (
        ("upper", t44.exponent_upper, "<= -lambda_min"),
        ("lower", t44.exponent_lower, ">= -lambda_max"),
    ):
        add(
            f"{ref}: a.s. exponent {side}(A_L(K))",
            ref,
            where,
            relation,
            predicted,
            m.value,
            m.se,
            m.method,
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
                m.value < 0,
                0.0,
                m.method,
            )
