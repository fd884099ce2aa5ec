"""Check recipes of the almost-sure family: Theorems 3.1 (6), 4.3, 4.4, Corollary 4.2.

The measurement is a sample Lyapunov exponent of the one integrator
(:func:`consensus_env.sim.lyapunov.sample_lyapunov_exponent`, Richardson-corrected
in the step), or the exact exponent of the two-agent geometric Brownian motion.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from consensus_env import theory as th
from consensus_env.sim.lyapunov import sample_lyapunov_exponent
from consensus_env.verify.cases import Case

__all__ = ["check_almost_sure"]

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


def check_almost_sure(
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
