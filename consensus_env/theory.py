"""The quantities and conditions of sections III-IV of Li, Wu and Zhang.

Every function names the theorem or equation it implements.  Conditions
return a :class:`Condition` (``holds``, ``margin``, the numbers), never a bare
bool.  Inputs outside a theorem's assumptions raise :class:`ValueError` (or
:class:`TypeError` for a nonlinear ``f`` where a linear ``Sigma`` is needed),
naming the assumption.  These are the paper's *claims*; the verification suite
(:mod:`consensus_env.verify`) checks them against exact moments and Monte
Carlo.

Notation (section III): ``Lambda0 = diag(l_2..l_N)``, ``phi = [phi_2..phi_N]``,
``B_ij`` the ``N x N`` matrix with ``b_ii = -a_ij``, ``b_ij = a_ij`` (so
``B_ij x = a_ij e_i (x_j - x_i)``), one per directed channel ``e = (i <- j)``
with intensity ``Sigma_ji``; ``hat-lambda_min/max`` are the smallest/largest
eigenvalue moduli.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np
import scipy.optimize as opt

from consensus_env.model.gains import common_gain_matrix, common_scalar_gain
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel, bind_noise

__all__ = [
    "Condition",
    "MuResult",
    "Theorem31",
    "Theorem41",
    "Theorem44",
    "TwoAgent",
    "a_matrix",
    "asymptotic_steady_state_bound",
    "b_matrix",
    "b_matrix_lk",
    "corollary_4_1",
    "corollary_4_2",
    "k_star",
    "k_star_sigma_bar",
    "lambda_k",
    "mu",
    "phi_k",
    "psi_f",
    "psi_k",
    "reduced_channel_matrices",
    "small_gain_bound",
    "small_gain_condition",
    "steady_state_coefficient",
    "theorem_3_1",
    "theorem_4_1",
    "theorem_4_2",
    "theorem_4_4",
    "two_agent",
    "two_agent_exact",
]


@dataclass(frozen=True)
class Condition:
    """Outcome of a gain condition.

    Attributes
    ----------
    name : str
        The theorem and condition.
    holds : bool
        Whether the condition is satisfied.
    margin : float
        Signed distance to the boundary (``> 0`` iff it holds), in the
        condition's natural units (an eigenvalue or a gain).
    numbers : dict
        The quantities the verdict was computed from.
    """

    name: str
    holds: bool
    margin: float
    numbers: dict[str, float] = field(default_factory=dict)


# ----------------------------------------------------------------- checks
@dataclass(frozen=True)
class Assumptions:
    """A theorem's standing assumptions (checked in this order by :func:`_setting`).

    Attributes
    ----------
    coupling : {"independent", "symmetric"} or None
        Assumption 2.2 (independent ``w_ji``) or Assumption 4.1 (``w_ji = w_ij``).
    intensity : {"linear", "scalar", "homogeneous"} or None
        ``f_ji(x) = Sigma_ji x``; ``f_ji(x) = sigma_ji x``; ``f_ji(x) = sigma x``.
    connected : bool
        The graph is connected (``l_2(L) > 0``).
    """

    coupling: str | None = None
    intensity: str | None = None
    connected: bool = False


_ANY = Assumptions()
_LINEAR = Assumptions(intensity="linear")
_INDEPENDENT = Assumptions(coupling="independent")
_INDEPENDENT_CONNECTED = Assumptions(coupling="independent", connected=True)
_INDEPENDENT_LINEAR = Assumptions("independent", "linear", connected=True)
_INDEPENDENT_SCALAR = Assumptions("independent", "scalar", connected=True)
_INDEPENDENT_HOMOGENEOUS = Assumptions("independent", "homogeneous")
_INDEPENDENT_HOMOGENEOUS_CONNECTED = Assumptions("independent", "homogeneous", connected=True)
_SYMMETRIC_SCALAR = Assumptions("symmetric", "scalar")
_SYMMETRIC_HOMOGENEOUS = Assumptions("symmetric", "homogeneous", connected=True)


@dataclass(frozen=True)
class Setting:
    """One theorem's parsed setting: the network, the bound noise and its intensities.

    Attributes
    ----------
    network : Network
    bound : BoundNoise
    state_dim : int
    theorem : str
        Named in every error message.
    intensities : ndarray, float or None
        ``Sigma_ji`` (E, n, n) for ``"linear"``, ``sigma_ji`` (E,) for
        ``"scalar"``, ``sigma`` for ``"homogeneous"``, else ``None``.
    """

    network: Network
    bound: BoundNoise
    state_dim: int
    theorem: str
    intensities: Any = None

    @property
    def num_agents(self) -> int:
        """``N``."""
        return self.network.num_agents

    def gain_matrix(self, gain: Any) -> np.ndarray:
        """The common gain ``K`` (n, n) (:func:`~consensus_env.model.gains.common_gain_matrix`)."""
        return common_gain_matrix(gain, self.state_dim)

    def scalar_gain(self, gain: Any) -> float:
        """``k`` of a gain ``K = k I_n``, else a ``ValueError`` naming the theorem."""
        return common_scalar_gain(gain, self.state_dim, self.theorem)


def _setting(
    network: Network,
    noise: NoiseModel | BoundNoise,
    state_dim: int,
    theorem: str,
    assumptions: Assumptions = _ANY,
) -> Setting:
    """Bind ``noise`` and check a theorem's standing ``assumptions``, in one order.

    Raises
    ------
    ValueError
        An assumption fails (coupling first, then the intensity, then the graph).
    TypeError
        A nonlinear ``f`` where ``"linear"`` is assumed, or bad argument types.
    """
    coupling, intensity, connected = (
        assumptions.coupling,
        assumptions.intensity,
        assumptions.connected,
    )
    bound = bind_noise(network, noise, state_dim)
    if coupling is not None:
        _coupling(bound, coupling, theorem)
    values: Any = None
    if intensity == "linear":
        values = _linear(bound, theorem)
    elif intensity == "scalar":
        values = _scalar_sigma(bound, theorem)
    elif intensity == "homogeneous":
        values = _homogeneous_sigma(bound, theorem)
    elif intensity is not None:
        raise ValueError(f"unknown intensity assumption {intensity!r}")
    if connected:
        _connected(network, theorem)
    return Setting(network, bound, state_dim, theorem, values)


def _spectrum(network: Network) -> Any:
    """``network.spectrum()``, refusing one whose sparse eigensolver gave up
    (``computed=False``: ``l_2``/``l_N`` are ``nan``), so no result is silently ``nan``."""
    spec = network.spectrum()
    if not spec.computed:
        raise ValueError(
            f"the Laplacian spectrum of {network.name} (N = {network.num_agents}) was not "
            "computed (the sparse eigensolver did not converge within its cap); this result "
            "needs l_2 and l_N"
        )
    return spec


def _connected(network: Network, theorem: str) -> None:
    if not network.is_connected or _spectrum(network).lambda2 <= 1e-12:
        raise ValueError(f"{theorem} assumes a connected graph (l_2(L) > 0); the graph is not")


def _coupling(bound: BoundNoise, required: str, theorem: str) -> None:
    if bound.coupling != required:
        assumption = (
            "Assumption 2.2 (independent w_ji)"
            if required == "independent"
            else ("Assumption 4.1 (symmetric w_ji = w_ij)")
        )
        raise ValueError(
            f"{theorem} assumes {assumption}; the noise has coupling={bound.coupling!r}"
        )


def _linear(bound: BoundNoise, theorem: str) -> np.ndarray:
    if not bound.is_linear:
        raise TypeError(
            f"{theorem} needs linear noise f_ji(x) = Sigma_ji x; found a nonlinear function"
        )
    return bound.linear_matrices()


def _scalar_sigma(bound: BoundNoise, theorem: str) -> np.ndarray:
    if bound.kind != "scalar":
        raise ValueError(
            f"{theorem} assumes scalar intensities f_ji(x) = sigma_ji x; found {bound.kind} noise"
        )
    return bound.sigma


def _homogeneous_sigma(bound: BoundNoise, theorem: str) -> float:
    sig = _scalar_sigma(bound, theorem)
    if not np.all(sig == sig[0]):
        raise ValueError(f"{theorem} assumes homogeneous noise f_ji(x) = sigma x; sigma_ji vary")
    if sig[0] <= 0:
        raise ValueError(f"{theorem} assumes sigma > 0, found {sig[0]}")
    return float(sig[0])


def _spec(network: Network) -> tuple[np.ndarray, np.ndarray]:
    sp_ = network.spectrum()
    if sp_.phi is None:
        raise ValueError("the theory toolkit needs the dense spectrum (N <= DENSE_SPECTRUM_LIMIT)")
    return sp_.eigenvalues[1:], sp_.phi


def _sym_eig(m: np.ndarray) -> np.ndarray:
    return np.linalg.eigvalsh(0.5 * (m + m.T))


# -------------------------------------------------------------- section III
def psi_f(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> np.ndarray:
    """``Psi^f_L(K) = Lambda0 (x) (K + K^T)/2 - ((N-1)/N) ||K||^2 sigma_bar^2 (Lambda0 (x) I_n)``.

    Section III, before Theorem 3.1.  Uses only the growth bound ``sigma_bar``
    of Assumption 2.1, so it applies to nonlinear ``f_ji``.
    """
    st = _setting(network, noise, state_dim, "Psi^f_L(K)")
    lam, _ = _spec(network)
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
    st = _setting(network, noise, state_dim, "Theorem 3.1", _INDEPENDENT_CONNECTED)
    bound = st.bound
    lam_min = float(_sym_eig(psi_f(network, bound, gain, state_dim)).min())
    kmat = st.gain_matrix(gain)
    big_n = st.num_agents
    lam_n = _spectrum(network).lambdaN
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
    st = _setting(network, noise, state_dim, "Theorem 3.2", _INDEPENDENT_CONNECTED)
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


# --------------------------------------------------------------- section IV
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
    _, phi = _spec(network)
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
    st = _setting(network, noise, state_dim, "Theorem 4.1", _LINEAR)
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
    lam, _ = _spec(network)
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
    st = _setting(network, noise, state_dim, "Theorem 4.1", _INDEPENDENT_LINEAR)
    bound = st.bound
    ev = _sym_eig(psi_k(network, bound, gain, state_dim))
    phimax = float(_sym_eig(phi_k(network, bound, gain, state_dim)).max())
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
    st = _setting(network, noise, state_dim, "Theorem 4.2", _INDEPENDENT_SCALAR)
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
    st = _setting(network, noise, state_dim, "Corollary 4.1", _INDEPENDENT_HOMOGENEOUS_CONNECTED)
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
    st = _setting(
        network, noise, state_dim, "the k* remark (Corollary 4.1)", _INDEPENDENT_HOMOGENEOUS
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
    st = _setting(
        network,
        noise,
        state_dim,
        "the steady-state remark (Corollary 4.1)",
        _INDEPENDENT_HOMOGENEOUS,
    )
    sigma = st.intensities
    k = common_scalar_gain(gain, state_dim, "the steady-state remark")
    big_n = st.num_agents
    spec = _spectrum(network)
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
    st = _setting(
        network,
        noise,
        state_dim,
        "the asymptotic remark (Corollary 4.1)",
        _INDEPENDENT_HOMOGENEOUS_CONNECTED,
    )
    sigma = st.intensities
    k = common_scalar_gain(gain, state_dim, "the asymptotic remark")
    big_n = st.num_agents
    d = network.max_degree
    diam = float(nx.diameter(network.to_networkx()))
    denom = 2 * big_n**2 * (1 - (big_n - 1) * sigma**2 * k / big_n)
    spec = _spectrum(network)
    return {
        "coefficient": float(sigma**2 * k * d * (big_n - 1) / denom) if denom > 0 else np.inf,
        "lambda2": spec.lambda2,
        "lambdaN": spec.lambdaN,
        "max_degree": d,
        "diameter": diam,
        "lambda2_claimed_lower": 4.0 / diam,
        "lambda2_abreu_lower": 4.0 / (big_n * diam),
    }


def _noise_blocks(network: Network, bound: BoundNoise, kmat: np.ndarray) -> np.ndarray:
    """``(phi^T B_ij phi) (x) (K Sigma_ji)`` per channel, shape (E, d, d)."""
    sig = _linear(bound, "Theorem 4.3")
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
    st = _setting(network, noise, state_dim, "Theorem 4.3", _INDEPENDENT_LINEAR)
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
    st = _setting(network, noise, state_dim, "the remark after Theorem 4.3", _INDEPENDENT)
    bound = st.bound
    kmat = st.gain_matrix(gain)
    ms = _noise_blocks(network, bound, kmat)
    msym = ms + ms.transpose(0, 2, 1)
    hat = np.array([np.abs(np.linalg.eigvals(m)).min() for m in msym])
    return float(_sym_eig(psi_k(network, bound, gain, state_dim)).min() + 0.5 * np.sum(hat**2))


def _symmetric_setting(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int, theorem: str
) -> tuple[BoundNoise, np.ndarray, np.ndarray]:
    st = _setting(network, noise, state_dim, theorem, _SYMMETRIC_SCALAR)
    bound, sig = st.bound, st.intensities
    if np.any(sig <= 0):
        raise ValueError(f"{theorem} assumes sigma_ji > 0")
    if not np.allclose(sig, sig[network.reverse_channels()]):
        raise ValueError(f"{theorem} assumes symmetric intensities sigma_ji = sigma_ij")
    kmat = st.gain_matrix(gain)
    if not np.allclose(kmat, kmat.T):
        raise ValueError(f"{theorem} assumes a symmetric gain matrix K")
    _connected(network, theorem)
    return bound, sig, kmat


def a_matrix(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any, state_dim: int = 1
) -> np.ndarray:
    """``A_L(K) = Lambda0 (x) K + (1/2) (phi^T (sum_ij B_ij^2 sigma_ji^2) phi) (x) K^2``.

    Theorem 4.4.
    """
    _, sig, kmat = _symmetric_setting(network, noise, gain, state_dim, "Theorem 4.4")
    lam, phi = _spec(network)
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
    _, phi = _spec(network)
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
    ev = _sym_eig(a)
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
    st = _setting(network, noise, state_dim, "Corollary 4.2", _SYMMETRIC_HOMOGENEOUS)
    sigma = st.intensities
    k = st.scalar_gain(gain)
    c = k + k**2 * sigma**2 / 2
    spec = _spectrum(network)
    cond = Condition("Corollary 4.2: k + k^2 sigma^2/2 > 0", c > 0, float(c), {"k": k})
    rates = Theorem44(
        -c * spec.lambda2,
        -c * spec.lambdaN,
        abs(k) * sigma * spec.lambdaN,
        Condition("Corollary 4.2", c > 0, float(c)),
    )
    return cond, rates


@dataclass(frozen=True)
class TwoAgent:
    """Two-agent quantities (``N = 2``, ``K = k I_n``).

    Attributes
    ----------
    as_condition : Condition
        Paper: a.s. consensus iff ``2k + (k^2/2)(s12^2 + s21^2) > 0``.
    ms_condition : Condition
        Paper: m.s. consensus iff ``4k - k^2 (s12^2 + s21^2) > 0``.
    steady_state_error : float
        Paper: ``k (s12^2 + s21^2) ||x1(0) - x2(0)||^2 / (4 [4 - k (s12^2 + s21^2)])``.
    lyapunov_exponent : float or None
        Exact ``lim log||delta||/t`` (:func:`two_agent_exact` only).
    ms_exponent : float or None
        Exact ``E||delta(t)||^2 = ||delta(0)||^2 e^{ms_exponent t}`` (exact only).
    """

    as_condition: Condition
    ms_condition: Condition
    steady_state_error: float
    lyapunov_exponent: float | None = None
    ms_exponent: float | None = None


def two_agent(sigma12: float, sigma21: float, gain: float, diff0_sq: float = 1.0) -> TwoAgent:
    """Formulas of the last remark of section IV (``N = 2``, independent channels).

    ``sigma21`` is agent 1's intensity measuring agent 2 (``f_21``),
    ``sigma12`` agent 2's measuring agent 1; ``diff0_sq = ||x1(0) - x2(0)||^2``.
    """
    if sigma12 <= 0 or sigma21 <= 0:
        raise ValueError("the two-agent remark assumes sigma12, sigma21 > 0")
    k = float(gain)
    s2 = sigma12**2 + sigma21**2
    a = 2 * k + 0.5 * k**2 * s2
    m = 4 * k - k**2 * s2
    ss = k * s2 * diff0_sq / (4 * (4 - k * s2)) if m > 0 else np.inf
    return TwoAgent(
        Condition("two agents (paper): 2k + k^2 s^2/2 > 0 iff a.s.", a > 0, a),
        Condition("two agents (paper): 4k - k^2 s^2 > 0 iff m.s.", m > 0, m),
        float(ss),
    )


def two_agent_exact(
    sigma12: float,
    sigma21: float,
    gain: float,
    coupling: str = "independent",
    diff0_sq: float = 1.0,
) -> TwoAgent:
    """Exact two-agent results, derived here (not in the paper).

    ``r = x1 - x2`` obeys ``dr = -2k r dt - k r (sigma21 dw_21 + sigma12 dw_12)``.
    Independent: ``dr = -2k r dt - k s r dB`` with ``s^2 = sigma12^2 + sigma21^2``;
    symmetric (``w_12 = w_21``): ``s = sigma12 + sigma21``.  So ``r`` is a
    geometric Brownian motion: Lyapunov exponent ``-2k - k^2 s^2 / 2``,
    ``E||r(t)||^2 = ||r(0)||^2 exp((-4k + k^2 s^2) t)`` (``||delta||^2 = ||r||^2/2``),
    and the average moves by ``(k/2) r (sigma12 dw_12 - sigma21 dw_21)``
    (symmetric: ``(k/2)(sigma12 - sigma21) r dw``), so
    ``E||x* - avg x(0)||^2 = (k^2 c^2 / 4) ||r(0)||^2 / (4k - k^2 s^2)`` with
    ``c^2 = sigma12^2 + sigma21^2`` (independent) or ``(sigma12 - sigma21)^2``.
    """
    k = float(gain)
    if coupling == "independent":
        s2 = sigma12**2 + sigma21**2
        c2 = s2
    elif coupling == "symmetric":
        s2 = (sigma12 + sigma21) ** 2
        c2 = (sigma12 - sigma21) ** 2
    else:
        raise ValueError(f"coupling must be 'independent' or 'symmetric', found {coupling!r}")
    lyap = -2 * k - 0.5 * k**2 * s2
    ms = -4 * k + k**2 * s2
    ss = 0.25 * k**2 * c2 * diff0_sq / (-ms) if ms < 0 else np.inf
    return TwoAgent(
        Condition("two agents (exact): 2k + k^2 s^2/2 > 0 iff a.s.", lyap < 0, -lyap),
        Condition("two agents (exact): 4k - k^2 s^2 > 0 iff m.s.", ms < 0, -ms),
        float(ss),
        lyapunov_exponent=lyap,
        ms_exponent=ms,
    )
