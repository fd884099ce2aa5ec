"""Random link failures: i.i.d. per control interval, or Gilbert-Elliott Markov links.

Each undirected link ``l`` is up (``b_l = 1``) or down (``b_l = 0``) for a whole
control interval of length ``D``; a link that is down delivers nothing on
either of its channels (both the relative state and its noise vanish: the
integrator's ``channel_weight = b_{link(e)}``).  The links are independent:

* i.i.d.: ``P(b_l = 1) = p`` afresh each interval;
* Gilbert-Elliott: each ``b_l`` is a two-state Markov chain with
  ``P(up -> down) = f`` and ``P(down -> up) = r``, started stationary
  (``p = r / (f + r)``); ``f + r = 1`` is the i.i.d. case.

Exact second moments
--------------------
For a mode ``m = (b_1 .. b_M)`` the noise of one interval is independent of
the mode, so ``vec P`` of the disagreement (operators of
:mod:`consensus_env.open_problems.operators`) is mapped by the mode's interval
operator ``T(m)``: ``(EM step)^substeps`` for the integrator's chain, or
``expm(D L_P(m))`` for the SDE.  Since ``A`` and ``G_c`` are linear in the
link indicators, ``T(m)`` is built for all ``2^M`` modes at once.

* i.i.d.: ``vec P_{t+1} = T_bar vec P_t`` with the averaged interval operator
  ``T_bar = sum_m pi(m) T(m)``, ``pi(m) = p^{|m|} (1 - p)^{M - |m|}``;
  m.s. stable iff ``rho(T_bar) < 1``, rate ``-ln rho(T_bar) / D``.
* Markov (the Markov-jump-linear-system technique, e.g. Costa, Fragoso and
  Marques, *Discrete-Time Markov Jump Linear Systems*, 2005, ch. 3): with
  the mode-conditioned moments ``Q_m(t) = E[vec P_t 1{mode of interval t = m}]``,
  ``Q_{m'}(t+1) = sum_m Pi(m, m') T(m) Q_m(t)``, ``Q_m(0) = pi(m) vec P_0``,
  ``E vec P_t = sum_m Q_m(t)``; m.s. stable iff the spectral radius of this
  map is ``< 1``.  ``Pi`` is the Kronecker product of the links' ``2 x 2``
  transition matrices, applied axis by axis (never formed).

Both need the ``2^M`` modes: ``M`` up to :data:`MAX_LINKS`.

The SDE's gain threshold does not move (proved here; checked in the tests)
--------------------------------------------------------------------------
For homogeneous noise ``sigma`` and the SDE (exact interval operators), every
mode ``m`` gives ``d tr P / dt = c(k) sum_{links l up} E r_l^2`` with
``c(k) = -2k + 2k^2 sigma^2 (N - 1) / N`` (independent channels: each channel
adds ``sigma^2 ||phi^T e_i||^2 = sigma^2 (N - 1) / N`` per unit ``E r^2``) or
``-2k + 2k^2 sigma^2`` (symmetric links).  ``tr P`` is thus a common
Lyapunov function of all modes: whatever ``p``, the recovery rate or the
graph, the m.s. gain threshold is Corollary 4.1's ``N / ((N - 1) sigma^2)``
(``1 / sigma^2`` symmetric); failures only slow the rate.  The
Euler-Maruyama chain has an ``h^2`` term, so its threshold moves a little
with ``p``, and heterogeneous ``sigma_e`` break the argument (the threshold
then depends on ``p``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla

from consensus_env.exact.bisection import stability_edge
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.open_problems.base import OpenProblemModel, check_positive, disagreement_sq
from consensus_env.open_problems.operators import spectral_radius
from consensus_env.open_problems.paths import DisagreementPaths

__all__ = ["MAX_LINKS", "LinkFailureRun", "LinkFailures"]

#: Most links for the exact moments (``2^M`` modes).
MAX_LINKS = 12
#: Largest ``2^M d^4`` (floats) of the stored interval operators.
MODE_OPERATOR_LIMIT = 1 << 24


def _probability(name: str, value: Any, *, open_low: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a probability (a number), found {value!r}")
    v = float(value)
    if not (math.isfinite(v) and (0.0 < v if open_low else 0.0 <= v) and v <= 1.0):
        raise ValueError(
            f"{name} must lie in {'(0, 1]' if open_low else '[0, 1]'}, found {value!r}"
        )
    return v


@dataclass(frozen=True)
class LinkFailureRun(DisagreementPaths):
    """Monte Carlo result: ``times`` (T,), ``disagreement`` (paths, T) and the
    fraction of links up in each interval ``up_fraction`` (paths, T - 1)."""

    times: np.ndarray
    disagreement: np.ndarray
    up_fraction: np.ndarray


class LinkFailures(OpenProblemModel):
    """Consensus over randomly failing links (module docstring).

    Parameters
    ----------
    network : Network
        The graph of all links (connected).
    noise : NoiseModel or BoundNoise
        Scalar linear noise.
    p : float
        Probability that a link is up, in ``(0, 1]`` (stationary for Markov links).
    recover : float, optional
        Gilbert-Elliott ``P(down -> up)``, in ``(0, 1]``; then
        ``P(up -> down) = recover (1 - p) / p`` must be ``<= 1``.  ``None``
        (default): i.i.d. links.
    dt : float
        Control interval ``D`` (a link's state is held over it).
    substeps : int
        Euler-Maruyama substeps per interval.
    state_dim : int
        ``n``.
    """

    def __init__(
        self,
        network: Network,
        noise: NoiseModel | BoundNoise,
        p: float,
        *,
        recover: float | None = None,
        dt: float = 0.1,
        substeps: int = 10,
        state_dim: int = 1,
    ) -> None:
        self._bind(
            network, noise, state_dim, model="link-failure consensus (on the graph of all links)"
        )
        self.p = _probability("p (link-up probability)", p)
        if recover is None:
            self.recover, self.fail = self.p, 1.0 - self.p
        else:
            self.recover = _probability("recover (P(down -> up))", recover)
            self.fail = self.recover * (1.0 - self.p) / self.p
            if self.fail > 1.0 + 1e-12:
                raise ValueError(
                    f"recover = {recover!r} with p = {p!r} needs P(up -> down) = "
                    f"recover (1 - p) / p = {self.fail:g} <= 1"
                )
            self.fail = min(self.fail, 1.0)
        self.dt = check_positive("dt", dt)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, found {substeps!r}")
        self.substeps = int(substeps)
        self.M = network.num_links
        self._per_link: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def is_iid(self) -> bool:
        """Whether links are i.i.d. over intervals (``fail + recover = 1``)."""
        return abs(self.fail + self.recover - 1.0) < 1e-12

    @property
    def link_transition(self) -> np.ndarray:
        """``2 x 2`` transition matrix of one link on (down, up)."""
        r, f = self.recover, self.fail
        return np.array([[1.0 - r, r], [f, 1.0 - f]])

    # ---------------------------------------------------------- simulation
    def draw_links(
        self, rng: np.random.Generator, up: np.ndarray | None, paths: int
    ) -> np.ndarray:
        """Link states for the next interval, (paths, M) bool: one uniform per
        path and link whatever the gain (``up=None``: the stationary start)."""
        u = rng.random((paths, self.M))
        if up is None or self.is_iid:
            return u < self.p
        return np.where(up, u >= self.fail, u < self.recover)

    def simulate(
        self,
        k: float,
        intervals: int,
        *,
        paths: int = 2000,
        x0: np.ndarray | None = None,
        seed: int | None = 0,
    ) -> LinkFailureRun:
        """Monte Carlo through :class:`~consensus_env.sim.dynamics.ConsensusSDE`.

        One generator draws the initial states (i.i.d. standard normal unless
        ``x0`` (N, n) is given), then per interval the link states
        ``(paths, M)`` and the normals ``(substeps, paths, C)``.
        """
        rng, sde, x = self._start(paths, x0, seed)
        net = self.network
        dis, frac, up = [disagreement_sq(x)], [], None
        for _ in range(int(intervals)):
            up = self.draw_links(rng, up, paths)
            weight = up[:, net.channel_link].astype(np.float64)
            z = sde.draw_normals(rng, paths, self.substeps)
            x = sde.integrate(x, self.dt, z, gain=k, channel_weight=weight).state
            dis.append(disagreement_sq(x))
            frac.append(up.mean(axis=1))
        times = self.dt * np.arange(int(intervals) + 1)
        return LinkFailureRun(times, np.stack(dis, axis=1), np.stack(frac, axis=1))

    # -------------------------------------------------------------- moments
    def _links(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-link unit operators ``A_l`` (M, d, d) and ``sum_{c on l} G_c (x) G_c``
        (M, d^2, d^2)."""
        if self._per_link is None:
            if self.M > MAX_LINKS:
                raise ValueError(
                    f"exact link-failure moments enumerate 2^M modes: M <= MAX_LINKS = "
                    f"{MAX_LINKS} links, found M = {self.M}"
                )
            links, basis = self.network.channel_link, self.disagreement_basis()
            ops = [
                self.unit_operators(channel_weight=(links == link).astype(float), basis=basis)
                for link in range(self.M)
            ]
            d = ops[0].d
            if (2**self.M) * d**4 > MODE_OPERATOR_LIMIT:
                raise ValueError(
                    f"2^M d^4 = {(2**self.M) * d**4} exceeds MODE_OPERATOR_LIMIT = "
                    f"{MODE_OPERATOR_LIMIT} (M = {self.M} links, d = {d})"
                )
            self._per_link = (np.stack([o.a for o in ops]), np.stack([o.gg for o in ops]))
        return self._per_link

    def modes(self) -> np.ndarray:
        """All ``2^M`` link states, (2^M, M) of 0/1; mode ``m`` has ``b_l = bit l of m``."""
        m = np.arange(2**self.M)
        return ((m[:, None] >> np.arange(self.M)[None, :]) & 1).astype(np.float64)

    def stationary(self) -> np.ndarray:
        """``pi(m) = p^{|m|} (1 - p)^{M - |m|}``, (2^M,)."""
        b = self.modes()
        return np.prod(np.where(b > 0, self.p, 1.0 - self.p), axis=1)

    def interval_operators(self, k: float, exact: bool = False) -> np.ndarray:
        """``T(m)`` for every mode, (2^M, d^2, d^2): the integrator's chain
        (``exact=False``) or the SDE's ``expm(D L_P(m))``."""
        a_l, gg_l = self._links()
        b = self.modes()
        d = a_l.shape[1]
        a = np.einsum("ml,lij->mij", b, a_l)
        gg = np.einsum("ml,lpq->mpq", b, gg_l)
        eye = np.eye(d)
        if exact:
            gen = k * (
                np.einsum("mij,kl->mikjl", a, eye) + np.einsum("ij,mkl->mikjl", eye, a)
            ).reshape(-1, d * d, d * d)
            return _expm(self.dt * (gen + k * k * gg))
        h = self.dt / self.substeps
        phi = eye + h * k * a
        step = np.einsum("mij,mkl->mikjl", phi, phi).reshape(-1, d * d, d * d)
        step += h * k * k * gg
        return np.linalg.matrix_power(step, self.substeps)

    def averaged_operator(self, k: float, exact: bool = False) -> np.ndarray:
        """``T_bar = sum_m pi(m) T(m)`` (the i.i.d. links' interval operator)."""
        return np.einsum("m,mpq->pq", self.stationary(), self.interval_operators(k, exact))

    def _mix(self, y: np.ndarray) -> np.ndarray:
        """``Q'_{m'} = sum_m Pi(m, m') Y_m`` axis by axis; ``y`` (2^M, d^2)."""
        t = self.link_transition
        q = y.reshape((2,) * self.M + (-1,))
        for ax in range(self.M):
            q = np.moveaxis(np.tensordot(q, t, axes=([ax], [0])), -1, ax)
        return q.reshape(y.shape)

    def _initial(self, x0: Any) -> np.ndarray:
        """``vec`` of :meth:`initial_disagreement`."""
        return self.initial_disagreement(x0).ravel()

    def second_moment(
        self, k: float, intervals: int, x0: Any = None, *, exact: bool = False
    ) -> np.ndarray:
        """Exact ``E||delta||^2`` at the interval ends ``0..intervals`` (i.i.d. or Markov)."""
        tm = self.interval_operators(k, exact)
        d = round(math.sqrt(tm.shape[1]))
        w = np.eye(d).ravel()
        p0 = self._initial(x0)
        out = [float(w @ p0)]
        if self.is_iid:
            tbar = np.einsum("m,mpq->pq", self.stationary(), tm)
            for _ in range(int(intervals)):
                p0 = tbar @ p0
                out.append(float(w @ p0))
            return np.asarray(out)
        q = self.stationary()[:, None] * p0[None, :]
        for _ in range(int(intervals)):
            q = self._mix(np.einsum("mpq,mq->mp", tm, q))
            out.append(float(w @ q.sum(axis=0)))
        return np.asarray(out)

    def spectral_radius(self, k: float, exact: bool = False) -> float:
        """Spectral radius of the moment map per interval (stable iff ``< 1``)."""
        tm = self.interval_operators(k, exact)
        if self.is_iid:
            return spectral_radius(np.einsum("m,mpq->pq", self.stationary(), tm))
        size = tm.shape[0] * tm.shape[1]
        if size <= 4096:
            pi = np.ones((1, 1))
            for _ in range(self.M):
                pi = np.kron(pi, self.link_transition)
            return spectral_radius(np.einsum("ab,apq->bpaq", pi, tm).reshape(size, size))

        def mv(v: np.ndarray) -> np.ndarray:
            q = v.reshape(tm.shape[0], tm.shape[1])
            return self._mix(np.einsum("mpq,mq->mp", tm, q)).ravel()

        return spectral_radius(spla.LinearOperator((size, size), matvec=mv, dtype=np.float64))

    def rate(self, k: float, exact: bool = False) -> float:
        """Exact m.s. decay rate per unit time, ``-ln rho / D``."""
        return -math.log(self.spectral_radius(k, exact)) / self.dt

    def threshold(self, *, exact: bool = False, rtol: float = 1e-6, k_max: float = 1e3) -> float:
        """Smallest gain ``k_c > 0`` at which m.s. stability is lost (scan, then bisect).

        The scan doubles ``k`` from ``1e-3``; ``inf`` if still stable at ``k_max``.
        """
        return stability_edge(
            lambda k: self.spectral_radius(k, exact) < 1.0, 0.0, 1e-3, rtol=rtol, limit=k_max
        )


def _expm(a: np.ndarray) -> np.ndarray:
    """Batched matrix exponential, (..., m, m): scaling and squaring with a
    degree-18 Taylor polynomial (``scipy.linalg.expm`` loops over a batch in
    Python, far slower for many small matrices)."""
    norm = float(np.max(np.abs(a).sum(axis=-1))) if a.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    b = a / 2.0**s
    eye = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    out = eye.copy()
    term = eye.copy()
    for j in range(1, 19):
        term = term @ b / j
        out = out + term
    for _ in range(s):
        out = out @ out
    return out
