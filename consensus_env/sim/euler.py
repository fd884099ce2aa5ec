"""The Euler-Maruyama loop of one control interval, on checked arguments.

One substep of length ``h`` with increments ``dW_c ~ N(0, h)`` (channel ``e``
uses ``c = brownian_index[e]``)::

    r_e   = x_{j(e)} - x_{i(e)}                                (gather)
    m_e   = r_e h + f_e(r_e) dW_{c(e)}                         (measurement increment)
    x_i  += K_i sum_{e: i(e) = i} a_e m_e                      (scatter)

Without measurements, scalar noise runs the split form of the same step,
``sum_e a_e r_e (h + sigma_e dW_e) = -h (L x)_i + sum_e a_e sigma_e r_e dW_e``,
with ``h``, ``sigma_e sqrt(h)`` and a common ``k`` folded into two fixed
operators.  :func:`run_interval` takes an
:class:`~consensus_env.sim.contract.IntervalCall` (nothing here checks input)
and runs it on the integrator's layout, or in the compiled kernel of a back end
with the ``compiled_interval_kernel`` capability.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from consensus_env.sim.contract import IntervalCall
from consensus_env.sim.results import IntervalResult

__all__ = ["run_compiled", "run_interval"]


class _Buffers:
    """The working arrays of one interval in the layout's internal form."""

    def __init__(self, sde: Any, call: IntervalCall) -> None:
        ops, lay, b, n = sde.ops, sde._layout, call.batch, sde.state_dim
        self.state = lay.to_internal(call.x)
        self.start = ops.copy(self.state)
        self.acc = ops.zeros(lay.channel_shape(b, n)) if call.measure else None
        self.rel = ops.empty(lay.channel_shape(b, n))
        self._ops, self._coef_shape = ops, lay.coef_shape(b)
        ns = call.noise_scale
        if ns is not None and np.all(ns == 1):
            ns = None
        self.scale = None if ns is None else lay.path_vector(ops.from_numpy(ns))
        cw = call.channel_weight
        if cw is not None:
            cw = ops.from_numpy(cw if lay.path_axis == 0 else np.ascontiguousarray(cw.T))
        self.cw = cw
        h = float(call.dt) / call.substeps
        self.push = None if call.drive is None else lay.to_internal(call.drive) * h
        # A common scalar gain is folded into the operators (one pass less).
        self.folded = call.kind == "scalar" and np.ndim(call.k) == 0
        self.kf = float(call.k) if self.folded else 1.0
        self.k_int = None if self.folded else lay.gain(call.kind, ops.from_numpy(call.k))
        #: The whole interval as one call (device generators refilling one buffer), if any.
        self.bound: Callable[[], None] | None = None

    @functools.cached_property
    def coef(self) -> Any:
        """Per-channel coefficients (allocated by the loops that use them)."""
        return self._ops.empty(self._coef_shape)

    @functools.cached_property
    def v(self) -> Any:
        """Per-agent increments, laid out like the state (allocated on first use)."""
        return self._ops.empty(tuple(self.state.shape))


