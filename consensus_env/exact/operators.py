"""The operators of the second-moment equations for linear noise ``f_ji(x) = Sigma_ji x``.

Model (section II, protocol (3) with per-agent gains ``K_i``; ``K_i = K`` is
the paper's case)::

    dx = A x dt + sum_c G_c x dw_c,    A = -blkdiag(K_i) (L (x) I_n),
    G_c = sum_{e in c} a_e [e_{i(e)} (e_{j(e)} - e_{i(e)})^T] (x) (K_{i(e)} Sigma_e),

one ``G_c`` per Brownian motion ``c``: per directed channel under
Assumption 2.2 (``coupling="independent"``), per undirected link under
Assumption 4.1 (``coupling="symmetric"``, the two channels of a link share
``w``).  ``A`` and every ``G_c`` annihilate consensus vectors ``1 (x) v``, so
``X = x - 1 (x) avg x(0)`` obeys the same SDE and its second moment
``Q = E[X X^T]`` the linear ODE (Ito)::

    dQ/dt = A Q + Q A^T + sum_c G_c Q G_c^T.                           (M)

In the orthonormal coordinates ``z = U^T X``, ``U = [phi (x) I_n, 1/sqrt(N) (x) I_n]``
(``phi = [phi_2..phi_N]`` of section III), the first ``d = (N-1) n``
components are ``delta_bar`` (``||delta_bar|| = ||delta||``) and the last
``n`` are ``sqrt(N) (avg x(t) - avg x(0))``.  The operators are block lower
triangular: ``delta_bar`` evolves autonomously (Lemma A.3 of the paper,
``d delta_bar = -(Lambda (x) K) delta_bar dt + sum (phi^T B_ij phi (x) K Sigma_ji)
delta_bar dw_ji`` for a common ``K``; also for per-agent gains, which however
move the network average even in the mean).  So ``P = E[delta_bar delta_bar^T]``
obeys (M) with the ``d x d`` blocks, whose generator
``L_P = A_dd (+) A_dd + sum_c G_dd,c (x) G_dd,c`` (Kronecker sum) gives the
exact m.s. stability verdict and decay rate (its spectral abscissa).

The Euler-Maruyama twin at step ``h`` (what :class:`~consensus_env.sim.dynamics.ConsensusSDE`
does, ``X <- X + h A X + sum_c G_c X dW_c``, ``dW_c ~ N(0, h)``) has the exact
second-moment recursion::

    Q <- (I + h A) Q (I + h A)^T + h sum_c G_c Q G_c^T,                (EM)

which is the unbiased oracle for Monte Carlo of the integrator.

:class:`MomentOperators` builds them from a network and a linear noise model: the
drift ``A`` and the ``G_c`` (sparse, dense or matrix-free), the generators of (M)
(row-major ``vec`` and restricted to symmetric matrices) and the one-step and
interval maps of (EM).  :class:`~consensus_env.exact.engine.MomentEngine` answers
the queries (moments, stability, costs) with them.

Size limits
-----------
* Dense (generator matrices, schedules, optimisers, consensus-value error):
  ``(N n)^2 <= DENSE_MOMENT_LIMIT`` (2500, i.e. ``N n <= 50``).
* Matrix-free (``expm_multiply`` / ``eigs`` on a ``LinearOperator`` acting on
  the ``(N n) x (N n)`` matrix ``Q``): E||delta(t)||^2, the decay rate and the
  EM recursion up to ``(N n)^2 <= MATRIX_FREE_MOMENT_LIMIT`` (4e6, ``N n <= 2000``).
Past a limit a :class:`ValueError` names it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from consensus_env.constants import DENSE_MOMENT_LIMIT, MATRIX_FREE_MOMENT_LIMIT
from consensus_env.model.gains import agent_gain_matrices
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel

#: Memory kept by one engine for interval operators of recursion (EM) (bytes).
INTERVAL_CACHE_BYTES = 64 * 2**20

__all__ = ["INTERVAL_CACHE_BYTES", "MomentOperators", "em_interval_matrix", "kron_generator"]


def em_interval_matrix(
    d: np.ndarray, left: np.ndarray, right: np.ndarray, both: np.ndarray, substeps: int
) -> np.ndarray:
    """``substeps`` steps of ``vec Q -> (I + r_1 o left + r_2 o right + (r_1 r_2) o both) vec Q``.

    ``d`` is the gain of each state coordinate (``k_i`` repeated ``n`` times);
    ``r_1``, ``r_2`` the gain of the row and of the column index of ``Q``
    (row scalings of the gain-free one-step parts, see
    :meth:`MomentOperators.em_unit_operators`).
    """
    d_full = d.size
    r1 = np.repeat(d, d_full)  # k of the row index of Q
    r2 = np.tile(d, d_full)  # k of the column index of Q
    step = r1[:, None] * left + r2[:, None] * right + (r1 * r2)[:, None] * both
    step[np.diag_indices_from(step)] += 1.0
    return np.linalg.matrix_power(step, int(substeps))


def kron_generator(a: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Row-major vec generator ``A (x) I + I (x) A + sum_c G_c (x) G_c``."""
    d = a.shape[0]
    eye = np.eye(d)
    out = np.kron(a, eye) + np.kron(eye, a)
    if g.shape[0]:
        x = g.reshape(g.shape[0], d * d)  # [c, (p, r)]
        gg = (x.T @ x).reshape(d, d, d, d)  # [p, r, q, s] = sum_c G[p,r] G[q,s]
        out += gg.transpose(0, 2, 1, 3).reshape(d * d, d * d)
    return out


