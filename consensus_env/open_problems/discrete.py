"""Discrete-time consensus with martingale-difference channel noise.

Protocol (the discrete-time case named in the paper's concluding remarks)::

    x_i(t+1) = x_i(t) + eps sum_j a_ij (y_ji(t) - x_i(t)),
    y_ji(t) - x_i(t) = c_ji(t) (x_j(t) - x_i(t)),

with channel factors ``c_ji(t)`` i.i.d. over time from a
:class:`~consensus_env.open_problems.laws.ChannelLaw` of mean ``mu > 0`` and
finite variance ``v``: independent per directed channel (Assumption 2.2,
``coupling="independent"``) or shared by the two channels of a link
(Assumption 4.1, ``coupling="symmetric"``).  The noise
``(c - mu)(x_j - x_i)`` is a martingale difference, not Gaussian in general
(Bernoulli fading, dithered logarithmic quantisation).

One integrator
--------------
Writing ``c = mu (1 + sigma z)`` with ``sigma = sqrt(v) / mu`` and ``z`` the
standardised factor, one step is ``x_i += k sum_j a_ij (h + sigma sqrt(h) z_e) r_e``
with ``k = eps mu`` and ``h = 1``: exactly the Euler-Maruyama step of
:class:`~consensus_env.sim.dynamics.ConsensusSDE` for homogeneous noise
``sigma``, fed the standardised factors instead of Gaussian normals.  The
simulation here is that integrator.

Exact second moments
--------------------
The factors enter linearly and are independent of the past with
``E z = 0``, ``E z^2 = 1``, so ``P(t) = E[delta_bar delta_bar^T]`` obeys the
Euler-Maruyama moment recursion at ``h = 1`` for *every* such law::

    vec P(t+1) = M(eps) vec P(t),
    M(eps) = (I + k A) (x) (I + k A) + k^2 sigma^2 sum_c G_c (x) G_c,    k = eps mu,

(:mod:`consensus_env.open_problems.operators`, unit noise ``G_c``).  The chain is
m.s. stable iff ``rho(M(eps)) < 1``; its m.s. rate per step is
``-ln rho(M(eps))``.  ``M`` maps PSD matrices to PSD matrices, so for each
positive definite ``P`` the gains with ``M(eps)^*(P) < P`` form an interval
``(0, e_P)``; the stable set is their union, an interval ``(0, eps_c)``, found
by bisection (:meth:`DiscreteConsensus.threshold`).

Closed forms (derived here; checked against ``rho(M)`` in the tests)
---------------------------------------------------------------------
* Two agents, one unweighted link: ``delta(t+1) = (1 - eps S) delta(t)`` with
  ``S = c_12 + c_21``.  Independent channels: ``eps_c = 2 mu / (v + 2 mu^2)``;
  symmetric: ``eps_c = mu / (v + mu^2)``.  Bernoulli fading (``mu = p``,
  ``v = p (1 - p)``): ``eps_c = 2 / (1 + p)`` and ``1`` respectively.
* Unweighted circulant graphs, independent channels: ``M`` commutes with the
  cyclic shift; averaging a Perron (PSD) eigenvector over shifts keeps it an
  eigenvector, so ``rho(M)`` is attained on circulant ``P``.  There the noise
  term is ``(2 k^2 sigma^2 / N) (sum_m lambda_m p_m) I`` in the Fourier
  modes ``p_m`` of ``P``, and ``M`` becomes ``diag((1 - k lambda_m)^2) +
  (2 k^2 sigma^2 / N) 1 lambda^T``.  By the secular equation of this rank-one
  update, the chain is stable iff ``k lambda_N < 2`` and

      g(k) = (2 k sigma^2 / N) sum_{m=2}^{N} 1 / (2 - k lambda_m) < 1,

  and since ``g`` increases from 0 to infinity on ``(0, 2 / lambda_N)``,
  ``eps_c mu`` is its root.  As ``k -> 0`` the condition tends to
  ``k sigma^2 (N - 1) / N < 1``: the continuous-time iff condition
  ``k < N / ((N - 1) sigma^2)`` of Corollary 4.1.

Continuous-time limit
---------------------
With a step ``h`` (factors of variance ``sigma^2 h``, the Euler-Maruyama chain
of the SDE) the threshold on ``k`` tends to ``N / ((N - 1) sigma^2)`` and the
rate-optimal gain to the exact continuous-time optimum as ``h -> 0``
(:func:`continuous_limit`), next to the paper's ``k*``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus_env.exact.bisection import stability_edge
from consensus_env.exact.dense import MomentEngine
from consensus_env.model.network import Network
from consensus_env.model.noise import HomogeneousNoise, _check_coupling
from consensus_env.open_problems.base import OpenProblemModel, disagreement_sq
from consensus_env.open_problems.laws import ChannelLaw, make_law
from consensus_env.open_problems.operators import UnitOperators, spectral_radius, unit_operators
from consensus_env.open_problems.paths import DisagreementPaths

__all__ = [
    "DiscreteConsensus",
    "DiscreteRun",
    "circulant_threshold",
    "continuous_limit",
    "is_circulant",
    "two_agent_threshold",
]

#: Largest ``d^2`` (``d = (N - 1) n``) for the dense step operator.
DISCRETE_DENSE_LIMIT = 4096


@dataclass(frozen=True)
class DiscreteRun(DisagreementPaths):
    """Monte Carlo of the discrete chain.

    Attributes
    ----------
    steps : ndarray, shape (T,)
        Recorded steps ``t``.
    disagreement : ndarray, shape (paths, T)
        ``||delta(t)||^2`` per path.
    """

    steps: np.ndarray
    disagreement: np.ndarray


class DiscreteConsensus(OpenProblemModel):
    """The discrete-time chain of the module docstring.

    Parameters
    ----------
    network : Network
        Communication graph (connected).
    law : ChannelLaw or mapping
        Law of the channel factor (:func:`~consensus_env.open_problems.laws.make_law`).
    coupling : {"independent", "symmetric"}
        Factors per directed channel or per link.
    state_dim : int
        ``n``.
    """

    def __init__(
        self,
        network: Network,
        law: ChannelLaw | dict,
        *,
        coupling: str = "independent",
        state_dim: int = 1,
    ) -> None:
        if not isinstance(network, Network):
            raise TypeError(f"network must be a Network, found {type(network).__name__}")
        if not network.is_connected:
            raise ValueError("discrete-time consensus needs a connected graph")
        self.network = network
        self.law = make_law(law)
        self.coupling = _check_coupling(coupling)
        self.state_dim = self.n = int(state_dim)
        self.noise = HomogeneousNoise(self.law.relative_std, coupling).bind(network, state_dim)
        self.N = network.num_agents
        self._ops: UnitOperators | None = None

    # ------------------------------------------------------------ mapping
    def gain(self, eps: float) -> float:
        """Integrator gain ``k = eps mu`` of step size ``eps``."""
        e = float(eps)
        if not math.isfinite(e):
            raise ValueError(f"step size eps must be finite, found {eps!r}")
        return e * self.law.mean

    @property
    def operators(self) -> UnitOperators:
        """Unit-gain operators (noise ``sigma = sqrt(v) / mu`` folded into ``G``)."""
        if self._ops is None:
            d = (self.N - 1) * self.state_dim
            if d * d > DISCRETE_DENSE_LIMIT:
                raise ValueError(
                    f"the dense step operator needs ((N - 1) n)^2 <= {DISCRETE_DENSE_LIMIT}, "
                    f"found {d * d}"
                )
            self._ops = self.unit_operators()
        return self._ops

    # --------------------------------------------------------- simulation
    def simulate(
        self,
        eps: float,
        steps: int,
        *,
        paths: int = 2000,
        x0: np.ndarray | None = None,
        seed: int | None = 0,
        record_every: int = 1,
    ) -> DiscreteRun:
        """Monte Carlo through :class:`~consensus_env.sim.dynamics.ConsensusSDE` (``h = 1``).

        One generator draws the initial states (i.i.d. standard normal unless
        ``x0`` (N, n) is given) and then, per ``record_every`` steps, the
        standardised factors ``(record_every, paths, C)``: a fixed number of
        draws whatever ``eps`` is.
        """
        for name, val in (("steps", steps), ("paths", paths), ("record_every", record_every)):
            if isinstance(val, bool) or not isinstance(val, int | np.integer) or val < 1:
                raise ValueError(f"{name} must be a positive integer, found {val!r}")
        rng, sde, x = self._start(paths, x0, seed)
        k = self.gain(eps)
        rec = [0]
        dis = [disagreement_sq(x)]
        t = 0
        while t < steps:
            m = min(record_every, steps - t)
            z = self.law.standardized(rng, (m, paths, sde.num_brownian))
            x = sde.integrate(x, float(m), z, gain=k).state
            t += m
            rec.append(t)
            dis.append(disagreement_sq(x))
        return DiscreteRun(steps=np.asarray(rec), disagreement=np.stack(dis, axis=1))

    # ------------------------------------------------------------- moments
    def second_moment(self, eps: float, steps: int, x0: Any = None) -> np.ndarray:
        """Exact ``E||delta(t)||^2`` for ``t = 0..steps`` (moment recursion, ``h = 1``).

        ``x0`` as in :meth:`consensus_env.exact.dense.MomentEngine.initial_moment`
        (default i.i.d. standard normal states).
        """
        eng = MomentEngine(self.network, self.noise, self.state_dim)
        return eng.em_moments(eng.gains(self.gain(eps)), x0, 1.0, int(steps)).msd

    def step_operator(self, eps: float) -> np.ndarray:
        """``M(eps)`` on ``vec P``, shape (d^2, d^2)."""
        return self.operators.em_step(self.gain(eps), 1.0)

    def spectral_radius(self, eps: float) -> float:
        """``rho(M(eps))``: stable iff < 1."""
        return spectral_radius(self.step_operator(eps))

    def rate(self, eps: float) -> float:
        """Exact m.s. decay rate per step ``-ln rho(M(eps))`` (negative when unstable)."""
        return -math.log(self.spectral_radius(eps))

    def threshold(self, rtol: float = 1e-10) -> float:
        """Exact m.s. threshold ``eps_c``: stable iff ``0 < eps < eps_c`` (bisection)."""
        lam_max = float(self.network.spectrum().eigenvalues[-1])
        hi = 2.0 / (self.law.mean * lam_max)  # mean dynamics need k lambda_N < 2
        if self.spectral_radius(hi) < 1.0:
            raise AssertionError("rho(M) < 1 past the mean-stability limit")
        return stability_edge(lambda eps: self.spectral_radius(eps) < 1.0, 0.0, hi, rtol=rtol)

    def optimal_step(self, eps_c: float | None = None) -> tuple[float, float]:
        """Step size with the largest exact m.s. rate in ``(0, eps_c)``, and that rate per
        step (``eps_c``: :meth:`threshold` unless given)."""
        top = self.threshold() if eps_c is None else eps_c
        import scipy.optimize as opt  # on first use: keeps `import consensus_env` light

        res = opt.minimize_scalar(
            lambda e: -self.rate(e),
            bounds=(1e-6 * top, top),
            method="bounded",
            options={"xatol": 1e-9 * top},
        )
        return float(res.x), float(-res.fun)


def two_agent_threshold(law: ChannelLaw | dict, coupling: str = "independent") -> float:
    """Closed-form ``eps_c`` for two agents on one unweighted link (module docstring)."""
    law = make_law(law)
    mu, v = law.mean, law.variance
    if _check_coupling(coupling) == "independent":
        return 2.0 * mu / (v + 2.0 * mu * mu)
    return mu / (v + mu * mu)


def is_circulant(network: Network) -> bool:
    """Whether the adjacency is circulant in the agents' order (``a_ij = c_{(j - i) mod N}``)."""
    a = np.asarray(network.adjacency(sparse=False))
    n = a.shape[0]
    idx = (np.arange(n)[None, :] - np.arange(n)[:, None]) % n
    return bool(np.allclose(a, a[0][idx]))


