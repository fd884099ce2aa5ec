"""Exact second moments of the closed loop for linear noise ``f_ji(x) = Sigma_ji x``.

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

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from consensus_env.constants import DENSE_MOMENT_LIMIT, MATRIX_FREE_MOMENT_LIMIT
from consensus_env.exact.results import EMMoments, MSStability
from consensus_env.model.gains import agent_gain_matrices
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel

#: Memory kept by one engine for interval operators of recursion (EM) (bytes).
INTERVAL_CACHE_BYTES = 64 * 2**20

#: Schedule costs one engine remembers (:meth:`MomentEngine.schedule_cost`).
SCHEDULE_COST_MEMORY = 4096

__all__ = ["INTERVAL_CACHE_BYTES", "MomentEngine", "cached_engine", "em_interval_matrix"]


def em_interval_matrix(
    d: np.ndarray, left: np.ndarray, right: np.ndarray, both: np.ndarray, substeps: int
) -> np.ndarray:
    """``substeps`` steps of ``vec Q -> (I + r_1 o left + r_2 o right + (r_1 r_2) o both) vec Q``.

    ``d`` is the gain of each state coordinate (``k_i`` repeated ``n`` times);
    ``r_1``, ``r_2`` the gain of the row and of the column index of ``Q``
    (row scalings of the gain-free one-step parts, see
    :meth:`MomentEngine.em_unit_operators`).
    """
    d_full = d.size
    r1 = np.repeat(d, d_full)  # k of the row index of Q
    r2 = np.tile(d, d_full)  # k of the column index of Q
    step = r1[:, None] * left + r2[:, None] * right + (r1 * r2)[:, None] * both
    step[np.diag_indices_from(step)] += 1.0
    return np.linalg.matrix_power(step, int(substeps))


def _kron_gen(a: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Row-major vec generator ``A (x) I + I (x) A + sum_c G_c (x) G_c``."""
    d = a.shape[0]
    eye = np.eye(d)
    out = np.kron(a, eye) + np.kron(eye, a)
    if g.shape[0]:
        x = g.reshape(g.shape[0], d * d)  # [c, (p, r)]
        gg = (x.T @ x).reshape(d, d, d, d)  # [p, r, q, s] = sum_c G[p,r] G[q,s]
        out += gg.transpose(0, 2, 1, 3).reshape(d * d, d * d)
    return out


