r"""One-step second-moment maps of the open-problem models, affine in the per-agent gains.

Every open-problem model whose exact second moments exist
(:mod:`consensus_env.open_problems`) is, on the integrator's Euler-Maruyama chain
at step ``h``, a *switched linear chain* of a state ``X`` (the disagreement
``delta_bar = (phi (x) I_n)^T x``, or the delayed history of it)::

    X_{j+1} = F_m(k) X_j + sqrt(h) sum_c H_{m,c}(k) X_j z_{c,j},            (chain)

with ``z`` i.i.d. standard normal and independent of the past, a *mode* ``m``
(the links that are up; one mode for the other models) and, the key property,
``F_m(k)`` affine and ``H_{m,c}(k)`` linear in the per-agent gains ``k``.  Given
the past and the mode, ``E[X_{j+1}^T P X_{j+1}] = E[X_j^T Phi*_{m,k}(P) X_j]`` with

.. math::

    \Phi^*_{m,k}(P) = F_m(k)^T P F_m(k) + h \sum_c H_{m,c}(k)^T P H_{m,c}(k),

the adjoint of the model's exact moment recursion.  With ``P = R R^T`` and the
whitened ``hat F = R^T F R^{-T}``, ``hat H = R^T H R^{-T}``, the condition
``Phi*_{m,k}(P) <= beta P`` reads ``Gram_m(k) = hat F^T hat F + h sum_c hat H_c^T
hat H_c <= beta I``, i.e. ``|| W_m(k) ||_2 <= sqrt(beta)`` for the stacked matrix
``W_m(k) = [hat F_m(k); sqrt(h) hat H_{m,1}(k); ...]``, which is *affine* in ``k``:
the set of gains that meet it is the preimage of a norm ball under an affine map,
hence convex.  This module builds ``Gram_m(k)`` for batches of gain vectors:

* :class:`SingleModeMaps` (leader tracking, delay): ``Gram(k) = sum_{a,b} kappa_a
  kappa_b Gamma_ab`` with ``kappa = (1, k_1, .., k_N)`` and precomputed blocks
  ``Gamma_ab = hat F_a^T hat F_b + h sum_c hat H_{c,a}^T hat H_{c,b}``;
* :class:`LinkModeMaps` (link failures): ``F_m(k) = I + h sum_l b_l A_l(k)`` and
  ``H_{m,c} = b_{l(c)} G_c(k)``, so ``Gram_m(k) = (I + h hat A_m)^T (I + h hat A_m)
  + h sum_l b_l N_l(k)`` with ``hat A_m = sum_l b_l hat A_l(k)`` and ``N_l`` the
  noise of link ``l``'s channels, for all ``2^M`` modes at once.

The per-agent unit operators are those of
:func:`consensus_env.open_problems.operators.unit_matrices` restricted to one
agent's row (:func:`agent_unit_operators`), so ``A(k) = sum_i k_i A_i``.
:func:`build_maps` builds the maps of a scenario's model (leader, delay, links).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise
from consensus_env.open_problems.delay import noise_free_limit
from consensus_env.open_problems.operators import unit_matrices
from consensus_env.scenario.returns import scenario_link_failures

__all__ = [
    "LinkModeMaps",
    "SingleModeMaps",
    "agent_unit_operators",
    "build_maps",
    "delay_pieces",
]

#: Rows of gain vectors whose mode Gram matrices are formed at once (memory bound).
_CHUNK = 16


def agent_unit_operators(
    network: Network, noise: BoundNoise, *, channel_weight: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-agent unit operators in the disagreement basis ``B = phi (x) I_n``.

    ``A_i = B^T (e_i e_i^T A_S (x) I_n) B`` (N, d, d) and ``H_{c,i} = B^T (e_i e_i^T
    G_{S,c} (x) I_n) B`` (N, C, d, d), with ``A_S``, ``G_{S,c}`` of
    :func:`~consensus_env.open_problems.operators.unit_matrices` (scalar noise).
    Their rows annihilate ``1``, so ``delta_bar`` evolves on its own and
    ``A(k) = sum_i k_i A_i``, ``G_c(k) = sum_i k_i H_{c,i}``.
    """
    a_full, g_full = unit_matrices(network, noise, channel_weight=channel_weight)
    n = noise.state_dim
    big_n = network.num_agents
    basis = np.kron(network.spectrum().phi, np.eye(n)).reshape(big_n, n, -1)
    a = np.einsum("inp,ij,jnq->ipq", basis, a_full, basis)
    h = np.einsum("inp,cij,jnq->icpq", basis, g_full, basis)
    return a, h