def _split_advance(sde: Any, call: IntervalCall, w: _Buffers, h: float) -> Callable | None:
    """Split-form substep ``advance(z)`` (or the fused one), or ``None`` when the
    split form does not apply; sets ``w.bound`` to a whole-interval runner when
    device generators refill one fixed buffer."""
    lay, sig, sqrt_h = sde._layout, sde.noise.sigma, np.sqrt(h)
    if not (sde.noise.kind == "scalar" and w.acc is None and w.scale is None and w.cw is None):
        return None
    state, push, kf = w.state, w.push, w.kf
    noise_op = lay.scatter_operator(kf * sqrt_h, sig)
    flow_op = lay.flow_operator(kf * h)
    flow = sde.ops.empty(tuple(state.shape))
    stream = call.stream
    if w.folded and stream is not None and stream.native and push is None and lay.bidx is None:
        # device generators: each substep's normals go into one fixed buffer
        # that the substeps read in place (no per-substep views).
        buf, draw = stream.native_buffer()
        run = lay.split_substep(w, flow, (kf * sqrt_h, sig, kf * h), normals=buf)
        w.bound = lambda: run(call.substeps, draw)
        return None
    if w.folded:
        fused = lay.split_substep(w, flow, (kf * sqrt_h, sig, kf * h))
        if push is None:
            return fused  # x += sum_e a_e sigma_e sqrt(h) r_e z_e k - h k L x

        def advance_fused(z: Any) -> None:
            fused(z)
            state.__iadd__(push)

        return advance_fused
    rel, v, expand = w.rel, w.v, lay.expand
    folded, kind, k_int, apply_gain = w.folded, call.kind, w.k_int, lay.apply_gain
    gather, scatter_noise = lay.bind_gather(state, rel), lay.bind_scatter(rel, v, noise_op)
    scatter_flow = lay.bind_scatter(state, flow, flow_op)

    def advance(z: Any) -> None:
        gather()  # r_e = x_j - x_i
        rel.__imul__(expand(z))
        scatter_noise()  # sum_e a_e sigma_e sqrt(h) r_e z_e (k)
        scatter_flow()  # -h L x (k)
        v.__iadd__(flow)
        state.__iadd__(v if folded else apply_gain(kind, k_int, v))  # K v
        if push is not None:
            state.__iadd__(push)

    return advance


def _increment(sde: Any, w: _Buffers, h: float, batch: int) -> Callable[[Any], Any]:
    """``z -> m``: the measurement increments ``m_e`` of the gathered ``rel``, in place."""
    ops, lay, noise = sde.ops, sde._layout, sde.noise
    rel, coef, scale, cw, expand = w.rel, w.coef, w.scale, w.cw, lay.expand
    sqrt_h = np.sqrt(h)
    if noise.kind == "scalar":
        # sigma_e sqrt(h): a scalar for homogeneous noise, else laid out like coef
        # (broadcasting a short per-channel vector inside the loop is slow).
        sig = lay.channel_scale(sqrt_h, batch)

        def scalar(z: Any) -> Any:  # m_e = r_e (h + sigma_e dW_e)
            ops.multiply(z, sig, out=coef)
            if scale is not None:
                coef.__imul__(scale)
            coef.__iadd__(h)
            if cw is not None:
                coef.__imul__(cw)
            rel.__imul__(expand(coef))
            return rel

        return scalar

    def general(z: Any) -> Any:  # m_e = r_e h + f_e(r_e) dW_e
        f = lay.intensity(rel, noise)
        ops.multiply(z, sqrt_h, out=coef)
        if scale is not None:
            coef.__imul__(scale)
        f.__imul__(expand(coef))
        rel.__imul__(h)
        rel.__iadd__(f)
        if cw is not None:
            rel.__imul__(expand(cw))
        return rel

    return general


def _general_advance(sde: Any, call: IntervalCall, w: _Buffers, h: float) -> Callable:
    """The measured (or non-scalar-noise) substep ``advance(z)``."""
    lay, state, rel, v, acc, push = sde._layout, w.state, w.rel, w.v, w.acc, w.push
    gather = lay.bind_gather(state, rel)
    scatter = lay.bind_scatter(rel, v, lay.scatter_operator(w.kf))
    folded, kind, k_int, apply_gain = w.folded, call.kind, w.k_int, lay.apply_gain
    if (
        sde.noise.kind == "scalar"
        and w.scale is None
        and w.cw is None
        and acc is not None
        and push is None
        and folded
    ):
        # The common measured step, the increment of _increment inlined:
        # m_e = r_e (h + sigma_e dW_e), accumulated and scattered.
        multiply, sig = sde.ops.multiply, lay.channel_scale(np.sqrt(h), call.batch)
        coef = w.coef
        coef_n = lay.expand(coef)

        def measured(z: Any) -> None:
            gather()  # r_e = x_j - x_i
            multiply(z, sig, out=coef)
            coef.__iadd__(h)
            rel.__imul__(coef_n)
            acc.__iadd__(rel)
            scatter()  # sum_e a_e m_e into receivers (k)
            state.__iadd__(v)

        return measured
    increment = _increment(sde, w, h, call.batch)

    def advance(z: Any) -> None:
        gather()  # r_e = x_j - x_i
        incr = increment(z)
        if acc is not None:
            acc.__iadd__(incr)
        scatter()  # sum_e a_e m_e into receivers (k)
        state.__iadd__(v if folded else apply_gain(kind, k_int, v))  # K v
        if push is not None:
            state.__iadd__(push)

    return advance