class MomentEngine:
    """Exact second moments of the closed loop (module docstring, (M) and (EM)).

    Parameters
    ----------
    network : Network
        Communication graph (connected for rates and consensus-value errors).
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
        # Schedule costs of the standard initial law, per (gains, durations, weights).
        self._costs: dict[tuple, float] = {}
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
                    self._vech(_kron_gen(a1z[:d, :d], g1z[:0, :d, :d])),
                    self._vech(_kron_gen(np.zeros((d, d)), g1z[:, :d, :d])),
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
            self._cache[key] = _kron_gen(a, g)
        return self._cache[key]

    # ------------------------------------------------------ initial moments
    def initial_moment(self, x0: Any = None) -> np.ndarray:
        """Full-state ``Q(0) = E[X X^T]`` with ``X = x(0) - 1 (x) avg x(0)``.

        ``x0`` is an (N, n) state, a batch (B, N, n) (the empirical moment, so a
        Monte Carlo run with given initial states is compared conditionally), or
        ``None`` for i.i.d. standard normal states (``Q(0) = (I - J) (x) I_n``),
        the default of :func:`~consensus_env.sim.dynamics.simulate`.
        """
        big_n, n = self.N, self.n
        if x0 is None:
            proj = np.eye(big_n) - np.full((big_n, big_n), 1.0 / big_n)
            return np.kron(proj, np.eye(n))
        x = np.asarray(x0, dtype=np.float64)
        if x.shape == (big_n, n):
            x = x[None]
        if x.ndim != 3 or x.shape[1:] != (big_n, n):
            raise ValueError(
                f"x0 must have shape (N, n) = ({big_n}, {n}) or (B, N, n), found {x.shape}"
            )
        xc = (x - x.mean(axis=1, keepdims=True)).reshape(x.shape[0], self.D)
        return xc.T @ xc / x.shape[0]

    # ---------------------------------------------------------- EM recursion
    def em_moments(self, kmat: np.ndarray, x0: Any, h: float, steps: int) -> EMMoments:
        """Exact moments of the Euler-Maruyama chain, recursion (EM), any size."""
        moments, _ = self.em_propagate(kmat, self.initial_moment(x0), h, steps)
        return moments

    def em_propagate(
        self, kmat: np.ndarray, q: np.ndarray, h: float, steps: int
    ) -> tuple[EMMoments, np.ndarray]:
        """Run recursion (EM) ``steps`` times from the full-state moment ``q``.

        ``Q <- Phi Q Phi^T + h sum_c G_c Q G_c^T`` with ``Phi = I + h A``; the
        returned final ``Q`` lets piecewise-constant gain schedules chain
        segments exactly (see :meth:`initial_moment` for what ``Q`` is).
        """
        if not (h > 0 and np.isfinite(h)):
            raise ValueError(f"h must be finite and > 0, found {h}")
        a = self.drift_matrix(kmat)
        phi = (sp.eye(self.D, format="csr") + h * a).tocsr()
        big_n = self.N
        msd = np.empty(steps + 1)
        drift = np.empty(steps + 1)
        for k in range(steps + 1):
            q4 = q.reshape(big_n, self.n, big_n, self.n)
            blk = np.einsum("iaja->ij", q4)  # sum_a Q[(i,a),(j,a)]
            drift[k] = blk.sum() / big_n**2
            msd[k] = np.trace(blk) - blk.sum() / big_n
            if k == steps:
                break
            aq = phi @ q
            q = (phi @ aq.T).T + h * self.noise_action(q, kmat)
            q = 0.5 * (q + q.T)
        return EMMoments(times=h * np.arange(steps + 1), msd=msd, drift_ms=drift), q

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

    def readouts(self) -> tuple[np.ndarray, np.ndarray]:
        """Row-major ``vec`` weights ``w`` with ``E||delta||^2 = w_msd . vec(Q)`` and
        ``E||avg x - avg x(0)||^2 = w_drift . vec(Q)`` (see :meth:`em_propagate`)."""
        big_n = self.N
        proj = np.eye(big_n) - np.full((big_n, big_n), 1.0 / big_n)
        mean = np.full((big_n, big_n), 1.0 / big_n**2)
        eye_n = np.eye(self.n)
        return np.kron(proj, eye_n).ravel(), np.kron(mean, eye_n).ravel()

    # ------------------------------------------------------- continuous time
    def initial_z_moment(self, x0: Any = None) -> np.ndarray:
        """``E[z(0) z(0)^T]`` in the orthonormal coordinates ``z = U^T X`` (D, D).

        The first ``d`` rows/columns are ``P(0) = E[delta_bar delta_bar^T]``, the
        last ``n`` the (zero) drift of the average; ``x0`` as for
        :meth:`initial_moment`.
        """
        u = self.basis
        return u.T @ self.initial_moment(x0) @ u

    def integrated_disagreement(self, kmat: np.ndarray, x0: Any = None) -> float:
        """Exact ``int_0^inf E||delta(t)||^2 dt = tr S``, ``S = -L_P^{-1} P(0)`` (dense).

        Finite only for an m.s. stable loop (check :meth:`stability` first).
        """
        d = self.d
        p0 = self.initial_z_moment(x0)[:d, :d].reshape(-1)
        s = np.linalg.solve(self.generator(kmat, "dd"), -p0)
        return float(np.eye(d).reshape(-1) @ s)

    def msd(self, kmat: np.ndarray, times: Any, x0: Any = None) -> np.ndarray:
        """Exact ``E||delta(t)||^2`` at ``times`` (solution of (M))."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if np.any(t < 0):
            raise ValueError("times must be >= 0")
        # The dense route pays for building the generator (C d^4 flops) once and is
        # then cheap; for a one-off evaluation of a larger system the matrix-free
        # route is faster.
        if self.dense and (self.D <= 20 or self._key(kmat, "gendd") in self._cache):
            d = self.d
            p0 = self.initial_z_moment(x0)[:d, :d].reshape(-1)
            gen = self.generator(kmat, "dd")
            w = np.eye(d).reshape(-1)
            order = np.argsort(t)
            out = np.empty_like(t)
            prev, vec = 0.0, p0
            for idx in order:
                vec = spla.expm_multiply(gen * (t[idx] - prev), vec) if t[idx] > prev else vec
                prev = t[idx]
                out[idx] = w @ vec
            return out
        return self.msd_matrix_free(kmat, t, x0)

    def second_moment(self, kmat: np.ndarray, times: Any, x0: Any = None) -> np.ndarray:
        """Exact full-state ``E[(x(t) - 1 (x) avg x(0)) (x(t) - 1 (x) avg x(0))^T]``.

        Shape (T, N n, N n), agent-major (index ``i n + a``).  This is what
        per-agent-gain users need: it holds the disagreement, the drift of the
        average (not preserved by per-agent gains) and their correlation.
        Dense regime only.
        """
        self._require_dense("the full second moment")
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if np.any(t < 0):
            raise ValueError("times must be >= 0")
        u = self.basis
        gen = self.generator(kmat, "z")
        vec0 = self.initial_z_moment(x0).reshape(-1)
        out = np.empty((t.size, self.D, self.D))
        for i, ti in enumerate(t):
            zz = (
                spla.expm_multiply(gen * ti, vec0).reshape(self.D, self.D)
                if ti > 0
                else (vec0.reshape(self.D, self.D))
            )
            out[i] = u @ zz @ u.T
        return out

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

    def msd_expm(self, kmat: np.ndarray, horizon: float, x0: Any = None) -> float:
        """``E||delta(T)||^2`` through ``scipy.linalg.expm`` of the dense ``P`` generator.

        An independent second route to :meth:`msd` (dense regime), for cross-checks.
        """
        import scipy.linalg as sla

        d = self.d
        p0 = self.initial_z_moment(x0)[:d, :d].reshape(-1)
        return float(np.eye(d).reshape(-1) @ sla.expm(self.generator(kmat, "dd") * horizon) @ p0)

    def msd_matrix_free(self, kmat: np.ndarray, times: Any, x0: Any = None) -> np.ndarray:
        """``E||delta(t)||^2`` at ``times`` by ``expm_multiply`` of the matrix-free
        full-state operator (structured noise action), whatever the size regime.

        The route :meth:`msd` takes for large systems; for small ones an
        independent check of the dense route.
        """
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if np.any(t < 0):
            raise ValueError("times must be >= 0")
        op = self._linear_operator(kmat, project=False)
        q0 = self.initial_moment(x0).reshape(-1)
        order = np.argsort(t)
        out = np.empty_like(t)
        prev, vec = 0.0, q0
        tr = float(2 * self.D * self.drift_matrix(kmat).diagonal().sum())
        big_n, n = self.N, self.n
        for idx in order:
            if t[idx] > prev:
                vec = spla.expm_multiply((t[idx] - prev) * op, vec, traceA=(t[idx] - prev) * tr)
            prev = t[idx]
            q4 = vec.reshape(big_n, n, big_n, n)
            blk = np.einsum("iaja->ij", q4)
            out[idx] = np.trace(blk) - blk.sum() / big_n
        return out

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
        return self._vech(_kron_gen((kz @ a1z)[:d, :d], np.matmul(kz, g1z)[:, :d, :d]))

    def _vech(self, gen: np.ndarray) -> np.ndarray:
        """Restriction of a row-major ``d^2 x d^2`` generator to symmetric matrices."""
        rows, cols, cols_t, off, _ = self._graph_op("vech")
        gen = gen[rows]
        return gen[:, cols] + gen[:, cols_t] * off

    def _vech_abscissa(self, kmat: np.ndarray) -> float:
        return float(np.linalg.eigvals(self.symmetric_generator(kmat)).real.max())

    def _lyapunov_verdict(self, kmat: np.ndarray) -> bool | None:
        """The m.s. verdict from the solution of ``L_P(P) = -I`` (no eigenvalues).

        ``L_P`` is resolvent positive, so (Schneider; Damm, *Rational Matrix
        Equations in Stochastic Control*, Thm 3.2.10) ``L_P`` is stable iff
        there is ``X >= 0`` with ``L_P(X) < 0``.  With ``P`` the computed
        solution and ``R = L_P(P) + I`` its residual, ``||R|| < 1`` gives:

        * if ``L_P`` is stable, ``P >= (1 - ||R||) (-L_P^{-1}(I)) > 0``
          (``-L_P^{-1}`` is a positive map), so a ``P`` that is not positive
          definite (Cholesky fails) proves instability;
        * if ``P > 0``, ``L_P(P) = -I + R < 0`` proves stability, and a Perron
          left eigenvector ``W >= 0`` gives ``-alpha >= (1 - ||R||) / lambda_max(P)
          >= 1 / (2 tr P)``.

        ``None`` (undecided) when the solve fails, ``||R||_F >= 1/2``, or
        ``tr P`` or ``max |P|`` exceeds ``1e8`` -- the abscissa is then within
        about ``1e-8`` of the eigenvalue test's tolerance band, or the numbers
        are not trustworthy -- so that :meth:`stability` falls back to the
        eigenvalues and its verdict is always that of the eigenvalue test
        (``alpha < -1e-10 max(1, |alpha|)``).
        """
        d = self.d
        off, upper = self._graph_op("vech")[3:]
        sym = self.symmetric_generator(kmat)
        rhs = off - 1.0  # vech(-I)
        try:
            x = np.linalg.solve(sym, rhs)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e8:
            return None
        residual = sym @ x - rhs  # vech(L_P(P) + I)
        if np.sum(residual**2 * (1.0 + off)) >= 0.25:  # ||R||_F^2 of the full matrix
            return None
        p = np.zeros((d, d))
        p[upper] = x
        p[upper[::-1]] = x
        try:
            np.linalg.cholesky(p)
        except np.linalg.LinAlgError:
            return False
        return True if np.trace(p) < 1e8 else None

    def stability(self, kmat: np.ndarray) -> MSStability:
        """Exact m.s. verdict: spectral abscissa ``alpha`` of the ``P`` generator.

        ``stable`` is ``alpha < -1e-10 max(1, |alpha|)``.  In the dense regime
        the verdict comes from the Lyapunov-type equation ``L_P(P) = -I``
        (:meth:`_lyapunov_verdict`: one ``m x m`` solve, ``m = d (d+1)/2``,
        and a Cholesky factorisation), and the abscissa is computed on first
        access from the eigenvalues of :meth:`symmetric_generator`; near the
        threshold (``|alpha|`` below about ``1e-8``) the verdict is that of
        the eigenvalues of the full ``d^2 x d^2`` generator.  Past the dense
        limit: ``eigs`` on the matrix-free operator.
        """
        if self.dense:
            verdict = self._lyapunov_verdict(kmat)
            if verdict is not None:
                kcopy = np.array(kmat, dtype=np.float64)
                return MSStability(stable=verdict, compute=lambda: self._vech_abscissa(kcopy))
            ev = np.linalg.eigvals(self.generator(kmat, "dd"))
            alpha = float(ev.real.max())
        else:
            op = self._linear_operator(kmat, project=True)
            ev = spla.eigs(op, k=2, which="LR", return_eigenvectors=False, tol=1e-10)
            alpha = float(ev.real.max())
        tol = 1e-10 * max(1.0, abs(alpha))
        return MSStability(stable=alpha < -tol, abscissa=alpha, rate=-alpha)

    def consensus_value_error(self, kmat: np.ndarray, x0: Any = None) -> float:
        """Exact ``E||x* - avg x(0)||^2 = lim E||avg x(t) - avg x(0)||^2``.

        With ``y = sqrt(N)(avg - avg0)``, ``S = int_0^inf P dt = -L_P^{-1} P(0)``,
        ``S_dy = -A_dd^{-1}(S A_yd^T + sum_c G_dd S G_yd^T)`` and
        ``E y y^T(inf) = A_yd S_dy + S_dy^T A_yd^T + sum_c G_yd S G_yd^T``
        (``A_yd = 0`` for a common gain: the average is then a martingale).

        Raises
        ------
        ValueError
            If the loop is not m.s. stable (the error is then infinite).
        """
        st = self.stability(kmat)
        if not st.stable:
            raise ValueError(
                f"the closed loop is not mean-square stable (abscissa {st.abscissa:.4g}); "
                "the consensus-value error is infinite"
            )
        d = self.d
        a, g = self.z_operators(kmat)
        z0 = self.initial_z_moment(x0)
        p0 = z0[:d, :d]
        s = np.linalg.solve(self.generator(kmat, "dd"), -p0.reshape(-1)).reshape(d, d)
        a_dd, a_yd = a[:d, :d], a[d:, :d]
        g_dd, g_yd = g[:, :d, :d], g[:, d:, :d]
        rhs = s @ a_yd.T + np.einsum("cpq,qr,csr->ps", g_dd, s, g_yd)
        s_dy = -np.linalg.solve(a_dd, rhs)
        yy = a_yd @ s_dy + s_dy.T @ a_yd.T + np.einsum("cpq,qr,csr->ps", g_yd, s, g_yd)
        return float(np.trace(yy)) / self.N

    # -------------------------------------------------------- schedule cost
    def schedule_cost(
        self,
        kmats: Sequence[np.ndarray],
        durations: Sequence[float],
        x0: Any = None,
        *,
        terminal_weight: float = 0.0,
        consensus_weight: float = 0.0,
        gain_penalty: float = 0.0,
    ) -> float:
        """Exact expected cost of a piecewise-constant gain schedule.

        ``J = int_0^T E||delta||^2 dt + terminal_weight E||delta(T)||^2
        + consensus_weight E||avg x(T) - avg x(0)||^2
        + gain_penalty sum_s tau_s mean_i ||K_i,s||_F^2``, propagating ``E[z z^T]``
        exactly through each segment with an augmented ``expm_multiply``.

        The costs of the standard initial law (``x0=None``) are remembered per
        schedule (:data:`SCHEDULE_COST_MEMORY` of them): the optimisers revisit
        the same gains (a schedule search starts from the constant-gain search).
        """
        self._require_dense("schedule costs")
        if len(kmats) != len(durations):
            raise ValueError("one duration per schedule segment is needed")
        weights = (terminal_weight, consensus_weight, gain_penalty)
        key = None
        if x0 is None and all(isinstance(v, float | int) for v in (*weights, *durations)):
            key = (
                tuple((np.shape(k), np.asarray(k, dtype=np.float64).tobytes()) for k in kmats),
                tuple((type(v), v) for v in (*weights, *durations)),
            )
            if key in self._costs:
                return self._costs[key]
        value = self._schedule_cost(kmats, durations, x0, *weights)
        if key is not None:
            if len(self._costs) >= SCHEDULE_COST_MEMORY:
                self._costs.clear()
            self._costs[key] = value
        return value

    def _schedule_cost(
        self,
        kmats: Sequence[np.ndarray],
        durations: Sequence[float],
        x0: Any,
        terminal_weight: float,
        consensus_weight: float,
        gain_penalty: float,
    ) -> float:
        """The body of :meth:`schedule_cost` (no memory)."""
        d, dim = self.d, self.D
        vec = self.initial_z_moment(x0).reshape(-1)
        w = np.zeros((dim, dim))
        w[:d, :d] = np.eye(d)
        w = w.reshape(-1)
        running = 0.0
        for kmat, tau in zip(kmats, durations, strict=True):
            if tau < 0:
                raise ValueError("durations must be >= 0")
            if tau == 0:
                continue
            gen = self.generator(kmat, "z")
            aug = np.zeros((dim * dim + 1, dim * dim + 1))
            aug[:-1, :-1] = gen
            aug[-1, :-1] = w
            with np.errstate(over="ignore", invalid="ignore"):
                out = spla.expm_multiply(aug * tau, np.append(vec, 0.0))
            if not np.all(np.isfinite(out)):
                return np.inf
            running += out[-1]
            vec = out[:-1]
            running += gain_penalty * tau * float(np.mean(np.sum(kmat**2, axis=(1, 2))))
        zz = vec.reshape(dim, dim)
        term = float(np.trace(zz[:d, :d]))
        drift = float(np.trace(zz[d:, d:])) / self.N
        return float(running + terminal_weight * term + consensus_weight * drift)


