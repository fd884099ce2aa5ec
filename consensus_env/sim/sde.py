"""The SDE API: :class:`ConsensusSDE`, the one batched Euler-Maruyama integrator of
the closed-loop SDE.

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
a control interval of length ``D`` is ``(1/D) sum m_e``, built from the very
increments that drive the state.  This is the only integrator of the project;
environments, Monte Carlo and verification all call it.

The class is the API only: the back end comes from
:mod:`consensus_env.sim.backends`, the argument checks from
:mod:`consensus_env.sim.contract`, the layouts from
:mod:`consensus_env.sim.layouts`, the random streams from
:mod:`consensus_env.sim.streams`, and the loop from :mod:`consensus_env.sim.euler`.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from typing import Any, Unpack

import numpy as np

from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.sim import contract, euler, layouts, streams
from consensus_env.sim.backends.registry import resolve_backend
from consensus_env.sim.results import IntervalResult

__all__ = ["ConsensusSDE", "GainLike"]

GainLike = float | np.ndarray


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
    The back end is resolved once, by
    :func:`~consensus_env.sim.backends.registry.resolve_backend`, into ``ops``
    (an :class:`~consensus_env.sim.backends.protocol.Ops`); the integrator
    reads its declared capabilities.  Arguments are checked by
    :mod:`consensus_env.sim.contract` before the loop of
    :mod:`consensus_env.sim.euler` runs.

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
        state.pop("_call_memo", None)  # the last checked call (rebuilt by the next one)
        if state.get("_kernel") is not None:
            state["_kernel"] = True  # marker: reload with ops.interval_kernel()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore the attributes; a compiled back end loads its kernel again."""
        self.__dict__.update(state)
        if self._kernel is True:
            self._kernel = self.ops.interval_kernel()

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
        self.ops = ops = resolve_backend(backend, dtype, device)
        self._kernel = ops.interval_kernel() if ops.compiled_interval_kernel else None
        self.backend = ops.name
        self.device = ops.device
        self.dtype = ops.np_dtype
        self.network = network
        self.noise = noise = self._bind(noise, state_dim)
        self.state_dim = int(state_dim)
        self.blowup = (
            float(blowup) if blowup is not None else float(np.finfo(self.dtype).max ** 0.25)
        )
        if not self.blowup > 0:
            raise ValueError(f"blowup must be > 0, found {blowup}")
        self._buffer: Any = None  # normals chunk of step(), reused

    @functools.cached_property
    def _layout(self) -> layouts.Layout:
        """The integrator's memory layout, built on first use: a compiled back end's
        fused single-episode step never asks for it (nor, then, for scipy)."""
        return layouts.make_layout(self.network, self.noise, self.ops)

    def _bind(self, noise: Any, state_dim: int) -> BoundNoise:
        """``noise`` bound to the network, checked against what the back end runs."""
        network, ops = self.network, self.ops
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
        if noise.kind not in ops.noise_kinds:
            raise ValueError(
                f"backend={ops.name!r} covers scalar intensities sigma_e (HomogeneousNoise, "
                f"ChannelNoise); found a {noise.kind} noise model: use backend='numpy' or "
                "'torch'"
            )
        if noise.kind == "function" and not ops.supports_function_noise:
            warnings.warn(
                f"FunctionNoise is a numpy callable: on backend={ops.name!r} every substep "
                "copies the relative states to the host, calls it, and copies the result back",
                UserWarning,
                stacklevel=3,
            )
        return noise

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
        return streams.spawn_generators(self.ops, seed, count)

    def _generator_kind(self, rngs: Sequence[Any]) -> str:
        """``"torch"`` (the back end's own generators) or ``"numpy"``."""
        return "torch" if streams.generator_kind(self.ops, rngs) else "numpy"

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
        return streams.draw_normals(self.ops, self.num_brownian, rngs, batch, substeps, out)

    # ------------------------------------------------------------ integrate
    def integrate(
        self, x: Any, dt: float, normals: Any, **options: Unpack[contract.IntervalOptions]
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

        Other Parameters
        ----------------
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
        return euler.run_interval(self, contract.check_interval(self, x, dt, normals, options))

    def step(
        self,
        x: Any,
        dt: float,
        substeps: int,
        rngs: Any,
        **options: Unpack[contract.IntervalOptions],
    ) -> IntervalResult:
        """Draw the interval's normals from ``rngs`` and :meth:`integrate`.

        Normals are drawn a few substeps at a time into a small reused buffer
        and consumed while they are still in cache; the streams are the same as
        one :meth:`draw_normals` call for the whole interval.  ``options``
        (``gain``, ``gain_matrix``, ``noise_scale``, ``drive``, ``measure``,
        ``channel_weight``) are those of :meth:`integrate`.
        """
        substeps = contract.check_substeps(substeps)
        if self._kernel is not None:  # small batches: the whole interval at once
            normals = self.draw_normals(rngs, np.shape(x)[0], substeps)
        else:
            normals = streams.NormalStream(self, rngs, np.shape(x)[0], substeps)
        return self.integrate(x, dt, normals, **options)