def delay_pieces(
    a: np.ndarray, g: np.ndarray, tau: int, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``F_0``, ``F_i`` and ``H_{c,i}`` of the delayed chain on ``X = (delta(t), ..,
    delta(t - tau))`` (:mod:`consensus_env.open_problems.delay`).

    ``F(k) X = (delta(t) + h A(k) delta(t - tau), delta(t), .., delta(t - tau + 1))``
    and ``H_c(k) X = (G_c(k) delta(t - tau), 0, .., 0)``: ``F_0`` is the shift with
    the identity in block (0, 0), ``F_i`` holds ``h A_i`` in block (0, tau) and
    ``H_{c,i}`` holds ``H_{c,i}`` there.
    """
    big_n, d = a.shape[0], a.shape[1]
    dim = (tau + 1) * d
    f0 = np.zeros((dim, dim))
    f0[:d, :d] = np.eye(d)
    for j in range(1, tau + 1):
        f0[j * d : (j + 1) * d, (j - 1) * d : j * d] = np.eye(d)
    fi = np.zeros((big_n, dim, dim))
    fi[:, :d, tau * d :] = h * a
    hi = np.zeros((big_n, g.shape[1], dim, dim))
    hi[:, :, :d, tau * d :] = g
    return f0, fi, hi


class SingleModeMaps:
    """One mode: ``F(k) = F_0 + sum_i k_i F_i``, ``H_c(k) = sum_i k_i H_{c,i}``.

    Parameters
    ----------
    f0 : ndarray, shape (D, D)
    fi : ndarray, shape (N, D, D)
    hi : ndarray, shape (N, C, D, D)
    h : float
        The Euler-Maruyama step (the noise of one step has variance ``h``).
    drift : ndarray, shape (D,), optional
        A constant input ``h b`` added per step (the moving leader), ``0`` if absent.
    """

    num_modes = 1

    def __init__(
        self,
        f0: np.ndarray,
        fi: np.ndarray,
        hi: np.ndarray,
        h: float,
        drift: np.ndarray | None = None,
    ) -> None:
        self.f0, self.fi, self.hi, self.h = f0, fi, hi, float(h)
        self.num_agents, self.dim = fi.shape[0], f0.shape[0]
        self.drift = np.zeros(self.dim) if drift is None else np.asarray(drift, float)
        self._blocks: np.ndarray | None = None

    def f(self, k: np.ndarray) -> np.ndarray:
        """``F(k)`` for one gain vector ``k`` (N,)."""
        return self.f0 + np.einsum("i,ipq->pq", k, self.fi)

    def hk(self, k: np.ndarray) -> np.ndarray:
        """``H_c(k)`` for one gain vector, (C, D, D)."""
        return np.einsum("i,icpq->cpq", k, self.hi)

    def adjoint_mean(self, k: np.ndarray) -> np.ndarray:
        """``vec P -> vec Phi*_k(P)`` (row-major) as a (D^2, D^2) matrix."""
        f, hk = self.f(k), self.hk(k)
        op = np.kron(f.T, f.T)
        for hc in hk:
            op += self.h * np.kron(hc.T, hc.T)
        return op

    def lyapunov(
        self, k: np.ndarray, q: np.ndarray, *, iterations: int = 400
    ) -> np.ndarray | None:
        """``P`` with ``Phi*_k(P) - P = -q``, or ``None`` if the frozen map is not stable.

        ``P = sum_j (Phi*_k)^j (q)``: the noise-free Stein equation ``P = F^T P F + r``
        by doubling (``r <- r + A^T r A``, ``A <- A^2``), inside the fixed point
        ``r = q + h sum_c H_c^T P H_c`` (it converges iff the moment map is stable).
        """
        f, hk = self.f(k), self.hk(k)

        def stein(r: np.ndarray) -> np.ndarray | None:
            x, a = r, f
            for _ in range(64):  # doubling; a growing A (unstable F) is caught below
                x = x + a.T @ x @ a
                a = a @ a
                na = np.abs(a).max()
                if not np.isfinite(na) or na > 1e150:
                    return None
                if na < 1e-13:
                    return x
            return None

        with np.errstate(over="ignore", invalid="ignore"):
            return self._fixed_point(stein, q, hk, iterations)

    def _fixed_point(self, stein: Any, q: np.ndarray, hk: np.ndarray, iterations: int) -> Any:
        """``P = Stein(q + h sum_c H_c^T P H_c)`` by iteration (:meth:`lyapunov`)."""
        p = stein(q)
        for _ in range(iterations):
            if p is None or not np.all(np.isfinite(p)) or np.abs(p).max() > 1e14:
                return None
            new = stein(q + self.h * (hk.transpose(0, 2, 1) @ p @ hk).sum(axis=0))
            if new is None:
                return None
            if np.abs(new - p).max() <= 1e-9 * np.abs(new).max():
                return new
            p = new
        return None

    def propagate(self, k: np.ndarray, s: np.ndarray) -> np.ndarray:
        """One step of the exact moment recursion ``S <- F S F^T + h sum_c H_c S H_c^T``
        (without the drift)."""
        f, hk = self.f(k), self.hk(k)
        return f @ s @ f.T + self.h * (hk @ s @ hk.transpose(0, 2, 1)).sum(axis=0)

    def whiten(self, r: np.ndarray) -> None:
        """Precompute ``Gamma_ab`` in the coordinates of ``P = R R^T``."""
        rinv_t = np.linalg.inv(r).T
        big_n, dim = self.num_agents, self.dim
        na = big_n + 1
        fw = r.T @ np.concatenate([self.f0[None], self.fi]) @ rinv_t  # R^T F R^{-T}
        hw = r.T @ self.hi @ rinv_t  # (N, C, D, D); kappa_0 carries no noise
        z = fw.transpose(1, 0, 2).reshape(dim, na * dim)  # z[q, (a, p)] = fw[a, q, p]
        blocks = (z.T @ z).reshape(na, dim, na, dim)
        c = self.hi.shape[1]
        y = hw.transpose(1, 2, 0, 3).reshape(c * dim, big_n * dim)
        noise = (y.T @ y).reshape(big_n, dim, big_n, dim)
        blocks[1:, :, 1:, :] += self.h * noise
        self._blocks = blocks.transpose(0, 2, 1, 3).reshape(na * na, dim * dim)
        self._drift_white = float(np.linalg.norm(r.T @ self.drift))

    @property
    def drift_norm(self) -> float:
        """``||h b||_P``: the per-step input in the norm of ``P``."""
        return self._drift_white

    def gram(self, k: np.ndarray) -> np.ndarray:
        """Whitened ``Phi*_k(P)`` for a batch ``k`` (B, N): shape (B, 1, D, D)."""
        b = k.shape[0]
        kap = np.concatenate([np.ones((b, 1)), k], axis=1)
        outer = (kap[:, :, None] * kap[:, None, :]).reshape(b, -1)
        g = (outer @ self._blocks).reshape(b, 1, self.dim, self.dim)
        return 0.5 * (g + g.transpose(0, 1, 3, 2))


class LinkModeMaps:
    """All ``2^M`` link modes of :mod:`consensus_env.open_problems.link_failure`.

    Parameters
    ----------
    a_links : ndarray, shape (M, N, d, d)
        ``A_{l,i}``: agent ``i``'s unit operator restricted to link ``l``'s channels.
    h_channels : ndarray, shape (N, C, d, d)
        ``H_{c,i}`` of the full graph.
    link_of : ndarray, shape (C,)
        The link of each Brownian motion.
    modes : ndarray, shape (2^M, M)
        0/1 link states.
    h : float
        Euler-Maruyama step.
    """

    def __init__(
        self,
        a_links: np.ndarray,
        h_channels: np.ndarray,
        link_of: np.ndarray,
        modes: np.ndarray,
        h: float,
    ) -> None:
        self.a_links, self.h_channels = a_links, h_channels
        self.link_of, self.modes, self.h = link_of, modes, float(h)
        self.num_links, self.num_agents = a_links.shape[0], a_links.shape[1]
        self.dim = a_links.shape[2]
        self.num_modes = modes.shape[0]
        self.onehot = np.zeros((h_channels.shape[1], self.num_links))
        self.onehot[np.arange(h_channels.shape[1]), link_of] = 1.0
        # b_l b_l' per mode: (I + h A_m)^T (I + h A_m) = I + h sum_l b_l (A_l + A_l^T)
        # + h^2 sum_{l, l'} b_l b_l' A_l^T A_l'.
        self._pairs = (modes[:, :, None] * modes[:, None, :]).reshape(modes.shape[0], -1)

    def mode_ops(self, k: np.ndarray, mode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``F_m(k)`` (d, d) and ``sqrt``-free ``H_{m,c}(k)`` (C, d, d) of one mode."""
        a = np.einsum("l,i,lipq->pq", mode, k, self.a_links)
        g = np.einsum("i,icpq->cpq", k, self.h_channels) * mode[self.link_of][:, None, None]
        return np.eye(self.dim) + self.h * a, g

    def adjoint_mean(self, k: np.ndarray, p_up: float) -> np.ndarray:
        """``vec P -> E_b vec Phi*_{b,k}(P)`` for links up independently with ``p_up``:
        ``E[b_l b_l'] = p^2`` (``l != l'``), ``p`` (``l = l'``)."""
        d, h, p = self.dim, self.h, p_up
        al = np.einsum("i,lipq->lpq", k, self.a_links)
        a_sum = al.sum(axis=0)
        eye = np.eye(d)
        op = np.kron(eye, eye) + h * p * (np.kron(a_sum.T, eye) + np.kron(eye, a_sum.T))
        op += h * h * p * p * np.kron(a_sum.T, a_sum.T)
        for a_l in al:
            op += h * h * (p - p * p) * np.kron(a_l.T, a_l.T)
        for g in np.einsum("i,icpq->cpq", k, self.h_channels):
            op += h * p * np.kron(g.T, g.T)
        return op

    def whiten(self, r: np.ndarray) -> None:
        """Precompute the whitened unit operators of ``P = R R^T``."""
        rinv_t = np.linalg.inv(r).T
        d = self.dim
        self._aw = (r.T @ self.a_links @ rinv_t).transpose(1, 0, 2, 3).reshape(self.num_agents, -1)
        self._hw = (r.T @ self.h_channels @ rinv_t).reshape(self.num_agents, -1)
        self._d = d

    def gram(self, k: np.ndarray) -> np.ndarray:
        """Whitened ``Phi*_{m,k}(P)`` for a batch ``k`` (B, N), every mode: (B, 2^M, d, d)."""
        out = np.empty((k.shape[0], self.num_modes, self.dim, self.dim))
        eye, h = np.eye(self.dim), self.h
        for lo in range(0, k.shape[0], _CHUNK):
            kc = k[lo : lo + _CHUNK]
            b, d, m = kc.shape[0], self.dim, self.num_links
            al = (kc @ self._aw).reshape(b, m, d * d)  # (b, M, d*d)
            gc = (kc @ self._hw).reshape(b, -1, d, d)
            noise = (gc.transpose(0, 1, 3, 2) @ gc).reshape(b, -1, d * d)  # (b, C, d*d)
            noise_l = self.onehot.T @ noise  # (b, M, d*d)
            a4 = al.reshape(b, m, d, d)
            lin = a4 + a4.transpose(0, 1, 3, 2) + noise_l.reshape(b, m, d, d)
            cross = (a4.transpose(0, 1, 3, 2)[:, :, None] @ a4[:, None]).reshape(b, m * m, -1)
            g = (self.modes @ lin.reshape(b, m, -1)) * h + (self._pairs @ cross) * (h * h)
            g = g.reshape(b, -1, d, d) + eye
            out[lo : lo + _CHUNK] = 0.5 * (g + g.transpose(0, 1, 3, 2))
        return out


# ------------------------------------------------------------- the models
def _leader(sc: Any, net: Network, noise: BoundNoise) -> tuple:
    lead = int(sc.leader["agent"])
    a, g = agent_unit_operators(net, noise)
    a[lead], g[lead] = 0.0, 0.0  # the env forces the leader's gain to 0
    h, n, d = sc.dt, sc.state_dim, a.shape[1]
    v = np.broadcast_to(np.asarray(sc.leader.get("velocity", 0.0), float), (n,))
    basis = np.kron(net.spectrum().phi, np.eye(n))
    drive = np.zeros(net.num_agents * n)
    drive[lead * n : (lead + 1) * n] = v
    maps = SingleModeMaps(np.eye(d), h * a, g, h, drift=h * basis.T @ drive)
    free = np.ones(net.num_agents, dtype=bool)
    free[lead] = False
    return maps, free, _upper(net, noise), maps.lyapunov, None, None


def _delay(sc: Any, net: Network, noise: BoundNoise) -> tuple:
    a, g = agent_unit_operators(net, noise)
    f0, fi, hi = delay_pieces(a, g, int(sc.delay_steps), sc.dt)
    maps = SingleModeMaps(f0, fi, hi, sc.dt)
    free = np.ones(net.num_agents, dtype=bool)
    upper = noise_free_limit(net, int(sc.delay_steps), sc.dt)
    return maps, free, upper, maps.lyapunov, None, None


def _links(sc: Any, net: Network, noise: BoundNoise) -> tuple:
    m = net.num_links
    lf = scenario_link_failures(sc, net, noise)
    a_links = np.stack(
        [
            agent_unit_operators(net, noise, channel_weight=(net.channel_link == link) * 1.0)[0]
            for link in range(m)
        ]
    )
    _, g = agent_unit_operators(net, noise)
    link_of = np.zeros(noise.num_brownian, dtype=int)
    link_of[noise.brownian_index] = net.channel_link
    maps = LinkModeMaps(a_links, g, link_of, lf.modes(), sc.dt)
    free = np.ones(net.num_agents, dtype=bool)
    trans = None if lf.is_iid else lf.link_transition

    def solve(k: np.ndarray, q: np.ndarray) -> np.ndarray | None:
        op = maps.adjoint_mean(k, lf.p) - np.eye(maps.dim**2)
        try:
            return np.linalg.solve(op, -q.reshape(-1)).reshape(q.shape)
        except np.linalg.LinAlgError:
            return None

    return maps, free, _upper(net, noise), solve, lf.stationary(), trans


def _upper(net: Any, noise: Any) -> float:
    """Twice Theorem 3.2's bound ``N / ((N - 1) sigma_bar^2)``: where the anchors stop."""
    big_n = net.num_agents
    return 2.0 * big_n / ((big_n - 1) * max(float(noise.sigma_bar) ** 2, 1e-300))


_BUILDERS = {"leader": _leader, "delay_steps": _delay, "link_failure": _links}


def build_maps(field: str, sc: Any, net: Network, noise: BoundNoise) -> tuple:
    """The maps of the scenario's model and what the design needs with them:
    ``(maps, free agents, upper anchor gain, Lyapunov solver, mode weights or None,
    link transition or None)``."""
    return _BUILDERS[field](sc, net, noise)