class MomentOperators:
    """The operators of equations (M) and (EM) on one network and linear noise.

    ``A = -blkdiag(K_i) (L (x) I_n)`` and ``G_c`` for the gains ``K_i`` of a call;
    the gain-free graph operators are built once and kept (module docstring).

    Parameters
    ----------
    network : Network
        Communication graph.
    noise : NoiseModel or BoundNoise
        A *linear* intensity model (scalar or matrix ``Sigma_ji``), either coupling.
    state_dim : int
        ``n``.

    Raises
    ------
    TypeError
        For a nonlinear intensity function (the moment equation (M) is closed
        only for linear ``f_ji``).
    ValueError
        Past :data:`~consensus_env.constants.MATRIX_FREE_MOMENT_LIMIT`.
    """

    def __init__(
        self, network: Network, noise: NoiseModel | BoundNoise, state_dim: int = 1
    ) -> None:
        if not isinstance(network, Network):
            raise TypeError(f"network must be a Network, found {type(network).__name__}")
        bound = noise.bind(network, state_dim) if isinstance(noise, NoiseModel) else noise
        if not isinstance(bound, BoundNoise):
            raise TypeError(f"noise must be a NoiseModel or BoundNoise, found {type(noise)}")
        if not bound.is_linear:
            raise TypeError(
                "exact second moments need linear noise f_ji(x) = Sigma_ji x (Section IV, "
                "Theorem 4.1); found a nonlinear intensity function"
            )
        if bound.state_dim != state_dim or bound.num_channels != network.num_channels:
            raise ValueError("noise was bound for another network or state_dim")
        self.network = network
        self.noise = bound
        self.n = int(state_dim)
        self.N = network.num_agents
        self.D = self.N * self.n
        self.d = (self.N - 1) * self.n
        if self.D**2 > MATRIX_FREE_MOMENT_LIMIT:
            raise ValueError(
                f"(N n)^2 = {self.D**2} exceeds MATRIX_FREE_MOMENT_LIMIT = "
                f"{MATRIX_FREE_MOMENT_LIMIT} of the second-moment engine"
            )
        self.sigmas = bound.linear_matrices()  # (E, n, n)
        self.dense = self.D**2 <= DENSE_MOMENT_LIMIT
        self._lap = network.laplacian(sparse=True)
        self._cache: dict[Any, Any] = {}  # per-gain generators (bounded) and U
        # Gain-free graph operators, built on first use and kept for the engine's life.
        self._ops: dict[Any, Any] = {}
        # Interval operators of recursion (EM) per (gains, h, substeps), least recent first.
        self._intervals: dict[Any, np.ndarray] = {}
        self._interval_bytes = 0
        # Pairs of channels sharing a Brownian motion (e, e'), including e = e'.
        bidx = bound.brownian_index
        pe, pf = [], []
        for c in range(bound.num_brownian):
            members = np.flatnonzero(bidx == c)
            for e in members:
                for f in members:
                    pe.append(e)
                    pf.append(f)
        self._pe = np.asarray(pe, dtype=np.int64)
        self._pf = np.asarray(pf, dtype=np.int64)

    # ------------------------------------------------------------ operators
    @property
    def basis(self) -> np.ndarray:
        """``U = [phi (x) I_n, 1/sqrt(N) (x) I_n]``, shape (Nn, Nn) (dense regime)."""
        if "U" not in self._cache:
            self._require_dense("the disagreement basis")
            phi = self.network.spectrum().phi
            ones = np.full((self.N, 1), 1.0 / np.sqrt(self.N))
            self._cache["U"] = np.kron(np.hstack([phi, ones]), np.eye(self.n))
        return self._cache["U"]

    def _require_dense(self, what: str) -> None:
        if not self.dense:
            raise ValueError(
                f"{what} uses dense generators, limited to (N n)^2 <= DENSE_MOMENT_LIMIT = "
                f"{DENSE_MOMENT_LIMIT}; found (N n)^2 = {self.D**2}"
            )

    def gains(self, gain: Any = None, gain_matrix: Any = None) -> np.ndarray:
        """Per-agent gain matrices ``K_i`` (N, n, n); see
        :func:`consensus_env.model.gains.agent_gain_matrices`."""
        return agent_gain_matrices(self.N, self.n, gain, gain_matrix)

    def _graph_op(self, name: str) -> Any:
        """Gain-free operators of the graph, built once per engine.

        ``"lap_n"``: ``L (x) I_n`` (csr); ``"kb"``: the csr pattern
        ``(indices, indptr)`` of ``blkdiag(K_i)``; ``"scatter"``: the index
        arrays ``(c, i, j)`` placing each channel's ``M_e`` in ``G_c``;
        ``"vech"``: row and column indices turning the row-major ``d^2 x d^2``
        generator into its action on symmetric matrices (upper triangle);
        ``"vech_full"``: the same for the full-state ``(Nn)^2 x (Nn)^2`` maps;
        ``"z_unit"``: :meth:`z_operators` at ``K_i = I_n``; ``"vech_unit"``: the
        drift and noise parts of :meth:`symmetric_generator` at ``K_i = I_n``.
        """
        if name not in self._ops:
            big_n, n = self.N, self.n
            if name == "lap_n":
                op: Any = sp.kron(self._lap, sp.eye(n), format="csr")
            elif name == "kb":
                rows = np.arange(big_n * n)
                indices = ((rows // n) * n)[:, None] + np.arange(n)[None, :]
                op = (indices.ravel().astype(np.int32), (np.arange(big_n * n + 1) * n))
            elif name == "scatter":
                net = self.network
                op = (self.noise.brownian_index, net.receivers, net.senders)
            elif name in ("vech", "vech_full"):
                d = self.d if name == "vech" else self.D
                p, r = np.triu_indices(d)
                rows = p * d + r
                op = (rows, rows, r * d + p, (p != r).astype(np.float64), (p, r))
            elif name == "z_unit":
                unit = np.broadcast_to(np.eye(n), (big_n, n, n))
                op = self.z_operators(unit)
            elif name == "vech_unit":
                d = self.d
                a1z, g1z = self._graph_op("z_unit")
                op = (
                    self._vech(kron_generator(a1z[:d, :d], g1z[:0, :d, :d])),
                    self._vech(kron_generator(np.zeros((d, d)), g1z[:, :d, :d])),
                )
            else:  # pragma: no cover - internal names only
                raise KeyError(name)
            self._ops[name] = op
        return self._ops[name]

    def drift_matrix(self, kmat: np.ndarray) -> sp.csr_matrix:
        """Full-state drift ``A = -blkdiag(K_i) (L (x) I_n)`` (sparse, (Nn, Nn))."""
        indices, indptr = self._graph_op("kb")
        dim = self.D
        data = np.array(kmat, dtype=np.float64).reshape(-1)  # a copy: pruned in place
        kb = sp.csr_matrix((data, indices.copy(), indptr.copy()), shape=(dim, dim))
        kb.eliminate_zeros()  # the pattern of sp.block_diag(K_i), which drops zeros
        return -(kb @ self._graph_op("lap_n")).tocsr()

    def channel_gains(self, kmat: np.ndarray) -> np.ndarray:
        """``M_e = a_e K_{i(e)} Sigma_e`` of each channel, shape (E, n, n)."""
        net = self.network
        return net.weights[:, None, None] * np.matmul(kmat[net.receivers], self.sigmas)

    def noise_action(self, q: np.ndarray, kmat: np.ndarray) -> np.ndarray:
        """``sum_c G_c Q G_c^T`` for a full-state ``Q`` (Nn, Nn), matrix-free.

        ``G_c Q G_c^T`` has block ``(i(e), i(e'))`` equal to
        ``M_e E[r_e r_e'^T] M_e'^T`` for channels ``e, e'`` on Brownian ``c``,
        with ``E[r_e r_f^T] = Q_{j j'} - Q_{j i'} - Q_{i j'} + Q_{i i'}``.
        """
        net, n, big_n = self.network, self.n, self.N
        m = self.channel_gains(kmat)
        q4 = q.reshape(big_n, n, big_n, n)
        r, s = net.receivers, net.senders
        pe, pf = self._pe, self._pf
        rel = q4[s[pe], :, s[pf], :] - q4[s[pe], :, r[pf], :]
        rel -= q4[r[pe], :, s[pf], :]
        rel += q4[r[pe], :, r[pf], :]
        blocks = np.matmul(np.matmul(m[pe], rel), m[pf].transpose(0, 2, 1))
        out = np.zeros((big_n, big_n, n, n))
        np.add.at(out, (r[pe], r[pf]), blocks)
        return out.transpose(0, 2, 1, 3).reshape(self.D, self.D)

    def diffusion_tensor(self, kmat: np.ndarray) -> np.ndarray:
        """Dense full-state ``G_c``, shape (C, Nn, Nn) (dense regime only)."""
        self._require_dense("the dense diffusion tensor")
        n = self.n
        m = self.channel_gains(kmat)
        g = np.zeros((self.noise.num_brownian, self.N, n, self.N, n))
        c, r, s = self._graph_op("scatter")
        # Channel e = (i <- j) adds M_e at block (i, j) and -M_e at (i, i) of G_c(e);
        # no two channels of one Brownian motion share a block, so the order is moot.
        np.add.at(g, (c, r, slice(None), s), m)
        np.add.at(g, (c, r, slice(None), r), -m)
        return g.reshape(-1, self.D, self.D)

    def z_operators(self, kmat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(U^T A U, U^T G_c U)`` in the coordinates ``z = (delta_bar, sqrt(N) avg)``."""
        u = self.basis
        a = u.T @ self.drift_matrix(kmat).toarray() @ u
        g = np.einsum("ip,cij,jq->cpq", u, self.diffusion_tensor(kmat), u, optimize=True)
        return a, g

    def _key(self, kmat: np.ndarray, what: str) -> tuple:
        return (what, kmat.tobytes())

    def generator(self, kmat: np.ndarray, block: str = "dd") -> np.ndarray:
        """Dense generator of (M) in row-major vec form.

        Parameters
        ----------
        kmat : ndarray (N, n, n)
            Gains.
        block : {"dd", "z"}
            ``"dd"``: of ``P = E[delta_bar delta_bar^T]`` (``d^2 x d^2``);
            ``"z"``: of the full ``E[z z^T]`` (``(Nn)^2 x (Nn)^2``).
        """
        key = self._key(kmat, "gen" + block)
        if key not in self._cache:
            a, g = self.z_operators(kmat)
            if block == "dd":
                d = self.d
                a, g = a[:d, :d], g[:, :d, :d]
            if len(self._cache) > 64:
                self._cache = {k: v for k, v in self._cache.items() if k == "U"}
            self._cache[key] = kron_generator(a, g)
        return self._cache[key]

    # --------------------------------------------------------- EM operators
    def em_unit_operators(
        self, h: float, symmetric: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gain-free parts of one step of recursion (EM) on ``vec(Q)`` (row-major).

        ``(h A_1 (x) I, h I (x) A_1, h^2 A_1 (x) A_1 + h sum_c G_1,c (x) G_1,c)``
        at unit gains: the one-step map of per-agent gains ``k`` is
        ``I + r_1 o left + r_2 o right + (r_1 r_2) o both`` (row scalings by the
        gain of the row and of the column index of ``Q``, see
        :meth:`em_interval_operator`).  Built once per ``h`` (dense regime).

        With ``symmetric``, each restricted to symmetric ``Q``: rows and
        columns indexed by ``Q_ab``, ``a <= b`` (``np.triu_indices`` order), as
        in :meth:`symmetric_generator` (the row scalings then use the rows kept).
        """
        self._require_dense("the one-step operators of recursion (EM)")
        if symmetric:
            key = ("unit-ops-sym", float(h))
            if key not in self._ops:
                rows, cols, cols_t, off, _ = self._graph_op("vech_full")
                self._ops[key] = tuple(
                    m[rows][:, cols] + m[rows][:, cols_t] * off for m in self.em_unit_operators(h)
                )
            return self._ops[key]
        d_full = self.D
        key = ("unit-ops", float(h))
        if key not in self._ops:
            eye_n = np.eye(self.n)
            unit = np.broadcast_to(eye_n, (self.N, self.n, self.n))
            a1 = self.drift_matrix(unit).toarray()
            noise = np.empty((d_full * d_full, d_full * d_full))
            basis = np.zeros((d_full, d_full))
            for idx in range(d_full * d_full):
                basis.flat[idx] = 1.0
                noise[:, idx] = self.noise_action(basis, unit).ravel()
                basis.flat[idx] = 0.0
            eye = np.eye(d_full)
            self._ops[key] = (
                h * np.kron(a1, eye),  # rows scaled by k_(row of Q)
                h * np.kron(eye, a1),  # rows scaled by k_(column of Q)
                h * h * np.kron(a1, a1) + h * noise,  # rows scaled by both
            )
        return self._ops[key]

    def em_interval_operator(self, agent_gains: Any, h: float, substeps: int) -> np.ndarray:
        """``substeps`` steps of recursion (EM) as one matrix on ``vec(Q)`` (row-major).

        For scalar per-agent gains ``K_i = k_i I_n`` the one-step map is
        ``vec(Q) -> [Phi (x) Phi + h sum_c G_c (x) G_c] vec(Q)`` with
        ``Phi = I + h D A_1`` and ``G_c = D G_{1,c}``, where ``D = diag(k) (x) I_n``
        and ``A_1``, ``G_{1,c}`` are the unit-gain operators.  Every term is a
        row scaling of a gain-free matrix, so the operator is assembled in
        ``O((Nn)^4)`` without touching the channels, then raised to the
        ``substeps``-th power.  Dense: needs ``(N n)^2 <= DENSE_MOMENT_LIMIT``.

        The unit-gain operators are built once per ``h``; the interval
        operators are kept (read-only, least recently used dropped past
        :data:`INTERVAL_CACHE_BYTES`), so an optimiser that revisits a gain
        (a finite-difference gradient perturbs one schedule segment at a time)
        gets it back instead of rebuilding it.

        Parameters
        ----------
        agent_gains : float or array_like, shape (N,)
            ``k`` (common) or ``k_i``.
        h : float
            Euler-Maruyama step.
        substeps : int
            Steps in the interval.

        Returns
        -------
        ndarray, shape ((N n)^2, (N n)^2)
        """
        self._require_dense("the interval operator of recursion (EM)")
        k = np.broadcast_to(np.asarray(agent_gains, dtype=np.float64), (self.N,))
        ikey = (k.tobytes(), float(h), int(substeps))
        cached = self._intervals.pop(ikey, None)
        if cached is not None:
            self._intervals[ikey] = cached  # most recent last
            return cached
        left, right, both = self.em_unit_operators(h)
        out = em_interval_matrix(np.repeat(k, self.n), left, right, both, substeps)
        out.setflags(write=False)
        self._intervals[ikey] = out
        self._interval_bytes += out.nbytes
        while self._interval_bytes > INTERVAL_CACHE_BYTES and len(self._intervals) > 1:
            old = self._intervals.pop(next(iter(self._intervals)))
            self._interval_bytes -= old.nbytes
        return out

    # ----------------------------------------------------------- matrix-free
    def _linear_operator(self, kmat: np.ndarray, project: bool) -> spla.LinearOperator:
        """Matrix-free generator of (M) on full-state ``Q`` (vec, row-major)."""
        a = self.drift_matrix(kmat)
        at = a.T.tocsr()
        dim = self.D
        n = self.n

        def proj(q: np.ndarray) -> np.ndarray:
            # (Pi (x) I) Q (Pi (x) I): remove agent means on both sides.
            q4 = q.reshape(self.N, n, self.N, n)
            q4 = q4 - q4.mean(axis=0, keepdims=True)
            q4 = q4 - q4.mean(axis=2, keepdims=True)
            return q4.reshape(dim, dim)

        def mv(v: np.ndarray) -> np.ndarray:
            q = np.asarray(v, dtype=np.float64).reshape(dim, dim)
            qp = proj(q) if project else q
            out = a @ qp + (a @ qp.T).T + self.noise_action(qp, kmat)
            if project:
                out = proj(out) - 10.0 * self._shift * (q - qp)
            return out.reshape(-1)

        def rmv(v: np.ndarray) -> np.ndarray:
            # Adjoint: Q -> A^T Q + Q A + sum G^T Q G (only used by norm estimates;
            # computed by brute force through the dense transpose of the action).
            q = np.asarray(v, dtype=np.float64).reshape(dim, dim)
            out = at @ q + (at @ q.T).T
            out += self._noise_adjoint(q, kmat)
            return out.reshape(-1)

        self._shift = float(np.abs(a).sum(axis=1).max()) + 1.0
        return spla.LinearOperator((dim * dim, dim * dim), matvec=mv, rmatvec=rmv, dtype=float)

    def _noise_adjoint(self, q: np.ndarray, kmat: np.ndarray) -> np.ndarray:
        """``sum_c G_c^T Q G_c`` matrix-free (adjoint of :meth:`noise_action`)."""
        net, n, big_n = self.network, self.n, self.N
        m = self.channel_gains(kmat)
        q4 = q.reshape(big_n, n, big_n, n)
        r, s = net.receivers, net.senders
        pe, pf = self._pe, self._pf
        core = np.matmul(np.matmul(m[pe].transpose(0, 2, 1), q4[r[pe], :, r[pf], :]), m[pf])
        out = np.zeros((big_n, big_n, n, n))
        np.add.at(out, (s[pe], s[pf]), core)
        np.add.at(out, (s[pe], r[pf]), -core)
        np.add.at(out, (r[pe], s[pf]), -core)
        np.add.at(out, (r[pe], r[pf]), core)
        return out.transpose(0, 2, 1, 3).reshape(self.D, self.D)

    # ------------------------------------------------------- symmetric form
    def symmetric_generator(self, kmat: np.ndarray) -> np.ndarray:
        """The ``P`` generator ``L_P`` acting on symmetric ``P`` (``vech`` form).

        ``L_P(P) = A_dd P + P A_dd^T + sum_c G_dd,c P G_dd,c^T`` maps symmetric
        matrices to symmetric ones; in the coordinates ``P_pr``, ``p <= r``
        (``np.triu_indices`` order) it is the ``m x m`` matrix, ``m = d (d+1)/2``,
        ``S[(p,r), (q,s)] = G[(p,r), (q,s)] + [q != s] G[(p,r), (s,q)]`` of the
        row-major ``d^2 x d^2`` generator ``G`` (:meth:`generator`).  Its
        spectrum is that of ``L_P`` on symmetric matrices, which holds the
        spectral abscissa: ``L_P`` is resolvent positive, so its abscissa is an
        eigenvalue with a positive semidefinite eigenvector (Krein-Rutman).
        """
        kmat = np.asarray(kmat, dtype=np.float64)
        s1, s2 = self._graph_op("vech_unit")
        k = kmat[0, 0, 0]
        if np.all(kmat == k * np.eye(self.n)):  # K_i = k I_n: A = k A_1, G_c = k G_1,c
            return k * s1 + (k * k) * s2
        # K_i general: A = blkdiag(K_i) A_1 and G_c = blkdiag(K_i) G_1,c (the rows of
        # agent i carry K_i), so in z coordinates A_z = K_z A_1z, G_z = K_z G_1z.
        a1z, g1z = self._graph_op("z_unit")
        u = self.basis
        big_n, n = self.N, self.n
        kb = np.zeros((big_n, n, big_n, n))
        kb[np.arange(big_n), :, np.arange(big_n), :] = kmat
        kz = u.T @ kb.reshape(self.D, self.D) @ u
        d = self.d
        return self._vech(kron_generator((kz @ a1z)[:d, :d], np.matmul(kz, g1z)[:, :d, :d]))

    def _vech(self, gen: np.ndarray) -> np.ndarray:
        """Restriction of a row-major ``d^2 x d^2`` generator to symmetric matrices."""
        rows, cols, cols_t, off, _ = self._graph_op("vech")
        gen = gen[rows]
        return gen[:, cols] + gen[:, cols_t] * off
