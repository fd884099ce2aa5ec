"""Unit-gain moment operators shared by the open-problem models.

For scalar linear noise ``f_e(r) = sigma_e r`` and a common gain ``K = k I_n``
the closed loop of one channel set ``S`` (all channels, or those of the links
that are up) is ``dX = k A_S X dt + k sum_c G_{S,c} X dw_c`` with the unit-gain
operators (``a_e`` the weight, ``i = i(e)`` receiver, ``j = j(e)`` sender)::

    A_S     = sum_{e in S} a_e [e_i (e_j - e_i)^T] (x) I_n,
    G_{S,c} = sum_{e in S, c(e) = c} a_e sigma_e [e_i (e_j - e_i)^T] (x) I_n.

Both annihilate consensus vectors, so in the orthonormal disagreement basis
``phi (x) I_n`` of the full graph (any orthonormal basis of ``1^perp`` works,
also for a disconnected ``S``) ``P = E[delta_bar delta_bar^T]`` evolves on its
own.  Row-major ``vec`` is used throughout: ``vec(M P N^T) = (M (x) N) vec(P)``.

One Euler-Maruyama step of length ``h`` (the chain the integrator runs; the
discrete-time protocol with martingale-difference noise is the case ``h = 1``)::

    vec P <- [(I + h k A) (x) (I + h k A) + h k^2 sum_c G_c (x) G_c] vec P,   (EM)

and the continuous-time generator is ``k (A (+) A) + k^2 sum_c G_c (x) G_c``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from consensus_env.exact.reproducible import ARPACK_SEED, arpack_start
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel, bind_noise

__all__ = [
    "ARPACK_SEED",
    "UnitOperators",
    "bind_connected",
    "spectral_radius",
    "unit_matrices",
    "unit_operators",
]


def bind_connected(
    network: Network, noise: NoiseModel | BoundNoise, state_dim: int, *, model: str
) -> BoundNoise:
    """``noise`` bound to ``network`` (:func:`~consensus_env.model.noise.bind_noise`) for a
    model whose disagreement basis needs a connected graph.

    Raises
    ------
    ValueError
        Naming ``model`` when ``network`` is not connected.
    """
    bound = bind_noise(network, noise, state_dim)
    if not network.is_connected:
        raise ValueError(f"{model} needs a connected graph, found a disconnected one")
    return bound


class UnitOperators:
    """``A_S`` and ``G_{S,c}`` in disagreement coordinates, shape (d, d) and (C, d, d).

    Attributes
    ----------
    a, g : ndarray
        The unit-gain operators above (``d = (N - 1) n``).
    gg : ndarray, shape (d^2, d^2)
        ``sum_c G_c (x) G_c``.
    """

    def __init__(self, a: np.ndarray, g: np.ndarray) -> None:
        self.a = a
        self.g = g
        d = a.shape[0]
        if g.shape[0]:
            x = g.reshape(g.shape[0], d * d)
            self.gg = (x.T @ x).reshape(d, d, d, d).transpose(0, 2, 1, 3).reshape(d * d, d * d)
        else:
            self.gg = np.zeros((d * d, d * d))
        self.d = d

    def em_step(self, k: float, h: float) -> np.ndarray:
        """One step of (EM) on ``vec P`` for gain ``k`` and step ``h``."""
        phi = np.eye(self.d) + h * k * self.a
        return np.kron(phi, phi) + h * k * k * self.gg

    def generator(self, k: float) -> np.ndarray:
        """Continuous-time generator ``k (A (+) A) + k^2 sum_c G_c (x) G_c``."""
        eye = np.eye(self.d)
        return k * (np.kron(self.a, eye) + np.kron(eye, self.a)) + k * k * self.gg

    def interval(self, k: float, dt: float, substeps: int | None) -> np.ndarray:
        """Interval operator over ``dt``: ``(EM step)^substeps`` at ``h = dt/substeps``,
        or the exact ``expm(dt * generator)`` for ``substeps=None``."""
        if substeps is None:
            return sla.expm(dt * self.generator(k))
        return np.linalg.matrix_power(self.em_step(k, dt / substeps), int(substeps))


def unit_operators(
    network: Network,
    noise: BoundNoise,
    *,
    channel_weight: np.ndarray | None = None,
    basis: np.ndarray | None = None,
) -> UnitOperators:
    """Build :class:`UnitOperators` for scalar linear noise bound on ``network``.

    Parameters
    ----------
    network : Network
        The full graph (its ``phi`` is the disagreement basis).
    noise : BoundNoise
        Scalar (``kind="scalar"``) noise bound on ``network``.
    channel_weight : ndarray, shape (E,), optional
        Multiplies channel ``e`` (e.g. a 0/1 link-up mask).
    basis : ndarray, shape (N n, (N - 1) n), optional
        Disagreement basis to reuse (``phi (x) I_n`` by default).
    """
    a_full, g_full = unit_matrices(network, noise, channel_weight=channel_weight)
    n = noise.state_dim
    if basis is None:
        basis = np.kron(network.spectrum().phi, np.eye(n))
    eye_n = np.eye(n)
    a = basis.T @ np.kron(a_full, eye_n) @ basis
    g = np.einsum("ip,cij,jq->cpq", basis, np.kron(g_full, eye_n[None])[:, :, :], basis)
    return UnitOperators(a, g)


def unit_matrices(
    network: Network, noise: BoundNoise, *, channel_weight: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Agent-level unit operators ``(A_S, G_{S,c})`` before ``(x) I_n``: (N, N), (C, N, N)."""
    if noise.kind != "scalar":
        raise TypeError(
            f"the open-problem moment operators need scalar linear noise sigma_e x, found "
            f"noise kind {noise.kind!r}"
        )
    big_n = network.num_agents
    w = network.weights if channel_weight is None else network.weights * channel_weight
    r, s = network.receivers, network.senders
    a_full = np.zeros((big_n, big_n))
    np.add.at(a_full, (r, s), w)
    np.add.at(a_full, (r, r), -w)
    g_full = np.zeros((noise.num_brownian, big_n, big_n))
    ws = w * noise.sigma
    np.add.at(g_full, (noise.brownian_index, r, s), ws)
    np.add.at(g_full, (noise.brownian_index, r, r), -ws)
    return a_full, g_full


def spectral_radius(m: Any) -> float:
    """Largest ``|eigenvalue|`` of a square matrix or ``LinearOperator``.

    Small dense matrices use LAPACK's full eigenvalue solver; larger ones (and
    operators) ARPACK for the one eigenvalue of largest modulus (the moment
    maps are positive, so it is their real Perron root), which is far cheaper.
    ARPACK starts from the one fixed vector
    :func:`~consensus_env.exact.reproducible.arpack_start` (seed :data:`ARPACK_SEED`), so
    the result is the same in every run (SciPy's default start draws fresh entropy).
    """
    if isinstance(m, spla.LinearOperator) or np.shape(m)[0] > 128:
        v0 = arpack_start(m.shape[0])
        try:
            vals = spla.eigs(
                m, k=1, which="LM", return_eigenvectors=False, tol=1e-12, ncv=24, v0=v0
            )
            return float(np.max(np.abs(vals)))
        except spla.ArpackNoConvergence:
            if isinstance(m, spla.LinearOperator):
                m = m @ np.eye(m.shape[1])
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(m)))))