def run_interval(sde: Any, call: IntervalCall) -> IntervalResult:
    """One checked interval on ``sde``'s layout (or its compiled kernel)."""
    if sde._kernel is not None:
        normals = np.concatenate(list(call.chunks)) if call.stream else call.normals
        return run_compiled(sde, call, normals)
    ops, lay = sde.ops, sde._layout
    h = float(call.dt) / call.substeps
    w = _Buffers(sde, call)
    advance = _split_advance(sde, call, w, h)
    if advance is None and w.bound is None:
        advance = _general_advance(sde, call, w, h)
    channel_normals = lay.channel_normals
    # Overflow is possible only on paths that blow up; they are flagged below.
    with ops.quiet():
        if w.bound is not None:
            w.bound()
        else:
            for chunk in call.chunks:
                for slab in chunk:
                    advance(channel_normals(slab))  # dW_c(e) / sqrt(h), coef layout
        peak = lay.peak(w.state)
    return _finish(sde, call, w, peak)


def _finish(sde: Any, call: IntervalCall, w: _Buffers, peak: Any) -> IntervalResult:
    """Flag and restore diverged paths; results in the caller's array kind."""
    ops, lay, state, acc = sde.ops, sde._layout, w.state, w.acc
    diverged = ~(peak <= sde.blowup)  # NaN compares False -> diverged
    if diverged.any():
        lay.restore(state, w.start, diverged)
        if acc is not None:
            lay.zero_paths(acc, diverged)
    measurements = None
    if acc is not None:
        acc /= call.dt
        measurements = lay.from_internal(acc)
    state = lay.from_internal(state)
    if not call.native and not ops.host_arrays:
        state, diverged = ops.to_numpy(state), ops.to_numpy(diverged)
        if measurements is not None:
            measurements = ops.to_numpy(measurements)
    return IntervalResult(state=state, measurements=measurements, diverged=diverged)


def run_compiled(sde: Any, call: IntervalCall, normals: np.ndarray) -> IntervalResult:
    """The interval in the compiled kernel of :mod:`consensus_env.sim.backends.numba_kernel`."""
    x, k, batch = call.x, call.k, call.batch
    n_agents, dtype = sde.network.num_agents, sde.dtype
    h = float(call.dt) / call.substeps
    gains = np.empty((batch, n_agents), dtype=dtype)
    if k.ndim == 3:  # (N, 1, B) agent-major from normalise_gain
        gains[...] = k[:, 0, :].T
    else:
        gains[...] = k[:, None] if k.ndim == 1 else k
    net, noise = sde.network, sde.noise
    cached = getattr(sde, "_kernel_args", None)
    if cached is None or cached[-1].shape[0] != batch:
        sde._kernel_args = cached = (
            net.senders.astype(np.int64),
            net.receivers.astype(np.int64),
            net.weights.astype(dtype),
            noise.sigma.astype(dtype),
            noise.brownian_index.astype(np.int64),
            np.zeros((batch, n_agents, sde.state_dim), dtype),  # no drive
            np.ones(batch, dtype),  # unit noise scale
        )
    snd, rcv, w, sig, bidx, no_drive, unit = cached
    state = np.array(x, dtype=dtype, order="C")
    scale = unit if call.noise_scale is None else call.noise_scale.astype(dtype)
    drive = call.drive
    push = no_drive if drive is None else np.ascontiguousarray(drive, dtype=dtype)
    meas = np.zeros((batch, snd.shape[0], sde.state_dim), dtype=dtype)
    diverged = np.zeros(batch, dtype=bool)
    z = np.ascontiguousarray(normals, dtype=dtype)
    measure = call.measure
    sde._kernel(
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
        sde.blowup,
        diverged,
    )
    if measure:
        meas /= call.dt
    return IntervalResult(state=state, measurements=meas if measure else None, diverged=diverged)