def circulant_threshold(network: Network, law: ChannelLaw | dict) -> float:
    """Closed-form ``eps_c`` on an unweighted circulant graph, independent channels.

    Root in ``(0, 2 / lambda_N)`` of ``g(k) = (2 k sigma^2 / N) sum_{m>=2} 1/(2 - k lambda_m)
    = 1`` with ``k = eps mu``, ``sigma^2 = v / mu^2`` (module docstring).
    """
    if not (is_circulant(network) and network.is_unweighted):
        raise ValueError("circulant_threshold needs an unweighted circulant graph")
    law = make_law(law)
    lam = np.asarray(network.spectrum().eigenvalues, dtype=np.float64)[1:]
    n_agents = network.num_agents
    s2 = law.variance / law.mean**2
    top = 2.0 / lam[-1]
    if s2 == 0.0:
        return top / law.mean

    def g(k: float) -> float:
        return 2.0 * k * s2 / n_agents * float(np.sum(1.0 / (2.0 - k * lam))) - 1.0

    import scipy.optimize as opt  # on first use: keeps `import consensus_env` light

    k = opt.brentq(g, 1e-14 * top, top * (1 - 1e-14), xtol=1e-15, rtol=1e-14)
    return k / law.mean


def continuous_limit(
    network: Network, sigma: float, steps: Sequence[float], *, state_dim: int = 1
) -> list[dict[str, float]]:
    """Threshold and rate-optimal gain of the Euler-Maruyama chain against ``h``.

    The chain ``x_i += k sum_j a_ij (h + sigma sqrt(h) z_e) r_e`` is the
    discrete protocol with ``eps = k h`` and factor variance ``sigma^2 h``.
    For each ``h`` returns the exact m.s. gain threshold ``k_c(h)`` and the gain
    ``k_opt(h)`` maximising the exact rate per unit time ``-ln rho / h``; as
    ``h -> 0`` they tend to ``N / ((N - 1) sigma^2)`` (Corollary 4.1) and to
    the continuous-time rate optimum.
    """
    noise = HomogeneousNoise(sigma).bind(network, state_dim)
    ops = unit_operators(network, noise)
    lam_max = float(network.spectrum().eigenvalues[-1])
    out = []
    for h in steps:
        h = float(h)

        def rho(k: float, h: float = h) -> float:
            return spectral_radius(ops.em_step(k, h))

        hi = 2.0 / (h * lam_max)
        kc_ct = network.num_agents / ((network.num_agents - 1) * sigma**2)
        hi = min(hi, 4.0 * kc_ct) if rho(min(hi, 4.0 * kc_ct)) >= 1.0 else hi
        kc = stability_edge(lambda k, rho=rho: rho(k) < 1.0, 0.0, hi, rtol=1e-10)
        import scipy.optimize as opt  # on first use: keeps `import consensus_env` light

        res = opt.minimize_scalar(
            lambda k, h=h: math.log(rho(k, h)) / h,
            bounds=(1e-6 * kc, kc),
            method="bounded",
            options={"xatol": 1e-8 * kc},
        )
        out.append(
            {"h": h, "k_threshold": kc, "k_rate_optimal": float(res.x), "rate": float(-res.fun)}
        )
    return out
