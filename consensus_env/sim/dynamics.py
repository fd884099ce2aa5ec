"""The one batched Euler-Maruyama integrator of the closed-loop SDE.

Closed loop of section II (protocol (3) applied to (1)-(2))::

    dx_i = K_i sum_j a_ij (x_j - x_i) dt + K_i sum_j a_ij f_ji(x_j - x_i) dw_ji,

i.e. ``dx = -(L (x) K) x dt + sum_ij a_ij [e_i (x) K f_ji(x_j - x_i)] dw_ji``
for a common gain ``K_i = K``.  One Euler-Maruyama substep of length ``h``
with increments ``dW_c ~ N(0, h)`` (one per Brownian motion ``c``; channel
``e`` uses ``c = brownian_index[e]``) is::

    r_e   = x_{j(e)} - x_{i(e)}                                (gather)
    m_e   = r_e h + f_e(r_e) dW_{c(e)}                         (measurement increment)
    x_i  += K_i sum_{e: i(e) = i} a_e m_e                      (scatter)

``m_e`` is the increment of ``int (y_ji - x_i) dt`` over the substep, so the
interval-averaged noisy relative measurement that agent ``i`` can observe over
a control interval of length ``D`` is ``(1/D) sum m_e``, built from
the very increments that drive the state.  This is the only integrator of the
project; environments, Monte Carlo and verification all call it.

Layout and randomness
---------------------
States are ``(batch, N, n)`` at the interface.  Internally an interval runs on
one of two layouts: up to ``DENSE_AGENTS`` (32) agents -- every preset -- a
batch-major copy whose gather and scatter are dense matrix products (BLAS);
above it an agent-major copy ``(N, n, batch)`` whose gather is a row copy and
whose scatter is one sparse-times-dense product.  Nothing of size
``batch x N x E`` is ever built.  Standard normals for an interval are drawn up front with
:meth:`ConsensusSDE.draw_normals` from one or several
:class:`numpy.random.Generator`: each generator owns a contiguous block of
rows and draws ``(substeps, rows, C)`` in one call, which is the same stream as
drawing ``(rows, C)`` substep by substep.  Hence a path's increments depend only
on its generator, not on how intervals or batches are split, and the number of
draws never depends on the gain (common random numbers).

Back ends
---------
The operators (difference ``D``, scatter ``a_e``, Laplacian) are built once
with numpy/scipy; the loop runs through an ops object of
:mod:`consensus_env.sim.backends.ops` -- numpy (default) or torch (CPU/CUDA,
float32/float64) -- that differs only in array calls.  ``backend="numba"``
runs the same substep in the compiled kernel of
:mod:`consensus_env.sim.backends.numba_kernel` (small batches, scalar intensities and
gains).  torch ``Generator`` streams are drawn one ``(C, rows)`` block per
substep and generator, so they too do not depend on how substeps are split
into intervals; numpy generators give the same normals on every back end.
"""

from __future__ import annotations

import functools
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from consensus_env.model.gains import parse_gain
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.sim.backends.ops import is_torch_tensor, make_ops

__all__ = [
    "MAX_SIMULATION_STEPS",
    "ConsensusSDE",
    "IntervalResult",
    "SimulationResult",
    "disagreement",
    "network_average",
    "simulate",
]

GainLike = float | np.ndarray

#: Default bound on Euler-Maruyama steps per path in :func:`simulate`.
MAX_SIMULATION_STEPS = 10**7


@dataclass(frozen=True)
class IntervalResult:
    """Result of one control interval.

    Arrays are numpy, or torch tensors on the integrator's device when the
    call passed tensors (``backend="torch"``).

    Attributes
    ----------
    state : ndarray, shape (batch, N, n)
        State at the end of the interval.  A diverged path keeps its state
        from the start of the interval (finite), and is flagged.
    measurements : ndarray, shape (batch, E, n) or None
        ``(1/D) int (y_ji - x_i) dt`` of each channel ``e = (i, j)`` over the
        interval (network channel order), when requested; zero for a diverged
        path.
    diverged : ndarray of bool, shape (batch,)
        Paths that became non-finite or exceeded the blow-up threshold.
    """

    state: Any
    measurements: Any
    diverged: Any

    def numpy(self) -> IntervalResult:
        """The same result with numpy arrays (copied from the device if needed)."""

        def host(a: Any) -> Any:
            return a.detach().cpu().numpy() if is_torch_tensor(a) else a

        return IntervalResult(host(self.state), host(self.measurements), host(self.diverged))


def disagreement(x: np.ndarray) -> np.ndarray:
    """``delta = [(I_N - J_N) (x) I_n] x``: states minus their network average."""
    return x - x.mean(axis=-2, keepdims=True)


def network_average(x: np.ndarray) -> np.ndarray:
    """Network average ``(1/N) sum_i x_i``, shape (..., n)."""
    return x.mean(axis=-2)


