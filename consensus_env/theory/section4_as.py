"""Section IV, almost sure: ``mu`` of Theorem 4.3, Theorem 4.4 and Corollary 4.2.

Theorem 4.3: a.s. average consensus when
``mu = inf_x {x^T Psi_K x / ||x||^2 + 2 sum (x^T M_ij x)^2 / ||x||^4} > 0``,
``M_ij = (phi^T B_ij phi) (x) (K Sigma_ji)``, with the certified lower bound
``lambda_K`` of the remark after it.  Theorem 4.4 (Assumption 4.1): the sample
Lyapunov exponent lies in ``[-lambda_max(A_L(K)), -lambda_min(A_L(K))]``;
Corollary 4.2 its homogeneous case.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize as opt

from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.theory.section4_ms import b_matrix, psi_k, reduced_channel_matrices
from consensus_env.theory.setting import (
    INDEPENDENT,
    INDEPENDENT_LINEAR,
    SYMMETRIC_HOMOGENEOUS,
    SYMMETRIC_SCALAR,
    Condition,
    check_connected,
    computed_spectrum,
    dense_spectrum,
    linear_intensities,
    parse_setting,
    sym_eigvals,
)

__all__ = [
    "MuResult",
    "Theorem44",
    "a_matrix",
    "b_matrix_lk",
    "corollary_4_2",
    "lambda_k",
    "mu",
    "theorem_4_4",
]


def _noise_blocks(network: Network, bound: BoundNoise, kmat: np.ndarray) -> np.ndarray:
    """``(phi^T B_ij phi) (x) (K Sigma_ji)`` per channel, shape (E, d, d)."""
    sig = linear_intensities(bound, "Theorem 4.3")
    rb = reduced_channel_matrices(network)
    ks = np.matmul(kmat, sig)
    return np.stack([np.kron(b, m) for b, m in zip(rb, ks, strict=True)])


@dataclass(frozen=True)
class MuResult:
    """Theorem 4.3 and the remark after it.

    Attributes
    ----------
    mu : float
        Numerical ``inf_x {x^T Psi_K x / ||x||^2 + 2 sum (x^T M_ij x)^2 / ||x||^4}``,
        ``M_ij = (phi^T B_ij phi) (x) (K Sigma_ji)`` (best of multi-start L-BFGS on the sphere).
    argmin : ndarray
        The minimiser found (unit vector).
    lambda_k : float
        ``lambda_min(Psi_K) + (1/2) sum hat-lambda_min^2(M_ij + M_ij^T)`` (remark).
    lambda_min_psi : float
        ``lambda_min(Psi_K)``.
    condition : Condition
        ``mu > 0`` (a.s. average consensus, with ``limsup log||delta||/t <= -mu/2``).
    """

    mu: float
    argmin: np.ndarray
    lambda_k: float
    lambda_min_psi: float
    condition: Condition


def mu(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: Any,
    state_dim: int = 1,
    *,
    restarts: int = 20,
    seed: int = 0,
) -> MuResult:
    """``mu`` of Theorem 4.3 (numerical infimum over the unit sphere) and ``lambda_K``.

    Raises
    ------
    TypeError
        Nonlinear ``f_ji``.
    ValueError
        Symmetric coupling (assumptions of Theorem 4.1), disconnected graph.
    """
    st = parse_setting(network, noise, state_dim, "Theorem 4.3", INDEPENDENT_LINEAR)
    bound = st.bound
    kmat = st.gain_matrix(gain)
    psi = psi_k(network, bound, gain, state_dim)
    psi = 0.5 * (psi + psi.T)
    ms = _noise_blocks(network, bound, kmat)
    msym = ms + ms.transpose(0, 2, 1)

    def f(y: np.ndarray) -> tuple[float, np.ndarray]:
        s = y @ y
        q = y @ psi @ y
        me = np.einsum("p,epq,q->e", y, ms, y)
        val = q / s + 2 * np.sum(me**2) / s**2
        grad = 2 * psi @ y / s - 2 * q * y / s**2
        grad += 4 * np.einsum("e,epq,q->p", me, msym, y) / s**2 - 8 * np.sum(me**2) * y / s**3
        return float(val), grad

    ev, vecs = np.linalg.eigh(psi)
    rng = np.random.default_rng(seed)
    starts = [vecs[:, i] for i in range(min(vecs.shape[1], 5))]
    starts += list(rng.standard_normal((restarts, psi.shape[0])))
    best_v, best_x = np.inf, starts[0]
    for y0 in starts:
        res = opt.minimize(f, y0, jac=True, method="L-BFGS-B")
        y = res.x / np.linalg.norm(res.x)
        v = f(y)[0]
        if v < best_v:
            best_v, best_x = v, y
    hat = np.array([np.abs(np.linalg.eigvals(m)).min() for m in msym])
    lam_k = float(ev.min() + 0.5 * np.sum(hat**2))
    cond = Condition("Theorem 4.3: mu > 0", bool(best_v > 0), float(best_v), {"mu": best_v})
    return MuResult(float(best_v), best_x, lam_k, float(ev.min()), cond)


def lambda_k(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> float:
    """``lambda_K`` of the remark after Theorem 4.3 (certified: claimed ``mu >= lambda_K``)."""
    st = parse_setting(network, noise, state_dim, "the remark after Theorem 4.3", INDEPENDENT)
    bound = st.bound
    kmat = st.gain_matrix(gain)
    ms = _noise_blocks(network, bound, kmat)
    msym = ms + ms.transpose(0, 2, 1)
    hat = np.array([np.abs(np.linalg.eigvals(m)).min() for m in msym])
    return float(sym_eigvals(psi_k(network, bound, gain, state_dim)).min() + 0.5 * np.sum(hat**2))


def _symmetric_setting(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int, theorem: str
) -> tuple[BoundNoise, np.ndarray, np.ndarray]:
    st = parse_setting(network, noise, state_dim, theorem, SYMMETRIC_SCALAR)
    bound, sig = st.bound, st.intensities
    if np.any(sig <= 0):
        raise ValueError(f"{theorem} assumes sigma_ji > 0")
    if not np.allclose(sig, sig[network.reverse_channels()]):
        raise ValueError(f"{theorem} assumes symmetric intensities sigma_ji = sigma_ij")
    kmat = st.gain_matrix(gain)
    if not np.allclose(kmat, kmat.T):
        raise ValueError(f"{theorem} assumes a symmetric gain matrix K")
    check_connected(network, theorem)
    return bound, sig, kmat


def a_matrix(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> np.ndarray:
    """``A_L(K) = Lambda0 (x) K + (1/2) (phi^T (sum_ij B_ij^2 sigma_ji^2) phi) (x) K^2``.

    Theorem 4.4.
    """
    _, sig, kmat = _symmetric_setting(network, noise, gain, state_dim, "Theorem 4.4")
    lam, phi = dense_spectrum(network)
    big_n = network.num_agents
    s = np.zeros((big_n, big_n))
    for e in range(network.num_channels):
        b = b_matrix(network, network.receivers[e], network.senders[e])
        s += b @ b * sig[e] ** 2
    return np.kron(np.diag(lam), kmat) + 0.5 * np.kron(phi.T @ s @ phi, kmat @ kmat)


def b_matrix_lk(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> np.ndarray:
    """``B_{L,K} = (phi^T (sum_ij B_ij sigma_ji) phi) (x) K`` (Theorem 4.4)."""
    _, sig, kmat = _symmetric_setting(network, noise, gain, state_dim, "Theorem 4.4")
    _, phi = dense_spectrum(network)
    big_n = network.num_agents
    s = np.zeros((big_n, big_n))
    for e in range(network.num_channels):
        s += b_matrix(network, network.receivers[e], network.senders[e]) * sig[e]
    return np.kron(phi.T @ s @ phi, kmat)


@dataclass(frozen=True)
class Theorem44:
    """Theorem 4.4 (Assumption 4.1, ``sigma_ji = sigma_ij``, symmetric ``K``).

    The iterated-logarithm bounds (11)-(12) imply for the sample Lyapunov
    exponent ``ell = lim log||delta(t)||/t``:
    ``-lambda_max(A_L(K)) <= ell <= -lambda_min(A_L(K))`` a.s.

    Attributes
    ----------
    exponent_upper, exponent_lower : float
        ``-lambda_min(A_L(K))`` and ``-lambda_max(A_L(K))``.
    lil_coefficient : float
        ``hat-lambda_max(B_{L,K})``.
    condition : Condition
        ``lambda_min(A_L(K)) > 0`` (a.s. consensus).
    """

    exponent_upper: float
    exponent_lower: float
    lil_coefficient: float
    condition: Condition


def theorem_4_4(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> Theorem44:
    """Theorem 4.4: a.s. rate bounds from ``A_L(K)`` and ``B_{L,K}``."""
    a = a_matrix(network, noise, gain, state_dim)
    b = b_matrix_lk(network, noise, gain, state_dim)
    ev = sym_eigvals(a)
    lil = float(np.abs(np.linalg.eigvals(b)).max())
    cond = Condition("Theorem 4.4: lambda_min(A_L(K)) > 0", bool(ev.min() > 0), float(ev.min()))
    return Theorem44(-float(ev.min()), -float(ev.max()), lil, cond)


def corollary_4_2(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> tuple[Condition, Theorem44]:
    """Corollary 4.2: a.s. consensus if ``k + k^2 sigma^2 / 2 > 0``; rates
    ``-(k + k^2 sigma^2/2) l_N <= ell <= -(k + k^2 sigma^2/2) l_2``, LIL
    coefficient ``|k| sigma l_N``.  Homogeneous ``sigma``, Assumption 4.1, ``K = k I_n``.
    """
    st = parse_setting(network, noise, state_dim, "Corollary 4.2", SYMMETRIC_HOMOGENEOUS)
    sigma = st.intensities
    k = st.scalar_gain(gain)
    c = k + k**2 * sigma**2 / 2
    spec = computed_spectrum(network)
    cond = Condition("Corollary 4.2: k + k^2 sigma^2/2 > 0", c > 0, float(c), {"k": k})
    rates = Theorem44(
        -c * spec.lambda2,
        -c * spec.lambdaN,
        abs(k) * sigma * spec.lambdaN,
        Condition("Corollary 4.2", c > 0, float(c)),
    )
    return cond, rates
