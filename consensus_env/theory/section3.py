"""Section III: the conditions for nonlinear ``f_ji`` with a growth bound ``sigma_bar``.

Theorem 3.1 (Assumptions 2.1-2.2): ``Psi^f_L(K) > 0`` gives m.s. and a.s. average
consensus; Theorem 3.2: a common gain ``K = k I_n`` with
``0 < k < N / ((N-1) sigma_bar^2)`` does, and ``k_star_sigma_bar`` is the midpoint
of that range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel, bind_noise
from consensus_env.theory.setting import (
    INDEPENDENT_CONNECTED,
    Condition,
    computed_spectrum,
    dense_spectrum,
    parse_setting,
    sym_eigvals,
)

__all__ = [
    "Theorem31",
    "k_star_sigma_bar",
    "psi_f",
    "small_gain_bound",
    "small_gain_condition",
    "theorem_3_1",
]


def psi_f(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> np.ndarray:
    """``Psi^f_L(K) = Lambda0 (x) (K + K^T)/2 - ((N-1)/N) ||K||^2 sigma_bar^2 (Lambda0 (x) I_n)``.

    Section III, before Theorem 3.1.  Uses only the growth bound ``sigma_bar``
    of Assumption 2.1, so it applies to nonlinear ``f_ji``.
    """
    st = parse_setting(network, noise, state_dim, "Psi^f_L(K)")
    lam, _ = dense_spectrum(network)
    kmat = st.gain_matrix(gain)
    big_n = st.num_agents
    knorm = float(np.linalg.norm(kmat, 2))
    lam0 = np.diag(lam)
    return np.kron(lam0, 0.5 * (kmat + kmat.T)) - (big_n - 1) / big_n * knorm**2 * (
        st.bound.sigma_bar**2
    ) * np.kron(lam0, np.eye(state_dim))


@dataclass(frozen=True)
class Theorem31:
    """Theorem 3.1: condition ``Psi^f_L(K) > 0`` and its bounds.

    Attributes
    ----------
    condition : Condition
        ``lambda_min(Psi^f_L(K)) > 0``.
    lambda_min : float
        ``lambda_min(Psi^f_L(K))``.
    ms_exponent : float
        Eq. (5): ``E||delta(t)||^2 <= ||delta(0)||^2 exp(ms_exponent t)``,
        ``ms_exponent = -2 lambda_min``.
    as_exponent : float
        Eq. (6): ``limsup log||delta(t)||/t <= -lambda_min`` a.s.
    steady_state_bound : float
        Eq. (4): ``||K||^2 sigma_bar^2 l_N ||delta(0)||^2 / (2 N^2 lambda_min)``
        (``inf`` if the condition fails).
    """

    condition: Condition
    lambda_min: float
    ms_exponent: float
    as_exponent: float
    steady_state_bound: float

    def ms_bound(self, times: Any, delta0_sq: float) -> np.ndarray:
        """Right-hand side of eq. (5) at ``times``."""
        return delta0_sq * np.exp(self.ms_exponent * np.asarray(times, dtype=float))


def theorem_3_1(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: Any,
    state_dim: int = 1,
    delta0_sq: float = 1.0,
) -> Theorem31:
    """Theorem 3.1 (Assumptions 2.1-2.2): ``Psi^f_L(K) > 0`` gives m.s. and a.s.

    average consensus with the rates (5)-(6) and the steady-state bound (4).

    Raises
    ------
    ValueError
        Symmetric coupling (the theorem assumes Assumption 2.2) or a
        disconnected graph.
    """
    st = parse_setting(network, noise, state_dim, "Theorem 3.1", INDEPENDENT_CONNECTED)
    bound = st.bound
    lam_min = float(sym_eigvals(psi_f(network, bound, gain, state_dim)).min())
    kmat = st.gain_matrix(gain)
    big_n = st.num_agents
    lam_n = computed_spectrum(network).lambdaN
    ok = lam_min > 0
    ss = (
        float(np.linalg.norm(kmat, 2)) ** 2
        * bound.sigma_bar**2
        * lam_n
        * delta0_sq
        / (2 * big_n**2 * lam_min)
        if ok
        else np.inf
    )
    cond = Condition("Theorem 3.1: Psi^f_L(K) > 0", ok, lam_min, {"lambda_min": lam_min})
    return Theorem31(cond, lam_min, -2 * lam_min, -lam_min, ss)


def small_gain_condition(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> Condition:
    """Theorem 3.2 (small consensus gain): ``0 < k < N / ((N-1) sigma_bar^2)``, ``K = k I_n``.

    ``margin = min(k, N/((N-1) sigma_bar^2) - k)``.

    Raises
    ------
    ValueError
        ``K`` not of the form ``k I_n``, symmetric coupling, disconnected graph.
    """
    st = parse_setting(network, noise, state_dim, "Theorem 3.2", INDEPENDENT_CONNECTED)
    bound = st.bound
    k = st.scalar_gain(gain)
    upper = small_gain_bound(network, bound, state_dim)
    margin = min(k, upper - k)
    return Condition(
        "Theorem 3.2: 0 < k < N/((N-1) sigma_bar^2)",
        margin > 0,
        float(margin),
        {"k": k, "upper": float(upper), "sigma_bar": bound.sigma_bar},
    )


def small_gain_bound(
    network: Network, noise: NoiseModel | BoundNoise, state_dim: int = 1
) -> float:
    """Upper end ``N / ((N-1) sigma_bar^2)`` of the gain range of Theorem 3.2 (``inf`` if 0)."""
    bound = bind_noise(network, noise, state_dim)
    big_n = network.num_agents
    if bound.sigma_bar == 0:
        return np.inf
    denom = (big_n - 1) * bound.sigma_bar**2
    # sigma_bar**2 underflows to 0 below about 1e-162: the bound is then past
    # the float range, inf as for sigma_bar = 0.
    return np.inf if denom == 0 else big_n / denom


def k_star_sigma_bar(
    network: Network, noise: NoiseModel | BoundNoise, state_dim: int = 1
) -> float:
    """The paper's ``k* = N / (2 (N-1) sigma^2)`` evaluated at ``sigma_bar``.

    For heterogeneous channels the remark after Corollary 4.1 gives no gain;
    this is its natural extension (the midpoint of Theorem 3.2's range
    ``0 < k < N / ((N-1) sigma_bar^2)``), and equals :func:`k_star` for
    homogeneous channels.  Any intensity model with a growth bound is accepted.
    """
    return 0.5 * small_gain_bound(network, noise, state_dim)