class ConsensusSDE:
    """Batched Euler-Maruyama integrator of the noisy consensus network.

    Parameters
    ----------
    network : Network
        Communication graph.
    noise : NoiseModel or BoundNoise
        Intensity model and Brownian coupling.
    state_dim : int
        ``n``, the dimension of each agent's state.
    dtype : float64 or float32
        Working precision (float64 by default): a numpy dtype, or for
        ``backend="torch"`` also ``torch.float32`` / ``torch.float64``.
    blowup : float, optional
        A path whose ``max |x|`` exceeds this is flagged as diverged
        (default ``finfo(dtype).max ** 0.25``, so that squared norms of
        flagged states still fit in the dtype).
    backend : {"numpy", "torch", "numba"}
        Array library of the loop (:mod:`consensus_env.sim.backends.ops`).  numpy and
        torch run the same operators and the same arithmetic.  With ``"torch"``,
        :meth:`integrate` and :meth:`step` take and return torch tensors on
        ``device``, or take numpy arrays and return numpy arrays (the loop
        still runs in torch); the two kinds are never mixed in one call.
        ``"numba"``: numpy arrays and generators, the interval in one compiled
        call (:mod:`consensus_env.sim.backends.numba_kernel`; scalar intensities and gains).
    device : str or torch.device, optional
        ``"cpu"`` (default) or a CUDA device, ``backend="torch"`` only.

    Notes
    -----
    Random numbers: numpy :class:`~numpy.random.Generator` objects give the
    same normals on either back end (so a torch run with numpy generators
    reproduces a numpy run to rounding); ``torch.Generator`` objects on the
    device (``backend="torch"``) draw there, one ``(rows, C)`` block per
    substep and generator, so their streams too do not depend on how the
    substeps are split into intervals.  A :class:`~consensus_env.model.noise.FunctionNoise`
    callable is numpy code: on the torch back end each substep copies the
    relative states to the host and back (a warning says so).
    """

    def __getstate__(self) -> dict[str, Any]:
        """The attributes less the compiled kernel (a numba dispatcher, rebuilt on load)."""
        state = dict(self.__dict__)
        if state.get("_kernel") is not None:
            state["_kernel"] = True  # marker: reload with numba_kernel.load()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore the attributes; a numba SDE compiles (or loads) its kernel again."""
        self.__dict__.update(state)
        if self._kernel is True:
            from consensus_env.sim.backends import numba_kernel

            self._kernel = numba_kernel.load()

    def __init__(
        self,
        network: Network,
        noise: NoiseModel | BoundNoise,
        state_dim: int = 1,
        *,
        dtype: Any = None,
        blowup: float | None = None,
        backend: str = "numpy",
        device: Any = None,
    ) -> None:
        if not isinstance(network, Network):
            raise TypeError(f"network must be a Network, found {type(network).__name__}")
        self._kernel = None
        if backend == "numba":
            from consensus_env.sim.backends import numba_kernel

            self.ops = make_ops("numpy", dtype, device)
            self._kernel = numba_kernel.load()
        else:
            self.ops = make_ops(backend, dtype, device)
        self.backend = "numba" if self._kernel is not None else self.ops.name
        self.device = self.ops.device
        self.dtype = self.ops.np_dtype
        if isinstance(noise, NoiseModel):
            noise = noise.bind(network, state_dim)
        elif not isinstance(noise, BoundNoise):
            raise TypeError(
                f"noise must be a NoiseModel or BoundNoise, found {type(noise).__name__}"
            )
        if noise.num_channels != network.num_channels or noise.state_dim != state_dim:
            raise ValueError(
                f"noise is bound for E={noise.num_channels}, n={noise.state_dim}; the "
                f"network has E={network.num_channels} and state_dim={state_dim}"
            )
        if self._kernel is not None and noise.kind != "scalar":
            raise ValueError(
                f"backend='numba' covers scalar intensities sigma_e (HomogeneousNoise, "
                f"ChannelNoise); found a {noise.kind} noise model: use backend='numpy' or "
                "'torch'"
            )
        if noise.kind == "function" and self.backend != "numpy":
            warnings.warn(
                "FunctionNoise is a numpy callable: on backend='torch' every substep copies "
                "the relative states to the host, calls it, and copies the result back",
                UserWarning,
                stacklevel=2,
            )
        self.network = network
        self.noise = noise
        self.state_dim = int(state_dim)
        self.blowup = (
            float(blowup) if blowup is not None else float(np.finfo(self.dtype).max ** 0.25)
        )
        if not self.blowup > 0:
            raise ValueError(f"blowup must be > 0, found {blowup}")
        self._buffer: Any = None  # normals chunk of step(), reused
        small = network.num_agents <= DENSE_AGENTS
        if self.backend == "numpy" and small:
            self._layout: _Layout = _DenseLayout(network, noise, self.ops)
        else:
            # torch: agent-major always (its GEMMs are faster with the paths
            # innermost), with dense operators on small graphs.
            self._layout = _SparseLayout(network, noise, self.ops, dense_ops=small)

    # ---------------------------------------------------------------- noise
    @property
    def num_brownian(self) -> int:
        """Brownian motions ``C`` drawn per substep and path."""
        return self.noise.num_brownian

    def generators(self, seed: Any, count: int = 1) -> list[Any]:
        """``count`` independent generators of this back end's native kind.

        numpy: ``Generator(PCG64(s))``; torch: ``torch.Generator`` on the
        device.  Child ``b`` is seeded from ``SeedSequence(seed).spawn(count)[b]``.
        """
        children = np.random.SeedSequence(seed).spawn(int(count))
        if self.backend == "numpy":
            return [np.random.Generator(np.random.PCG64(c)) for c in children]
        return [self.ops.generator(int(c.generate_state(1, np.uint64)[0] >> 1)) for c in children]

    def _generator_kind(self, rngs: Sequence[Any]) -> str:
        kinds = set()
        for g in rngs:
            if isinstance(g, np.random.Generator):
                kinds.add("numpy")
            elif self.backend == "torch" and isinstance(g, self.ops.torch.Generator):
                if g.device.type != self.device.type:
                    raise ValueError(
                        f"a torch.Generator on {g.device} cannot draw for the integrator on "
                        f"{self.device}"
                    )
                kinds.add("torch")
            else:
                allowed = "numpy.random.Generator" + (
                    " or torch.Generator" if self.backend == "torch" else ""
                )
                raise TypeError(
                    f"rngs must be {allowed} objects (backend={self.backend!r}), found "
                    f"{type(g).__name__}"
                )
        if len(kinds) > 1:
            raise TypeError("rngs mixes numpy and torch generators; use one kind")
        return kinds.pop() if kinds else "numpy"

    def draw_normals(
        self,
        rngs: Any,
        batch: int,
        substeps: int,
        *,
        out: Any = None,
    ) -> Any:
        """Standard normals for one interval, shape (substeps, batch, C).

        Parameters
        ----------
        rngs : Generator or sequence of Generators
            One generator for the whole batch, or ``G`` generators that own
            ``batch / G`` consecutive rows each (``G`` must divide ``batch``).
            numpy generators give a numpy array; ``torch.Generator`` objects
            (``backend="torch"``) a tensor on the device, drawn substep by
            substep, each generator filling its ``(C, rows)`` block: the tensor
            is the ``(substeps, batch, C)`` view of channel-major storage
            ``(substeps, C, batch)``, the layout the loop consumes.
        batch, substeps : int
            Paths and Euler-Maruyama substeps of the interval.
        out : array, optional
            A C-contiguous buffer of that shape and the integrator's dtype to
            fill (saves allocating, and page-faulting, a fresh array per interval);
            for torch generators, a tensor whose ``transpose(1, 2)`` is contiguous.
        """
        c = self.num_brownian
        if isinstance(rngs, np.random.Generator) or not isinstance(rngs, Sequence):
            rngs = (rngs,)
        kind = self._generator_kind(rngs)
        groups = len(rngs)
        if groups == 0 or batch % groups:
            raise ValueError(f"{groups} generators cannot split a batch of {batch} rows evenly")
        rows = batch // groups
        shape = (substeps, batch, c)
        if kind == "torch":
            ops = self.ops
            if out is None:
                out = ops.empty((substeps, c, batch)).transpose(1, 2)
            elif (
                not ops.native(out)
                or tuple(out.shape) != shape
                or out.dtype != ops.dtype
                or not out.transpose(1, 2).is_contiguous()
            ):
                raise ValueError(
                    f"out must be a {ops.dtype} tensor of shape {shape} whose transpose(1, 2) "
                    f"is contiguous, found {getattr(out, 'dtype', type(out).__name__)} "
                    f"{tuple(np.shape(out))}"
                )
            for s in range(substeps):
                block = out[s].T  # (C, batch), contiguous
                for g, gen in enumerate(rngs):
                    ops.normal_(block[:, g * rows : (g + 1) * rows], gen)
            return out
        if out is None:
            out = np.empty(shape, dtype=self.dtype)
        elif (
            not isinstance(out, np.ndarray)
            or out.shape != shape
            or out.dtype != self.dtype
            or not out.flags.c_contiguous
        ):
            raise ValueError(
                f"out must be a C-contiguous {self.dtype} array of shape {shape}, found "
                f"{getattr(out, 'dtype', type(out).__name__)} {np.shape(out)}"
            )
        if groups == 1:
            rngs[0].standard_normal(out=out, dtype=self.dtype)
            return out
        buf = np.empty((substeps, rows, c), dtype=self.dtype)
        for g, rng in enumerate(rngs):
            rng.standard_normal(out=buf, dtype=self.dtype)
            out[:, g * rows : (g + 1) * rows, :] = buf
        return out

    # ----------------------------------------------------------------- gain
    def _gain(
        self, gain: GainLike | None, gain_matrix: np.ndarray | None, batch: int
    ) -> tuple[str, np.ndarray]:
        """Normalise a gain (checked by :func:`~consensus_env.model.gains.parse_gain`) to
        internal agent-major broadcasting form."""
        form, g = parse_gain(
            gain,
            gain_matrix,
            num_agents=self.network.num_agents,
            state_dim=self.state_dim,
            batch=batch,
        )
        if form == "path_agent":
            return "scalar", np.ascontiguousarray(g.T[:, None, :], dtype=self.dtype)
        if form in ("scalar", "path"):
            return "scalar", g.astype(self.dtype)  # (batch,) broadcasts over (N, n, B)
        if form == "path_agent_matrix":
            return "agent_matrix", g.astype(self.dtype)
        return form, g.astype(self.dtype)  # "matrix" or "path_matrix"

    def _io_mode(self, arrays: dict[str, Any]) -> bool:
        """Whether the call is native (torch tensors in and out) on this back end.

        Rejects torch tensors on the numpy back end, and a mix of numpy arrays
        and torch tensors on the torch back end (nothing is converted silently).
        """
        torch = sys.modules.get("torch")
        if torch is None:  # no tensor can exist before torch is imported
            return False
        tensors = [k for k, v in arrays.items() if isinstance(v, torch.Tensor)]
        if self.backend != "torch":
            if tensors:
                raise TypeError(
                    f"{', '.join(tensors)} is a torch.Tensor but this ConsensusSDE has "
                    f"backend={self.backend!r}; pass numpy arrays or build it with "
                    "backend='torch'"
                )
            return False
        arrays_np = [k for k, v in arrays.items() if isinstance(v, np.ndarray) and v.ndim > 0]
        if tensors and arrays_np:
            raise TypeError(
                f"{', '.join(tensors)} is a torch.Tensor but {', '.join(arrays_np)} is a "
                "numpy array; pass all arrays as torch tensors (results are tensors) or all "
                "as numpy arrays (results are numpy)"
            )
        native = is_torch_tensor(arrays["x"])
        if native:
            for k in tensors:
                self.ops.check_device(k, arrays[k])
        elif tensors:
            raise TypeError(
                f"x is a numpy array but {', '.join(tensors)} is a torch.Tensor; pass all "
                "arrays as torch tensors or all as numpy arrays"
            )
        return native

    def _host(self, a: Any) -> Any:
        """A (small) tensor argument as numpy for validation."""
        return self.ops.to_numpy(a) if is_torch_tensor(a) else a

    # ------------------------------------------------------------ integrate
    def integrate(
        self,
        x: Any,
        dt: float,
        normals: Any,
        *,
        gain: GainLike | None = None,
        gain_matrix: Any = None,
        noise_scale: Any = None,
        drive: Any = None,
        measure: bool = False,
        channel_weight: np.ndarray | None = None,
    ) -> IntervalResult:
        """Advance one control interval of length ``dt`` with given normals.

        Parameters
        ----------
        x : array, shape (batch, N, n)
            State at the start of the interval (not modified).
        dt : float
            Interval length ``D``; the substep is ``h = D / substeps``.
        normals : array, shape (substeps, batch, C)
            Standard normals from :meth:`draw_normals`.
        gain : float or array, optional
            ``K = k I_n`` with ``k`` a scalar, per path ``(batch,)`` or
            ``(batch, 1)``, per agent ``(1, N)`` (``K_i = k_i I_n``), or per
            path and agent ``(batch, N)``.  ``(batch,)`` is refused when
            ``batch == N > 1``: it would be per path here but per agent
            without a batch axis (:mod:`consensus_env.model.gains`' shape rule).
        gain_matrix : array, optional
            ``K`` as ``(n, n)``, per path ``(batch, n, n)`` or
            ``(batch, 1, n, n)``, per agent ``(1, N, n, n)``, or per path and
            agent ``(batch, N, n, n)`` (``(batch, n, n)`` refused when
            ``batch == N > 1``).
        noise_scale : array, shape (batch,), optional
            Per-path factor ``s_b >= 0`` on every intensity, ``f -> s_b f``
            (a noise level redrawn per episode).
        drive : array, shape (batch, N, n), optional
            Exogenous input ``v_i`` held over the interval, ``dx_i += v_i dt``
            (agents that set their control input directly; use ``gain=0``).
        measure : bool
            Also return the interval-averaged measurements of every channel.
        channel_weight : ndarray, shape (batch, E), optional
            Per-path factor ``w_be >= 0`` on channel ``e``'s measurement
            increment ``m_e`` (drift and noise alike), held over the interval:
            ``0`` is a link that is down (random link failures), whose
            measurement is then ``0`` too.

        Returns
        -------
        IntervalResult
            numpy arrays, or torch tensors on the device when ``x`` is a tensor.
            Gains given as tensors are validated on the host (a small copy).
        """
        ops = self.ops
        stream = isinstance(normals, _NormalStream)
        native = self._io_mode(
            {
                "x": x,
                "normals": None if stream else normals,
                "gain": gain,
                "gain_matrix": gain_matrix,
                "noise_scale": noise_scale,
                "drive": drive,
            }
        )
        if not native:
            x = np.asarray(x)
        net, n = self.network, self.state_dim
        if x.ndim != 3 or tuple(x.shape[1:]) != (net.num_agents, n):
            raise ValueError(
                f"state must have shape (batch, N, n) = (batch, {net.num_agents}, {n}), "
                f"found {tuple(x.shape)}"
            )
        _check_real_array(x, "state")
        if x.shape[0] == 0:
            raise ValueError("state must hold at least one path (batch >= 1), found batch 0")
        if drive is not None:
            if not native:
                drive = np.asarray(drive)
            _check_real_array(drive, "drive")
        batch = x.shape[0]
        if stream:
            if normals.native != native:
                raise TypeError(
                    "torch generators draw tensors: the state must then be a torch tensor "
                    "(and numpy generators go with numpy states)"
                )
            substeps, chunks = normals.substeps, iter(normals)
        else:
            if not native:
                normals = np.asarray(normals)
            if normals.ndim != 3 or tuple(normals.shape[1:]) != (batch, self.num_brownian):
                raise ValueError(
                    f"normals must have shape (substeps, batch, C) = (S, {batch}, "
                    f"{self.num_brownian}), found {tuple(normals.shape)}"
                )
            substeps, chunks = normals.shape[0], iter((normals,))
        if not native and self.backend != "numpy":
            chunks = (ops.from_numpy(c) for c in chunks)
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f"dt must be > 0 and finite, found {dt}")
        kind, k = self._gain(self._host(gain), self._host(gain_matrix), batch)
        if noise_scale is not None:
            noise_scale = np.asarray(self._host(noise_scale), dtype=self.dtype)
            if noise_scale.shape != (batch,) or not np.all(np.isfinite(noise_scale)):
                raise ValueError(
                    f"noise_scale must be finite with shape (batch,) = ({batch},), found "
                    f"{noise_scale.shape}"
                )
        if drive is not None:
            if not _all_finite(drive) or tuple(drive.shape) != tuple(x.shape):
                raise ValueError(
                    f"drive must be finite with the state's shape {tuple(x.shape)}, found "
                    f"{tuple(np.shape(drive))}"
                )
        cw = None
        if channel_weight is not None:
            cw = np.asarray(self._host(channel_weight), dtype=self.dtype)
            if cw.shape != (batch, net.num_channels) or not np.all(cw >= 0):
                raise ValueError(
                    f"channel_weight must be >= 0 with shape (batch, E) = ({batch}, "
                    f"{net.num_channels}), found {cw.shape}"
                )
            if self._kernel is not None:
                raise ValueError("channel_weight is not supported by the numba backend")
            cw = ops.from_numpy(cw if self._layout.path_axis == 0 else np.ascontiguousarray(cw.T))
        h = float(dt) / substeps
        sqrt_h = np.sqrt(h)
        if self._kernel is not None:
            return self._integrate_compiled(
                x,
                np.concatenate(list(chunks)) if stream else normals,
                h,
                dt,
                kind,
                k,
                noise_scale,
                drive,
                measure,
            )

        lay = self._layout
        state = lay.to_internal(x)
        start = ops.copy(state)
        acc = ops.zeros(lay.channel_shape(batch, n)) if measure else None
        rel = ops.empty(lay.channel_shape(batch, n))
        coef = ops.empty(lay.coef_shape(batch))
        v = ops.empty(tuple(state.shape))
        if noise_scale is not None and np.all(noise_scale == 1):
            noise_scale = None
        scale = None if noise_scale is None else lay.path_vector(ops.from_numpy(noise_scale))
        push = None if drive is None else lay.to_internal(drive) * h
        noise_kind = self.noise.kind
        # A common scalar gain is folded into the operators (one pass less).
        folded = kind == "scalar" and np.ndim(k) == 0
        kf = float(k) if folded else 1.0
        k_int = None if folded else lay.gain(kind, ops.from_numpy(k))
        # Without measurements, scalar noise uses the split form of the same step,
        #   sum_e a_e r_e (h + sigma_e dW_e) = -h (L x)_i + sum_e a_e sigma_e r_e dW_e,
        # with h, sigma_e sqrt(h) and a common k folded into two fixed operators.
        split = noise_kind == "scalar" and acc is None and scale is None and cw is None
        bound = None
        if split:
            noise_op = lay.scatter_operator(kf * sqrt_h, self.noise.sigma)
            flow_op = lay.flow_operator(kf * h)
            flow = ops.empty(tuple(state.shape))
            fused = None
            if folded and stream and normals.native and drive is None and lay.bidx is None:
                # torch generators: each substep's normals go into one fixed buffer
                # that the substeps read in place (no per-substep views).
                buf, draw = normals.torch_buffer()
                bound = lay.split_substep(
                    state, rel, v, flow, kf * sqrt_h, self.noise.sigma, kf * h, normals=buf
                )
            elif folded:
                fused = lay.split_substep(
                    state, rel, v, flow, kf * sqrt_h, self.noise.sigma, kf * h
                )
        else:
            fused = None
            scat = lay.scatter_operator(kf)
        # sigma_e sqrt(h): a scalar for homogeneous noise, else laid out like coef
        # (broadcasting a short per-channel vector inside the loop is slow).
        sig = lay.channel_scale(sqrt_h, batch) if noise_kind == "scalar" else None
        # Overflow is possible only on paths that blow up; they are flagged below.
        with ops.quiet():
            if bound is not None:
                bound(substeps, draw)
                chunks = ()
            for chunk in chunks:
                for slab in chunk:
                    z = lay.channel_normals(slab)  # dW_c(e) / sqrt(h), coef layout
                    if fused is None:
                        lay.gather(state, rel)  # r_e = x_j - x_i
                    if fused is not None:
                        fused(z)  # x += sum_e a_e sigma_e sqrt(h) r_e z_e k - h k L x
                        if push is not None:
                            state += push
                        continue
                    if split:
                        rel *= lay.expand(z)
                        lay.scatter(rel, v, noise_op)  # sum_e a_e sigma_e sqrt(h) r_e z_e (k)
                        lay.scatter(state, flow, flow_op)  # -h L x (k)
                        v += flow
                    else:
                        if noise_kind == "scalar":
                            # m_e = r_e (h + sigma_e dW_e)
                            ops.multiply(z, sig, out=coef)
                            if scale is not None:
                                coef *= scale
                            coef += h
                            if cw is not None:
                                coef *= cw
                            rel *= lay.expand(coef)
                            incr = rel
                        else:
                            f = lay.intensity(rel, self.noise)
                            ops.multiply(z, sqrt_h, out=coef)
                            if scale is not None:
                                coef *= scale
                            f *= lay.expand(coef)
                            incr = rel
                            incr *= h
                            incr += f
                            if cw is not None:
                                incr *= lay.expand(cw)
                        if acc is not None:
                            acc += incr
                        lay.scatter(incr, v, scat)  # sum_e a_e m_e into receivers (k)
                    state += v if folded else lay.apply_gain(kind, k_int, v)
                    if push is not None:
                        state += push
            peak = lay.peak(state)
        diverged = ~(peak <= self.blowup)  # NaN compares False -> diverged
        if diverged.any():
            lay.restore(state, start, diverged)
            if acc is not None:
                lay.zero_paths(acc, diverged)
        measurements = None
        if acc is not None:
            acc /= dt
            measurements = lay.from_internal(acc)
        state = lay.from_internal(state)
        if not native and self.backend != "numpy":
            state, diverged = ops.to_numpy(state), ops.to_numpy(diverged)
            if measurements is not None:
                measurements = ops.to_numpy(measurements)
        return IntervalResult(state=state, measurements=measurements, diverged=diverged)

    def _integrate_compiled(
        self,
        x: np.ndarray,
        normals: np.ndarray,
        h: float,
        dt: float,
        kind: str,
        k: np.ndarray,
        noise_scale: np.ndarray | None,
        drive: Any,
        measure: bool,
    ) -> IntervalResult:
        """The interval with the compiled kernel of
        :mod:`consensus_env.sim.backends.numba_kernel`."""
        if kind != "scalar":
            raise ValueError(
                "backend='numba' covers scalar gains (common, per path or per agent); "
                "gain_matrix needs backend='numpy' or 'torch'"
            )
        batch, n_agents = x.shape[0], self.network.num_agents
        dtype = self.dtype
        gains = np.empty((batch, n_agents), dtype=dtype)
        if k.ndim == 3:  # (N, 1, B) agent-major from _gain
            gains[...] = k[:, 0, :].T
        else:
            gains[...] = k[:, None] if k.ndim == 1 else k
        net, noise = self.network, self.noise
        cached = getattr(self, "_kernel_args", None)
        if cached is None or cached[-1].shape[0] != batch:
            self._kernel_args = cached = (
                net.senders.astype(np.int64),
                net.receivers.astype(np.int64),
                net.weights.astype(dtype),
                noise.sigma.astype(dtype),
                noise.brownian_index.astype(np.int64),
                np.zeros((batch, n_agents, self.state_dim), dtype),  # no drive
                np.ones(batch, dtype),  # unit noise scale
            )
        snd, rcv, w, sig, bidx, no_drive, unit = cached
        state = np.array(x, dtype=dtype, order="C")
        scale = unit if noise_scale is None else noise_scale.astype(dtype)
        push = no_drive if drive is None else np.ascontiguousarray(drive, dtype=dtype)
        meas = np.zeros((batch, snd.shape[0], self.state_dim), dtype=dtype)
        diverged = np.zeros(batch, dtype=bool)
        z = np.ascontiguousarray(normals, dtype=dtype)
        self._kernel(
            state,
            z,
            snd,
            rcv,
            w,
            sig,
            bidx,
            gains,
            scale,
            push,
            h,
            meas,
            measure,
            self.blowup,
            diverged,
        )
        if measure:
            meas /= dt
        return IntervalResult(
            state=state, measurements=meas if measure else None, diverged=diverged
        )

    def step(
        self,
        x: Any,
        dt: float,
        substeps: int,
        rngs: Any,
        *,
        gain: GainLike | None = None,
        gain_matrix: Any = None,
        noise_scale: Any = None,
        drive: Any = None,
        measure: bool = False,
    ) -> IntervalResult:
        """Draw the interval's normals from ``rngs`` and :meth:`integrate`.

        Normals are drawn a few substeps at a time into a small reused buffer
        and consumed while they are still in cache; the streams are the same as
        one :meth:`draw_normals` call for the whole interval.
        """
        if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer):
            raise TypeError(f"substeps must be an integer, found {substeps!r}")
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, found {substeps}")
        if self._kernel is not None:  # small batches: the whole interval at once
            normals = self.draw_normals(rngs, np.shape(x)[0], int(substeps))
        else:
            normals = _NormalStream(self, rngs, np.shape(x)[0], int(substeps))
        return self.integrate(
            x,
            dt,
            normals,
            gain=gain,
            gain_matrix=gain_matrix,
            noise_scale=noise_scale,
            drive=drive,
            measure=measure,
        )


