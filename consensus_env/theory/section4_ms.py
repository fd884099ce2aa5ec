"""Section IV, mean square: linear ``f_ji(x) = Sigma_ji x`` (Theorems 4.1-4.2, Corollary 4.1).

``Phi_K`` and ``Psi_K = Lambda0 (x) (K + K^T) - Phi_K`` of Theorem 4.1 give the
m.s. rate sandwich (7) and the steady-state bound (8); Theorem 4.2 and
Corollary 4.1 the gain ranges ``0 < k < N / (sigma^2 (N-1))``, and the remarks
after Corollary 4.1 the gain ``k* = N / (2 (N-1) sigma^2)`` and the steady-state
coefficients.  ``B_ij`` (``b_ii = -a_ij``, ``b_ij = a_ij``) and its reduced form
``phi^T B_ij phi`` (Lemma A.3) are the channel matrices of both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np

from consensus_env.model.gains import common_gain_matrix, common_scalar_gain
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.theory.setting import (
    INDEPENDENT_HOMOGENEOUS,
    INDEPENDENT_HOMOGENEOUS_CONNECTED,
    INDEPENDENT_LINEAR,
    INDEPENDENT_SCALAR,
    LINEAR,
    Condition,
    computed_spectrum,
    dense_spectrum,
    parse_setting,
    sym_eigvals,
)

__all__ = [
    "Theorem41",
    "asymptotic_steady_state_bound",
    "b_matrix",
    "corollary_4_1",
    "k_star",
    "phi_k",
    "psi_k",
    "reduced_channel_matrices",
    "steady_state_coefficient",
    "theorem_4_1",
    "theorem_4_2",
]


def b_matrix(network: Network, i: int, j: int) -> np.ndarray:
    """``B_ij`` of Theorem 4.1: ``b_ii = -a_ij``, ``b_ij = a_ij``, zero elsewhere."""
    big_n = network.num_agents
    a = network.adjacency(sparse=False)
    b = np.zeros((big_n, big_n))
    b[i, i] = -a[i, j]
    b[i, j] = a[i, j]
    return b


def reduced_channel_matrices(network: Network) -> np.ndarray:
    """``phi^T B_ij phi`` for every channel ``e = (i <- j)``, shape (E, N-1, N-1).

    Lemma A.3: ``d delta_bar = -(Lambda0 (x) K) delta_bar dt
    + sum_ij (phi^T B_ij phi (x) K Sigma_ji) delta_bar dw_ji``.
    """
    _, phi = dense_spectrum(network)
    r, s, w = network.receivers, network.senders, network.weights
    # B_e phi = a_e e_i (phi_j - phi_i)^T  =>  phi^T B_e phi = a_e phi_i^T (phi_j - phi_i).
    return w[:, None, None] * phi[r][:, :, None] * (phi[s] - phi[r])[:, None, :]


def phi_k(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> np.ndarray:
    """``Phi_K = sum_ij (phi^T B_ij^T phi phi^T B_ij phi) (x) (Sigma_ji^T K^T K Sigma_ji)``.

    Theorem 4.1.

    Raises
    ------
    TypeError
        Nonlinear ``f_ji``.
    """
    st = parse_setting(network, noise, state_dim, "Theorem 4.1", LINEAR)
    sig = st.intensities
    kmat = st.gain_matrix(gain)
    rb = reduced_channel_matrices(network)
    left = np.matmul(rb.transpose(0, 2, 1), rb)
    right = np.matmul(np.matmul(sig.transpose(0, 2, 1), kmat.T @ kmat), sig)
    return sum(np.kron(lft, rgt) for lft, rgt in zip(left, right, strict=True))


def psi_k(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> np.ndarray:
    """``Psi_K = Lambda0 (x) (K + K^T) - Phi_K`` (Theorem 4.1)."""
    lam, _ = dense_spectrum(network)
    kmat = common_gain_matrix(gain, state_dim)
    return np.kron(np.diag(lam), kmat + kmat.T) - phi_k(network, noise, gain, state_dim)


@dataclass(frozen=True)
class Theorem41:
    """Theorem 4.1: the m.s. rate sandwich (7) and steady-state bound (8).

    Attributes
    ----------
    condition : Condition
        ``Psi_K > 0`` (sufficient for m.s. and a.s. average consensus).
    lambda_min, lambda_max : float
        Extreme eigenvalues of ``Psi_K``.
    phi_max : float
        ``lambda_max(Phi_K)``.
    steady_state_bound : float
        Eq. (8): ``lambda_max(Phi_K) ||delta(0)||^2 / (N (N-1) lambda_min(Psi_K))``.
    """

    condition: Condition
    lambda_min: float
    lambda_max: float
    phi_max: float
    steady_state_bound: float

    def lower(self, times: Any, delta0_sq: float) -> np.ndarray:
        """Eq. (7), lower: ``||delta(0)||^2 exp(-lambda_max(Psi_K) t)``."""
        return delta0_sq * np.exp(-self.lambda_max * np.asarray(times, dtype=float))

    def upper(self, times: Any, delta0_sq: float) -> np.ndarray:
        """Eq. (7), upper: ``||delta(0)||^2 exp(-lambda_min(Psi_K) t)``."""
        return delta0_sq * np.exp(-self.lambda_min * np.asarray(times, dtype=float))


def theorem_4_1(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: Any,
    state_dim: int = 1,
    delta0_sq: float = 1.0,
) -> Theorem41:
    """Theorem 4.1 (Assumptions 2.1-2.2, ``f_ji(x) = Sigma_ji x``).

    Raises
    ------
    TypeError
        Nonlinear ``f_ji``.
    ValueError
        Symmetric coupling, disconnected graph.
    """
    st = parse_setting(network, noise, state_dim, "Theorem 4.1", INDEPENDENT_LINEAR)
    bound = st.bound
    ev = sym_eigvals(psi_k(network, bound, gain, state_dim))
    phimax = float(sym_eigvals(phi_k(network, bound, gain, state_dim)).max())
    lo, hi = float(ev.min()), float(ev.max())
    big_n = st.num_agents
    ss = phimax * delta0_sq / (big_n * (big_n - 1) * lo) if lo > 0 else np.inf
    cond = Condition("Theorem 4.1: Psi_K > 0", lo > 0, lo, {"lambda_min": lo, "lambda_max": hi})
    return Theorem41(cond, lo, hi, phimax, float(ss))


def theorem_4_2(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> tuple[Condition, Condition]:
    """Theorem 4.2 (``f_ji(x) = sigma_ji x``, ``K = k I_n``, Assumption 2.2).

    Returns
    -------
    sufficient : Condition
        ``0 < k < N / (sigma_bar^2 (N-1))`` (m.s. average consensus if it holds).
    necessary : Condition
        ``0 < k < N / (sigma_min^2 (N-1))`` (claimed necessary for m.s. consensus).
    """
    st = parse_setting(network, noise, state_dim, "Theorem 4.2", INDEPENDENT_SCALAR)
    sig = st.intensities
    k = st.scalar_gain(gain)
    big_n = st.num_agents
    out = []
    for label, s in (("sufficient", float(sig.max())), ("necessary", float(sig.min()))):
        upper = np.inf if s == 0 else big_n / (s**2 * (big_n - 1))
        m = min(k, upper - k)
        out.append(
            Condition(
                f"Theorem 4.2 ({label}): 0 < k < N/(sigma^2 (N-1))",
                m > 0,
                float(m),
                {"k": k, "upper": float(upper), "sigma": s},
            )
        )
    return out[0], out[1]


def corollary_4_1(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> Condition:
    """Corollary 4.1: m.s. average consensus iff connected and ``0 < k < N / (sigma^2 (N-1))``.

    Homogeneous ``f_ji(x) = sigma x``, ``K = k I_n``, Assumption 2.2.
    """
    st = parse_setting(
        network, noise, state_dim, "Corollary 4.1", INDEPENDENT_HOMOGENEOUS_CONNECTED
    )
    sigma = st.intensities
    k = st.scalar_gain(gain)
    big_n = st.num_agents
    upper = big_n / (sigma**2 * (big_n - 1))
    m = min(k, upper - k)
    return Condition(
        "Corollary 4.1: 0 < k < N/(sigma^2 (N-1))", m > 0, float(m), {"k": k, "upper": upper}
    )


def k_star(network: Network, noise: NoiseModel | BoundNoise, state_dim: int = 1) -> float:
    """``k* = N / (2 (N-1) sigma^2)`` (remark after Corollary 4.1).

    The gain maximising ``lambda_min(Psi_K)`` (the m.s. rate *bound*) over
    ``K = k I_n`` for homogeneous independent channels.
    """
    st = parse_setting(
        network, noise, state_dim, "the k* remark (Corollary 4.1)", INDEPENDENT_HOMOGENEOUS
    )
    sigma = st.intensities
    big_n = st.num_agents
    denom = 2 * (big_n - 1) * sigma**2
    k = big_n / denom if denom > 0 else np.inf
    if not np.isfinite(k):
        raise ValueError(
            f"the k* remark (Corollary 4.1): sigma = {sigma!r} is so small that "
            "k* = N / (2 (N-1) sigma^2) is past the float range"
        )
    return k


def steady_state_coefficient(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> float:
    """``sigma^2 k l_N / (N (N - (N-1) sigma^2 k) l_2)`` (second remark after Corollary 4.1).

    The paper's closed form of ``lambda_max(Phi_K) / (N (N-1) lambda_min(Psi_K))``
    in the setting of Corollary 4.1, so that eq. (8) reads
    ``E||x* - avg x(0)||^2 <= coefficient ||delta(0)||^2``.
    """
    st = parse_setting(
        network,
        noise,
        state_dim,
        "the steady-state remark (Corollary 4.1)",
        INDEPENDENT_HOMOGENEOUS,
    )
    sigma = st.intensities
    k = common_scalar_gain(gain, state_dim, "the steady-state remark")
    big_n = st.num_agents
    spec = computed_spectrum(network)
    denom = big_n * (big_n - (big_n - 1) * sigma**2 * k) * spec.lambda2
    return float(sigma**2 * k * spec.lambdaN / denom) if denom > 0 and k > 0 else np.inf


def asymptotic_steady_state_bound(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> dict[str, float]:
    """Third remark after Corollary 4.1 (degree/diameter bound).

    The paper uses ``l_N <= 2 d(G)`` and ``l_2 >= 4 / diam(G)`` to state
    ``E||x* - avg x(0)||^2 <= sigma^2 k d (N-1) / (2 N^2 (1 - (N-1) sigma^2 k / N))``
    (times ``||delta(0)||^2``, which the paper's display omits; ``d`` is the
    maximum degree).  The cited inequality of Abreu (2007) is
    ``l_2 >= 4 / (N diam)``; both are returned so that each can be checked.

    Returns
    -------
    dict
        ``coefficient`` (the paper's bound, per unit ``||delta(0)||^2``),
        ``lambda2``, ``lambdaN``, ``max_degree``, ``diameter``,
        ``lambda2_claimed_lower = 4/diam``, ``lambda2_abreu_lower = 4/(N diam)``.
    """
    st = parse_setting(
        network,
        noise,
        state_dim,
        "the asymptotic remark (Corollary 4.1)",
        INDEPENDENT_HOMOGENEOUS_CONNECTED,
    )
    sigma = st.intensities
    k = common_scalar_gain(gain, state_dim, "the asymptotic remark")
    big_n = st.num_agents
    d = network.max_degree
    diam = float(nx.diameter(network.to_networkx()))
    denom = 2 * big_n**2 * (1 - (big_n - 1) * sigma**2 * k / big_n)
    spec = computed_spectrum(network)
    return {
        "coefficient": float(sigma**2 * k * d * (big_n - 1) / denom) if denom > 0 else np.inf,
        "lambda2": spec.lambda2,
        "lambdaN": spec.lambdaN,
        "max_degree": d,
        "diameter": diam,
        "lambda2_claimed_lower": 4.0 / diam,
        "lambda2_abreu_lower": 4.0 / (big_n * diam),
    }