# ----------------------------------------------------------------- helpers
_ENGINES: dict[tuple, MomentEngine] = {}


def cached_engine(network: Network, noise: Any, state_dim: int) -> MomentEngine:
    """One engine per network and noise (by content), so that the module's functions
    reuse its graph operators across calls; the 4 most recent with ``N n <= 20`` are
    kept (an engine keeps its per-gain generators: larger ones are not held on to)."""
    if not isinstance(network, Network) or not isinstance(noise, NoiseModel | BoundNoise):
        return MomentEngine(network, noise, state_dim)  # its own errors
    if network.num_agents * int(state_dim) > 20:
        return MomentEngine(network, noise, state_dim)
    bound = noise.bind(network, state_dim) if isinstance(noise, NoiseModel) else noise
    if not bound.is_linear:
        return MomentEngine(network, bound, state_dim)
    key = (
        network.num_agents,
        network.receivers.tobytes(),
        network.senders.tobytes(),
        np.asarray(network.weights, dtype=np.float64).tobytes(),
        int(state_dim),
        bound.state_dim,
        bound.brownian_index.tobytes(),
        np.asarray(bound.linear_matrices(), dtype=np.float64).tobytes(),
    )
    eng = _ENGINES.pop(key, None)
    if eng is None:
        eng = MomentEngine(network, bound, state_dim)
    _ENGINES[key] = eng  # most recent last
    while len(_ENGINES) > 4:
        _ENGINES.pop(next(iter(_ENGINES)))
    return eng