def _check_real_array(a: Any, what: str) -> None:
    """Refuse complex, non-numeric and autograd-tracked inputs by name.

    The integrator is real-valued (a complex state would lose its imaginary
    part in the float working arrays) and writes into preallocated buffers
    (``out=``), which autograd cannot differentiate.

    Raises
    ------
    TypeError
        ``a`` is complex or not numeric, or a torch tensor that requires grad.
    """
    if is_torch_tensor(a):
        if a.is_complex():
            raise TypeError(f"{what} must be a real tensor, found dtype {a.dtype}")
        if a.requires_grad:
            raise TypeError(
                f"{what} is a tensor that requires grad; the integrator is not differentiable "
                "(it writes in place): pass .detach() of it"
            )
        return
    dt = np.asarray(a).dtype
    if dt.kind not in "fiub":
        raise TypeError(f"{what} must be real numbers, found dtype {dt}")


def _all_finite(a: Any) -> bool:
    if is_torch_tensor(a):
        return bool(a.isfinite().all())
    return bool(np.all(np.isfinite(np.asarray(a, dtype=np.float64))))


#: Normals drawn per chunk by :meth:`ConsensusSDE.step` (about 1 MB of float64).
CHUNK_NORMALS = 1 << 17


class _NormalStream:
    """The normals of one interval, drawn in cache-sized chunks of substeps.

    Each generator draws its rows substep-major, so the concatenated chunks
    equal one :meth:`ConsensusSDE.draw_normals` call for the whole interval.
    """

    def __init__(self, sde: ConsensusSDE, rngs: Any, batch: int, substeps: int) -> None:
        if isinstance(rngs, np.random.Generator) or not isinstance(rngs, Sequence):
            rngs = (rngs,)
        self.native = sde._generator_kind(rngs) == "torch"
        if not rngs or batch % len(rngs):
            raise ValueError(f"{len(rngs)} generators cannot split a batch of {batch} rows evenly")
        self.sde, self.rngs, self.batch, self.substeps = sde, rngs, batch, substeps
        per = max(1, batch * sde.num_brownian)
        self.chunk = max(1, min(substeps, CHUNK_NORMALS // per))

    def __iter__(self):
        if self.native:
            yield from self._torch_slabs()
            return
        sde, shape = self.sde, (self.chunk, self.batch, self.sde.num_brownian)
        buf = sde._buffer
        if buf is None or tuple(buf.shape) != shape or is_torch_tensor(buf) != self.native:
            buf = sde._buffer = (
                sde.ops.empty((shape[0], shape[2], shape[1])).transpose(1, 2)
                if self.native
                else np.empty(shape, sde.dtype)
            )
        done = 0
        while done < self.substeps:
            m = min(self.chunk, self.substeps - done)
            yield sde.draw_normals(self.rngs, self.batch, m, out=buf[:m])
            done += m

    def torch_buffer(self) -> tuple[Any, Callable[[], None]]:
        """The ``(C, batch)`` buffer of one substep's normals and the call that fills it.

        Each call draws exactly what :meth:`ConsensusSDE.draw_normals` draws for
        one substep (every generator its ``(C, rows)`` block).
        """
        sde, c, batch = self.sde, self.sde.num_brownian, self.batch
        buf = sde._buffer
        if buf is None or not is_torch_tensor(buf) or tuple(buf.shape) != (c, batch):
            buf = sde._buffer = sde.ops.empty((c, batch))
        if len(self.rngs) == 1:
            return buf, functools.partial(buf.normal_, generator=self.rngs[0])
        rows = batch // len(self.rngs)
        blocks = [(buf[:, g * rows : (g + 1) * rows], gen) for g, gen in enumerate(self.rngs)]

        def draw() -> None:
            for block, gen in blocks:
                block.normal_(generator=gen)

        return buf, draw

    def _torch_slabs(self):
        """One substep at a time: exactly what :meth:`ConsensusSDE.draw_normals` draws."""
        buf, draw = self.torch_buffer()
        slab = (buf.T,)
        for _ in range(self.substeps):
            draw()
            yield slab


#: Up to this many agents the integrator runs batch-major with dense
#: difference/scatter operators (BLAS products); above it, agent-major with a
#: sparse scatter.  Both layouts evaluate the same arithmetic.
DENSE_AGENTS = 32


class _Layout:
    """Memory layout of one interval: how to gather, scatter and broadcast.

    ``_DenseLayout`` keeps states as ``(B, n, N)`` and channels as
    ``(B, n, E)``; ``_SparseLayout`` keeps ``(N, n, B)`` and ``(E, n, B)``.
    In both, the channel axis of a per-channel coefficient array is where
    :meth:`expand` broadcasts it against the ``n`` axis.  Operators are built
    once with numpy/scipy and handed to the back end's ``ops``.
    """

    #: Axis permutation from the interface ``(B, N, n)`` to the internal layout.
    to_axes: tuple[int, int, int]
    #: Axis of the paths in the internal layout.
    path_axis: int

    def __init__(self, network: Network, noise: BoundNoise, ops: Any) -> None:
        self.ops = ops
        self.n_agents = network.num_agents
        self.n_channels = network.num_channels
        self.bidx = None if noise.coupling == "independent" else ops.index(noise.brownian_index)
        self.dtype = dtype = ops.np_dtype
        self._sigma = noise.sigma.astype(dtype) if noise.kind == "scalar" else None
        self._homogeneous = noise.kind == "scalar" and noise.is_homogeneous
        self._mats = ops.dense(noise.matrices) if noise.kind == "matrix" else None
        self.from_axes = tuple(int(a) for a in np.argsort(self.to_axes))
        self._ops_cache: dict[Any, Any] = {}

    def _cached(self, key: Any, build: Callable[[], Any]) -> Any:
        if key not in self._ops_cache:
            if len(self._ops_cache) > 32:
                self._ops_cache.clear()
            self._ops_cache[key] = build()
        return self._ops_cache[key]

    def to_internal(self, x: Any) -> Any:
        """A C-contiguous *copy* of ``x`` (B, N, n) in the internal layout."""
        if not self.ops.native(x):
            x = self.ops.from_numpy(np.asarray(x))
        return self.ops.permuted_copy(x, self.to_axes)

    def from_internal(self, internal: Any) -> Any:
        """States (or channel arrays) back to ``(B, N or E, n)``."""
        return self.ops.permuted(internal, self.from_axes)

    def _paths(self, paths: Any) -> Any:
        shape = [1, 1, 1]
        shape[self.path_axis] = -1
        return paths.reshape(shape)

    def peak(self, state: Any) -> Any:
        """``max |x|`` per path."""
        axes = tuple(a for a in range(3) if a != self.path_axis)
        return self.ops.amax_abs(state, axes)

    def restore(self, state: Any, start: Any, paths: Any) -> None:
        """Put the flagged paths back to their state at the interval start."""
        self.ops.copy_where(state, start, self._paths(paths))

    def zero_paths(self, acc: Any, paths: Any) -> None:
        """Zero the flagged paths of a channel accumulator."""
        self.ops.copy_where(acc, 0.0, self._paths(paths))

    @staticmethod
    def expand(coef: Any) -> Any:
        """Broadcast a per-channel coefficient against the ``n`` axis."""
        return coef.reshape(coef.shape[0], 1, coef.shape[1])  # a view with plain strides

    def function_intensity(self, rel: Any, noise: BoundNoise, axes: tuple[int, ...]) -> Any:
        """``f(rel)`` of a numpy callable: internal channel layout -> (..., E, n) and back."""
        host = self.ops.to_numpy(rel) if self.ops.name != "numpy" else rel
        f = np.asarray(noise.function(host.transpose(axes)))
        back = np.array(f.transpose(np.argsort(axes)), dtype=self.dtype)
        return back if self.ops.name == "numpy" else self.ops.from_numpy(back)


class _DenseLayout(_Layout):
    to_axes = (0, 2, 1)  # states (B, n, N), channels (B, n, E)
    path_axis = 0

    def __init__(self, network: Network, noise: BoundNoise, ops: Any) -> None:
        super().__init__(network, noise, ops)
        dtype = self.dtype
        e = np.arange(network.num_channels)
        diff = np.zeros((network.num_agents, network.num_channels), dtype=dtype)
        np.add.at(diff, (network.senders, e), 1.0)
        np.add.at(diff, (network.receivers, e), -1.0)
        self._diff = ops.dense(diff)  # rel = x @ diff
        scat = np.zeros((network.num_channels, network.num_agents), dtype=dtype)
        scat[e, network.receivers] = network.weights
        self._scat_np = scat  # v = incr @ scat
        self._lap_np = network.laplacian(sparse=False).astype(dtype)

    def channel_shape(self, batch: int, n: int) -> tuple[int, ...]:
        return (batch, n, self.n_channels)

    def coef_shape(self, batch: int) -> tuple[int, ...]:
        return (batch, self.n_channels)

    def channel_normals(self, slab: Any) -> Any:
        return slab if self.bidx is None else slab[:, self.bidx]

    def channel_scale(self, sqrt_h: float, batch: int) -> Any:
        if self._homogeneous:
            return float(self._sigma[0]) * sqrt_h
        return self.ops.dense(np.tile(self._sigma * sqrt_h, (batch, 1)))  # (B, E)

    def path_vector(self, values: Any) -> Any:
        return values[:, None]

    def gather(self, state: Any, out: Any) -> None:
        b, n, _ = state.shape
        self.ops.matmul(state.reshape(b * n, -1), self._diff, out=out.reshape(b * n, -1))

    def scatter_operator(self, scale: float, channel: np.ndarray | None = None) -> Any:
        """``scale * a_e (* channel_e)``: channels -> receivers, ``v = incr @ op``."""
        if channel is None:
            return self._cached(("scat", scale), lambda: self.ops.dense(self._scat_np * scale))
        return self._cached(
            ("scat-ch", scale, channel.tobytes()),
            lambda: self.ops.dense(self._scat_np * (scale * channel.astype(self.dtype))[:, None]),
        )

    def flow_operator(self, scale: float) -> Any:
        """``-scale L`` (symmetric), applied as ``v = x @ op``."""
        return self._cached(("flow", scale), lambda: self.ops.dense(-scale * self._lap_np))

    def scatter(self, incr: Any, out: Any, op: Any) -> None:
        b, n, _ = incr.shape
        self.ops.matmul(incr.reshape(b * n, -1), op, out=out.reshape(b * n, -1))

    def split_substep(
        self,
        state: Any,
        rel: Any,
        v: Any,
        flow: Any,
        noise_scale: float,
        sigma: np.ndarray,
        flow_scale: float,
    ) -> Callable[[Any], None]:
        """One split-form substep on fixed buffers, as a function of the channel normals.

        ``rel = x D``; ``rel *= z``; ``x += rel @ S - flow_scale x L`` with
        ``S = noise_scale a_e sigma_e`` (channels -> receivers).
        """
        ops, diff, expand = self.ops, self._diff, self.expand
        noise_op = self.scatter_operator(noise_scale, sigma)
        flow_op = self.flow_operator(flow_scale)
        b, n, _ = state.shape
        s2, r2, v2, f2 = (a.reshape(b * n, -1) for a in (state, rel, v, flow))

        def substep(z: Any) -> None:
            ops.matmul(s2, diff, out=r2)
            rel.__imul__(expand(z))
            ops.add_flow_and_noise(s2, r2, noise_op, flow_op, v2, f2, left=False)

        return substep

    def intensity(self, rel: Any, noise: BoundNoise) -> Any:
        if self._mats is not None:
            return self.ops.einsum("eij,bje->bie", self._mats, rel)
        return self.function_intensity(rel, noise, (0, 2, 1))

    def gain(self, kind: str, k: Any) -> Any:
        if kind == "scalar" and k.ndim == 1:
            return k[:, None, None]
        if kind == "scalar" and k.ndim == 3:  # (N, 1, B) agent-major from _gain
            return self.ops.permuted(k, (2, 1, 0))
        return k

    def apply_gain(self, kind: str, k: Any, v: Any) -> Any:
        if kind == "scalar":
            v *= k
            return v
        if kind in ("matrix", "path_matrix"):
            return k @ v
        return self.ops.einsum("bNij,bjN->biN", k, v)


class _SparseLayout(_Layout):
    to_axes = (1, 2, 0)  # states (N, n, B), channels (E, n, B)
    path_axis = 2

    def __init__(
        self, network: Network, noise: BoundNoise, ops: Any, dense_ops: bool = False
    ) -> None:
        super().__init__(network, noise, ops)
        dtype = self.dtype
        self._dense_ops = dense_ops
        e = network.num_channels
        self._diff_np = diff = sp.csr_matrix(
            (
                np.r_[np.ones(e), -np.ones(e)].astype(dtype),
                (np.r_[np.arange(e), np.arange(e)], np.r_[network.senders, network.receivers]),
            ),
            shape=(e, network.num_agents),
        )
        # r = x_snd - x_rcv: row indices (numpy) and the same map as a sparse D (torch).
        self._pairs = (
            ops.index(network.senders),
            ops.index(network.receivers),
            self._as_op(diff) if ops.name != "numpy" else None,
        )
        self._scat_np = sp.csr_matrix(
            (network.weights.astype(dtype), (network.receivers, np.arange(network.num_channels))),
            shape=(network.num_agents, network.num_channels),
        )
        self._lap_np = network.laplacian(sparse=True).astype(dtype)
        self._weights = network.weights.astype(dtype)  # a_e, channel order

    def _as_op(self, a: sp.spmatrix) -> Any:
        """A scipy operator in the back end's form (dense on small graphs)."""
        return self.ops.dense(a.toarray()) if self._dense_ops else self.ops.sparse(a)

    def channel_shape(self, batch: int, n: int) -> tuple[int, ...]:
        return (self.n_channels, n, batch)

    def coef_shape(self, batch: int) -> tuple[int, ...]:
        return (self.n_channels, batch)

    def channel_normals(self, slab: Any) -> Any:
        return slab.T if self.bidx is None else slab.T[self.bidx]

    def channel_scale(self, sqrt_h: float, batch: int) -> Any:
        if self._homogeneous:
            return float(self._sigma[0]) * sqrt_h
        return self.ops.dense(np.repeat((self._sigma * sqrt_h)[:, None], batch, axis=1))

    @staticmethod
    def path_vector(values: Any) -> Any:
        return values

    def gather(self, state: Any, out: Any) -> None:
        self.ops.gather_diff(state, self._pairs, out)

    def scatter_operator(self, scale: float, channel: np.ndarray | None = None) -> Any:
        """``scale * a_e (* channel_e)``: channels -> receivers, ``v = op @ incr``."""
        if channel is None:
            return self._cached(("scat", scale), lambda: self._as_op(self._scat_np * scale))
        return self._cached(
            ("scat-ch", scale, channel.tobytes()),
            lambda: self._as_op(self._scat_np @ sp.diags(scale * channel.astype(self.dtype))),
        )

    def flow_operator(self, scale: float) -> Any:
        """``-scale L``, applied as ``v = op @ x``."""
        return self._cached(("flow", scale), lambda: self._as_op(-scale * self._lap_np))

    def scatter(self, incr: Any, out: Any, op: Any) -> None:
        e, n, b = incr.shape
        self.ops.spmm(op, incr.reshape(e, n * b), out.reshape(out.shape[0], n * b))

    def split_substep(
        self,
        state: Any,
        rel: Any,
        v: Any,
        flow: Any,
        noise_scale: float,
        sigma: np.ndarray,
        flow_scale: float,
        normals: Any = None,
    ) -> Callable[..., None]:
        """One split-form substep on fixed buffers, as a function of the channel normals.

        With ``normals`` (torch: the ``(E, B)`` buffer that ``draw()`` refills)
        it returns ``run(count, draw)`` instead, which runs ``count`` substeps,
        each ``draw()`` and then the substep on that buffer.

        With the stacked operator ``[D; I - flow_scale L]`` one product gives
        ``[rel; x - flow_scale L x]``; then ``rel *= z`` and ``x = (x - flow_scale
        L x) + S rel`` with ``S = noise_scale a_e sigma_e`` (channels -> receivers):
        two products and a multiply per substep.  On torch with a sparse graph the
        last product is an ``index_add_`` by receiver (``S``'s weights multiplied
        into ``z`` first unless they are all equal), which torch runs faster than
        its sparse CSR product or, on small graphs, a dense ``addmm``.
        """
        ops = self.ops
        noise_op = self.scatter_operator(noise_scale, sigma)
        m, n, b = state.shape
        e = rel.shape[0]

        def build() -> Any:
            eye = sp.eye(m, dtype=self.dtype, format="csr")
            return self._as_op(sp.vstack([self._diff_np, eye - flow_scale * self._lap_np]).tocsr())

        stack = self._cached(("stack", flow_scale), build)
        both = ops.empty((e + m, n * b))
        r2, base = both[:e], both[e:]
        r3 = r2.reshape(e, n, b)
        s2 = state.reshape(m, n * b)

        if ops.name == "torch":
            w = self._weights * noise_scale
            w = w * sigma.astype(self.dtype)  # a_e sigma_e noise_scale, channel order
            rcv, base3 = self._pairs[1], base.reshape(m, n, b)
            if np.all(w == w[0]):
                alpha = float(w[0])
                mm, mul_, index_add_, copy_ = ops.torch.mm, r3.mul_, base3.index_add_, s2.copy_
                if normals is not None:
                    weights = self._weights
                    z_ = normals if n == 1 else normals.reshape(e, 1, b)
                    rr = r2 if n == 1 else r3  # 2-D views when n = 1 (faster kernels)
                    add_ = base.index_add_ if n == 1 else index_add_
                    beta = flow_scale * float(weights[0])
                    if beta != 0 and np.all(weights == weights[0]):
                        # x += beta sum_e r_e (1 + (alpha / beta) z_e): -h k L x and the
                        # noise in one scatter, from D x alone (no [D; I - hkL] stack).
                        diff, ratio = self._pairs[2], alpha / beta
                        addcmul_, x_add_ = rr.addcmul_, (s2 if n == 1 else state).index_add_

                        def run(count: int, draw: Callable[[], None]) -> None:
                            for _ in range(count):
                                draw()
                                mm(diff, s2, out=r2)
                                addcmul_(rr, z_, value=ratio)
                                x_add_(0, rcv, rr, alpha=beta)

                        return run
                    mul_ = rr.mul_

                    def run(count: int, draw: Callable[[], None]) -> None:
                        for _ in range(count):
                            draw()
                            mm(stack, s2, out=both)
                            mul_(z_)
                            add_(0, rcv, rr, alpha=alpha)
                            copy_(base)

                    return run

                def substep(z: Any) -> None:
                    mm(stack, s2, out=both)
                    mul_(z.reshape(e, 1, b))
                    index_add_(0, rcv, r3, alpha=alpha)
                    copy_(base)

            else:
                w_col = ops.dense(w[:, None])
                zw = ops.empty((e, b))

                def substep(z: Any) -> None:
                    ops.spmm(stack, s2, out=both)
                    ops.multiply(z, w_col, out=zw)
                    r3.__imul__(zw.reshape(e, 1, b))
                    base3.index_add_(0, rcv, r3)
                    s2.copy_(base)

        else:

            def substep(z: Any) -> None:
                ops.spmm(stack, s2, out=both)
                r3.__imul__(z.reshape(e, 1, b))
                ops.addmm(base, noise_op, r2, out=s2)

        if normals is None:
            return substep

        def run_each(count: int, draw: Callable[[], None]) -> None:
            for _ in range(count):
                draw()
                substep(normals)

        return run_each

    def intensity(self, rel: Any, noise: BoundNoise) -> Any:
        if self._mats is not None:
            return self._mats @ rel
        return self.function_intensity(rel, noise, (2, 0, 1))

    @staticmethod
    def gain(kind: str, k: Any) -> Any:
        return k

    def apply_gain(self, kind: str, k: Any, v: Any) -> Any:
        if kind == "scalar":
            v *= k
            return v
        if kind == "matrix":
            return k @ v
        if kind == "path_matrix":
            return self.ops.einsum("bij,njb->nib", k, v)
        return self.ops.einsum("bnij,njb->nib", k, v)


# ---------------------------------------------------------------- Monte Carlo
@dataclass(frozen=True)
class SimulationResult:
    """Monte Carlo result of :func:`simulate`.

    Attributes
    ----------
    times : ndarray, shape (T,)
        Recorded times (``0`` first).
    disagreement : ndarray, shape (paths, T)
        Per-path ``||delta(t)||^2``.
    average : ndarray, shape (paths, T, n)
        Per-path network average ``(1/N) sum_i x_i(t)``.
    diverged_time : ndarray, shape (paths,)
        Recorded time at which a path was first flagged diverged (``inf``
        if never); after it the path's records are frozen.
    """

    times: np.ndarray
    disagreement: np.ndarray
    average: np.ndarray
    diverged_time: np.ndarray

    @property
    def paths(self) -> int:
        """Number of Monte Carlo paths."""
        return int(self.disagreement.shape[0])

    @property
    def diverged(self) -> np.ndarray:
        """Per-path divergence flag, shape (paths,)."""
        return np.isfinite(self.diverged_time)

    @property
    def diverged_fraction(self) -> np.ndarray:
        """Fraction of paths diverged by each recorded time, shape (T,)."""
        return (self.diverged_time[:, None] <= self.times[None, :]).mean(axis=0)

    @property
    def msd(self) -> np.ndarray:
        """Monte Carlo ``E ||delta(t)||^2``, shape (T,); ``inf`` once a path diverged."""
        m = self.disagreement.mean(axis=0)
        return np.where(self.diverged_fraction > 0, np.inf, m)

    @property
    def msd_se(self) -> np.ndarray:
        """Standard error of :attr:`msd`, shape (T,)."""
        return self.disagreement.std(axis=0, ddof=1) / np.sqrt(self.paths)

    @property
    def average_drift(self) -> np.ndarray:
        """Per-path drift of the network average from its start, shape (paths, T, n)."""
        return self.average - self.average[:, :1, :]

    @property
    def drift_ms(self) -> np.ndarray:
        """``E ||avg x(t) - avg x(0)||^2``, shape (T,)."""
        return (self.average_drift**2).sum(axis=-1).mean(axis=0)


def simulate(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: GainLike | Callable[[float], GainLike] | None = None,
    *,
    gain_matrix: np.ndarray | Callable[[float], np.ndarray] | None = None,
    state_dim: int = 1,
    x0: np.ndarray | None = None,
    paths: int = 1000,
    horizon: float = 10.0,
    dt: float = 1e-2,
    record_every: int | None = None,
    seed: int | None = 0,
    dtype: Any = None,
    block_paths: int | None = None,
    chunk_paths: int | None = None,
    max_normals: int = 1 << 22,
    max_steps: int = MAX_SIMULATION_STEPS,
    backend: str = "numpy",
    device: Any = None,
) -> SimulationResult:
    """Monte Carlo of the closed loop with memory bounded by what is recorded.

    Parameters
    ----------
    network, noise :
        The model.
    gain, gain_matrix :
        As in :meth:`ConsensusSDE.integrate` with ``batch = paths`` (per-path
        forms need shape ``(paths, ...)``; ``(1, N)`` / ``(1, N, n, n)`` are
        per agent, shared by every path), or a callable ``t -> gain`` giving
        a schedule that is piecewise constant between recorded times.  A
        gain of shape ``(N,)`` or a matrix ``(N, n, n)`` with ``paths == N``
        is refused as ambiguous (per path here, per agent in
        :mod:`consensus_env.sim.lyapunov`): use ``(paths, 1)`` or ``(1, N)``.
    state_dim : int
        ``n``.
    x0 : ndarray, optional
        Initial state ``(N, n)`` shared by all paths or ``(paths, N, n)``;
        by default i.i.d. standard normal, drawn per path.
    paths : int
        Number of paths.
    horizon, dt : float
        Final time and Euler-Maruyama step, ``0 < dt <= horizon``
        (``horizon / dt`` is rounded to an integer number of steps).
    record_every : int, optional
        Record every this many steps (default: about 100 records).
    seed : int or None
        Path block ``b`` (rows ``b*block_paths ...``) draws from
        ``Generator(PCG64(SeedSequence(seed, spawn_key=(b,))))`` (numpy), or
        from a ``torch.Generator`` on the device seeded from that
        ``SeedSequence`` (torch), so results do not depend on ``chunk_paths``
        or ``record_every``.
    dtype : {float64, float32}
        Working precision (float64 by default).
    block_paths : int, optional
        Rows per random stream (default 256 on numpy and numba; on torch, ``paths``:
        one stream, since every torch stream costs one draw call per substep).
    backend, device :
        As in :class:`ConsensusSDE`.  On torch the paths stay on the device;
        only the recorded summaries come back to the host.
    chunk_paths : int, optional
        Paths integrated together (rounded to a multiple of ``block_paths``;
        default: all).  Bounds memory with ``max_normals``.
    max_normals : int
        Largest noise buffer (``substeps x C x chunk``) drawn at once.
    max_steps : int
        Refuse runs of more than this many steps per path (default
        :data:`MAX_SIMULATION_STEPS`; the CLI's ``--max-steps``).

    Returns
    -------
    SimulationResult
    """
    if block_paths is None:
        block_paths = paths if backend == "torch" else 256
    for name, val in (("paths", paths), ("block_paths", block_paths)):
        if isinstance(val, bool) or not isinstance(val, int | np.integer) or val < 1:
            raise ValueError(f"{name} must be a positive integer, found {val!r}")
    if not (np.isfinite(horizon) and horizon > 0 and np.isfinite(dt) and dt > 0):
        raise ValueError(f"horizon and dt must be finite and > 0, found {horizon}, {dt}")
    if dt > horizon:
        raise ValueError(
            f"dt must be <= horizon (one step would overshoot it), found dt={dt}, "
            f"horizon={horizon}"
        )
    if horizon / dt > max_steps:
        raise ValueError(
            f"horizon / dt = {horizon / dt:.3g} steps per path exceeds max_steps={max_steps}; "
            "pass a larger max_steps (CLI: --max-steps) to run it anyway"
        )
    sde = ConsensusSDE(network, noise, state_dim, dtype=dtype, backend=backend, device=device)
    ops = sde.ops
    on_torch = sde.backend == "torch"
    n_agents, n = network.num_agents, state_dim
    steps = max(1, round(horizon / dt))
    if record_every is None:
        record_every = max(1, steps // 100)
    if record_every < 1:
        raise ValueError(f"record_every must be >= 1, found {record_every}")
    record_steps = [*range(0, steps, record_every), steps]
    times = np.array(record_steps, dtype=np.float64) * dt
    if x0 is not None:
        x0 = np.asarray(x0, dtype=np.float64)
        if x0.shape not in ((n_agents, n), (paths, n_agents, n)):
            raise ValueError(
                f"x0 must have shape (N, n) = ({n_agents}, {n}) or (paths, N, n), found {x0.shape}"
            )
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 must be finite")
    if chunk_paths is None:
        chunk_paths = paths
    chunk_paths = max(block_paths, (int(chunk_paths) // block_paths) * block_paths)

    n_rec = len(record_steps)
    dis = np.empty((paths, n_rec))
    avg = np.empty((paths, n_rec, n))
    dtime = np.full(paths, np.inf)
    n_blocks = -(-paths // block_paths)
    root = np.random.SeedSequence(seed)
    seqs = [
        np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, b))
        for b in range(n_blocks)
    ]
    if on_torch:
        rngs = [ops.generator(int(q.generate_state(1, np.uint64)[0] >> 1)) for q in seqs]
    else:
        rngs = [np.random.Generator(np.random.PCG64(q)) for q in seqs]

    def chunk_gain(g: Any, is_matrix: bool, t_now: float, lo: int, hi: int, rows: int) -> Any:
        """The gain at time ``t_now`` for rows ``lo:hi``, padded to ``rows``."""
        if g is None:
            return None
        arr = np.asarray(g(t_now) if callable(g) else g, dtype=np.float64)
        shared = arr.ndim < (3 if is_matrix else 1) or (
            arr.ndim == (4 if is_matrix else 2) and arr.shape[0] == 1 and paths > 1
        )  # a scalar, K, or per agent (1, N) / (1, N, n, n): the same for every path
        if shared:
            if on_torch:
                return ops.from_numpy(arr, ops.dtype) if arr.ndim else float(arr)
            return arr
        if arr.shape[0] != paths:
            raise ValueError(
                f"a per-path gain needs leading dimension paths = {paths}, found {arr.shape}"
            )
        if paths == n_agents > 1 and arr.ndim == (3 if is_matrix else 1):
            # (paths,) per path or (N,) per agent (as lyapunov reads it)? Refuse to guess.
            name, tail = ("gain_matrix", f", {n}, {n}") if is_matrix else ("gain", "")
            raise ValueError(
                f"{name} of shape {arr.shape} is ambiguous with paths = N = {paths}: give "
                f"per-path gains as ({paths}, 1{tail}), per-agent gains as (1, {n_agents}{tail}), "
                f"or both as ({paths}, {n_agents}{tail})"
            )
        if arr.ndim == (3 if is_matrix else 1):
            arr = arr[:, None]  # per path, spelt (paths, 1, ...) for the batched integrator
        part = arr[lo:hi]
        if rows > hi - lo:
            part = np.concatenate([part, np.repeat(part[-1:], rows - (hi - lo), axis=0)])
        return ops.from_numpy(part, ops.dtype) if on_torch else part

    def record(idx: int, st: Any, lo: int, hi: int) -> None:
        if on_torch:
            x = st[: hi - lo].double()
            mean = x.mean(dim=-2, keepdim=True)
            dis[lo:hi, idx] = ops.to_numpy(((x - mean) ** 2).sum(dim=(1, 2)))
            avg[lo:hi, idx] = ops.to_numpy(mean[:, 0, :])
            return
        x = st[: hi - lo].astype(np.float64)
        dis[lo:hi, idx] = (disagreement(x) ** 2).sum(axis=(1, 2))
        avg[lo:hi, idx] = network_average(x)

    for lo in range(0, paths, chunk_paths):
        hi = min(paths, lo + chunk_paths)
        blocks = range(lo // block_paths, -(-hi // block_paths))
        # Pad the last block so each generator owns exactly block_paths rows.
        rows = len(blocks) * block_paths
        chunk_rngs = [rngs[b] for b in blocks]
        if x0 is None and on_torch:
            state = ops.empty((rows, n_agents, n))
            for b, r in enumerate(chunk_rngs):
                ops.normal_(state[b * block_paths : (b + 1) * block_paths], r)
        elif x0 is None:
            state = np.concatenate(
                [r.standard_normal((block_paths, n_agents, n)) for r in chunk_rngs]
            ).astype(sde.dtype)
        else:
            full = np.broadcast_to(x0, (paths, n_agents, n)) if x0.ndim == 2 else x0
            state = np.zeros((rows, n_agents, n), dtype=sde.dtype)
            state[: hi - lo] = full[lo:hi]
            if on_torch:
                state = ops.from_numpy(state)
        alive = np.ones(rows, dtype=bool)
        if on_torch:
            alive = ops.torch.ones(rows, dtype=ops.torch.bool, device=ops.device)
        died = np.full(rows, np.inf)
        record(0, state, lo, hi)
        max_sub = max(1, max_normals // max(1, sde.num_brownian * rows))
        buffers: dict[int, Any] = {}
        for r in range(1, n_rec):
            t_now = float(record_steps[r - 1] * dt)
            todo = record_steps[r] - record_steps[r - 1]
            g = chunk_gain(gain, False, t_now, lo, hi, rows)
            gm = chunk_gain(gain_matrix, True, t_now, lo, hi, rows)
            while todo > 0:
                sub = min(todo, max_sub)
                if on_torch:  # torch streams: drawn substep by substep while integrating
                    res = sde.step(state, sub * dt, sub, chunk_rngs, gain=g, gain_matrix=gm)
                    new = res.diverged & alive
                    if bool(new.any()):
                        died[ops.to_numpy(new)] = times[r]
                    alive &= ~res.diverged
                    state = ops.torch.where(alive[:, None, None], res.state, state)
                    todo -= sub
                    continue
                if sub not in buffers:
                    buffers[sub] = np.empty((sub, rows, sde.num_brownian), dtype=sde.dtype)
                normals = sde.draw_normals(chunk_rngs, rows, sub, out=buffers[sub])
                res = sde.integrate(state, sub * dt, normals, gain=g, gain_matrix=gm)
                died[res.diverged & alive] = times[r]
                alive &= ~res.diverged
                state = np.where(alive[:, None, None], res.state, state)
                todo -= sub
            record(r, state, lo, hi)
        dtime[lo:hi] = died[: hi - lo]
    return SimulationResult(times=times, disagreement=dis, average=avg, diverged_time=dtime)
