"""The contract of :meth:`~consensus_env.sim.dynamics.ConsensusSDE.integrate`: every
argument checked and normalised before the loop runs.

:func:`check_interval` turns one call into an :class:`IntervalCall` (shapes,
dtypes, devices, finiteness, the gain form of
:func:`consensus_env.model.gains.parse_gain`, and what the back end's declared
capabilities cover), so that :mod:`consensus_env.sim.euler` runs on arguments
it never has to check again.  Bad input raises ``ValueError`` or ``TypeError``
naming the argument, the expectation and what was found.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np

from consensus_env.model.gains import parse_gain
from consensus_env.sim.backends.protocol import Ops
from consensus_env.sim.backends.torch_ops import is_torch_tensor
from consensus_env.sim.streams import NormalStream

__all__ = [
    "IntervalCall",
    "IntervalOptions",
    "all_finite",
    "check_interval",
    "check_real_array",
    "check_substeps",
    "io_mode",
    "normalise_gain",
]


@dataclass
class IntervalCall:
    """One checked interval: the arguments of the loop, in the working dtype.

    ``chunks`` iterates over ``(s, batch, C)`` normals of the back end; ``gain``
    is ``(form, k)`` in the integrator's agent-major broadcasting form.
    """

    x: Any
    native: bool
    batch: int
    substeps: int
    chunks: Iterable[Any]
    stream: NormalStream | None
    normals: Any
    dt: Any  # as given (> 0, finite)
    kind: str
    k: np.ndarray
    noise_scale: np.ndarray | None
    drive: Any
    measure: bool
    channel_weight: np.ndarray | None


def check_real_array(a: Any, what: str) -> None:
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


def all_finite(a: Any) -> bool:
    """Whether every entry of the array or tensor ``a`` is finite."""
    if is_torch_tensor(a):
        return bool(a.isfinite().all())
    return bool(np.all(np.isfinite(np.asarray(a, dtype=np.float64))))


def check_substeps(substeps: Any) -> int:
    """``substeps`` as a positive int (``TypeError`` / ``ValueError`` otherwise)."""
    if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer):
        raise TypeError(f"substeps must be an integer, found {substeps!r}")
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, found {substeps}")
    return int(substeps)


def io_mode(ops: Ops, arrays: dict[str, Any]) -> bool:
    """Whether the call is native (tensors in and out) on the back end ``ops``.

    Rejects torch tensors on a back end of numpy arrays, and a mix of numpy
    arrays and torch tensors on the torch back end (nothing is converted
    silently).
    """
    torch = sys.modules.get("torch")
    if torch is None:  # no tensor can exist before torch is imported
        return False
    tensors = [k for k, v in arrays.items() if isinstance(v, torch.Tensor)]
    if ops.host_arrays:
        if tensors:
            raise TypeError(
                f"{', '.join(tensors)} is a torch.Tensor but this ConsensusSDE has "
                f"backend={ops.name!r}; pass numpy arrays or build it with "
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
            ops.check_device(k, arrays[k])
    elif tensors:
        raise TypeError(
            f"x is a numpy array but {', '.join(tensors)} is a torch.Tensor; pass all "
            "arrays as torch tensors or all as numpy arrays"
        )
    return native


def normalise_gain(
    gain: Any, gain_matrix: Any, *, num_agents: int, state_dim: int, batch: int, dtype: np.dtype
) -> tuple[str, np.ndarray]:
    """A gain (checked by :func:`~consensus_env.model.gains.parse_gain`) in internal
    agent-major broadcasting form: ``"scalar"`` (a number, ``(batch,)`` or
    ``(N, 1, batch)``), ``"matrix"``, ``"path_matrix"`` or ``"agent_matrix"``."""
    form, g = parse_gain(
        gain, gain_matrix, num_agents=num_agents, state_dim=state_dim, batch=batch
    )
    if form == "path_agent":
        return "scalar", np.ascontiguousarray(g.T[:, None, :], dtype=dtype)
    if form in ("scalar", "path"):
        return "scalar", g.astype(dtype)  # (batch,) broadcasts over (N, n, B)
    if form == "path_agent_matrix":
        return "agent_matrix", g.astype(dtype)
    return form, g.astype(dtype)  # "matrix" or "path_matrix"


def _host(ops: Ops, a: Any) -> Any:
    """A (small) tensor argument as numpy for validation."""
    return ops.to_numpy(a) if is_torch_tensor(a) else a


def _three_axes(a: Any, native: bool, tail: tuple[int, int], what: str, spelt: str) -> Any:
    """``a`` (as numpy unless ``native``) of shape ``(*, *tail)``, else a ``ValueError``."""
    if not native:
        a = np.asarray(a)
    if a.ndim != 3 or tuple(a.shape[1:]) != tail:
        raise ValueError(f"{what} must have shape {spelt}, found {tuple(a.shape)}")
    return a


def _check_state(x: Any, native: bool, num_agents: int, n: int) -> Any:
    """The state, ``(batch, N, n)`` real with ``batch >= 1``."""
    x = _three_axes(
        x, native, (num_agents, n), "state", f"(batch, N, n) = (batch, {num_agents}, {n})"
    )
    check_real_array(x, "state")
    if x.shape[0] == 0:
        raise ValueError("state must hold at least one path (batch >= 1), found batch 0")
    return x


def _check_normals(
    ops: Ops, normals: Any, native: bool, batch: int, num_brownian: int
) -> tuple[int, Iterable[Any], NormalStream | None, Any]:
    """``(substeps, chunks, stream, normals)`` of given normals or a stream of them;
    ``chunks`` yields arrays of the back end (numpy normals copied to it)."""
    stream = None
    if isinstance(normals, NormalStream):
        if normals.native != native:
            raise TypeError(
                "torch generators draw tensors: the state must then be a torch tensor "
                "(and numpy generators go with numpy states)"
            )
        stream, substeps, chunks = normals, normals.substeps, iter(normals)
    else:
        spelt = f"(substeps, batch, C) = (S, {batch}, {num_brownian})"
        normals = _three_axes(normals, native, (batch, num_brownian), "normals", spelt)
        substeps, chunks = normals.shape[0], iter((normals,))
    if not native and not ops.host_arrays:
        chunks = (ops.from_numpy(c) for c in chunks)
    return substeps, chunks, stream, normals


def _check_noise_scale(ops: Ops, dtype: np.dtype, batch: int, noise_scale: Any) -> Any:
    """``noise_scale`` as a finite ``(batch,)`` host array (or ``None``)."""
    if noise_scale is None:
        return None
    noise_scale = np.asarray(_host(ops, noise_scale), dtype=dtype)
    if noise_scale.shape != (batch,) or not np.all(np.isfinite(noise_scale)):
        raise ValueError(
            f"noise_scale must be finite with shape (batch,) = ({batch},), found "
            f"{noise_scale.shape}"
        )
    return noise_scale


def _check_channel_weight(
    ops: Ops, dtype: np.dtype, batch: int, num_channels: int, cw: Any
) -> Any:
    """``channel_weight`` as a ``(batch, E)`` host array ``>= 0`` (or ``None``)."""
    if cw is None:
        return None
    cw = np.asarray(_host(ops, cw), dtype=dtype)
    if cw.shape != (batch, num_channels) or not np.all(cw >= 0):
        raise ValueError(
            f"channel_weight must be >= 0 with shape (batch, E) = ({batch}, "
            f"{num_channels}), found {cw.shape}"
        )
    if not ops.supports_channel_weight:
        raise ValueError(f"channel_weight is not supported by the {ops.name} backend")
    return cw


class IntervalOptions(TypedDict, total=False):
    """The keyword options of :meth:`ConsensusSDE.integrate` and :meth:`ConsensusSDE.step`."""

    gain: Any
    gain_matrix: Any
    noise_scale: Any
    drive: Any
    measure: bool
    channel_weight: Any


_OPTIONS = frozenset(IntervalOptions.__annotations__)


def check_interval(
    sde: Any, x: Any, dt: float, normals: Any, options: Mapping[str, Any]
) -> IntervalCall:
    """Check and normalise one :meth:`ConsensusSDE.integrate` call on ``sde``.

    A call like the previous one (state of the same array type, shape, dtype and
    device, the same plain-number gain, no other array option) reuses that
    call's checked gain and skips the checks its equality already implies
    (:func:`_repeat_call`); anything else runs every check.
    """
    call = _repeat_call(sde, x, dt, normals, options)
    if call is not None:
        return call
    call = _check_interval(sde, x, dt, normals, options)
    _remember(sde, call, options)
    return call


def _gain_key(g: Any) -> tuple[Any, ...] | None:
    """``g`` as a hashable key when it is one number (a plain ``int``/``float`` or a
    0-d numpy array), else ``None``; the sign of a zero is part of the key."""
    if g is None:
        return (None,)
    t = type(g)
    if t is np.ndarray and g.ndim == 0 and g.dtype.kind in "fi":
        t, g = (t, g.dtype), g.item()
    elif t is not float and t is not int:
        return None
    return (t, g, math.copysign(1.0, g) if g == 0 else 1.0)


def _only_gain(options: Mapping[str, Any]) -> bool:
    """Whether every option but ``gain`` and ``measure`` is a known one left at ``None``."""
    for key, value in options.items():
        if key != "gain" and key != "measure" and (value is not None or key not in _OPTIONS):
            return False
    return True


def _remember(sde: Any, call: IntervalCall, options: Mapping[str, Any]) -> None:
    """Keep what a repeat of this checked call needs (see :func:`_repeat_call`)."""
    key = _gain_key(options.get("gain"))
    x, normals = call.x, call.normals
    stream = call.stream is not None
    if not (
        key is not None
        and _only_gain(options)
        and (stream or (not call.native and type(normals) is np.ndarray))
        and (type(x) is np.ndarray or call.native)
    ):
        sde._call_memo = None
        return
    device = getattr(x, "device", None)
    # plain data only: no arrays of the call, no generators (nothing kept alive)
    checked = (call.native, call.batch, call.kind, call.k)
    sde._call_memo = (key, type(x), tuple(x.shape), x.dtype, device, checked)


def _repeat_call(
    sde: Any, x: Any, dt: Any, normals: Any, options: Mapping[str, Any]
) -> IntervalCall | None:
    """The checked call when it repeats the remembered one, else ``None``.

    Equal state type, shape and dtype (and device and no autograd for a tensor)
    imply every state check; an equal one-number gain its checked form; the
    normals are checked as always, and ``dt`` falls back to the full checks
    unless it is a positive finite float.
    """
    memo = sde.__dict__.get("_call_memo")
    if memo is None:
        return None
    key, x_type, shape, dtype, device, (native, batch, kind, k) = memo
    if (
        type(x) is not x_type
        or type(dt) is not float
        or not (dt > 0 and math.isfinite(dt))
        or x.dtype != dtype
        or tuple(x.shape) != shape
        or _gain_key(options.get("gain")) != key
        or not _only_gain(options)
    ):
        return None
    if native and (x.device != device or x.requires_grad):
        return None
    if isinstance(normals, NormalStream):
        if normals.native != native:
            return None
    elif native or type(normals) is not np.ndarray:
        return None
    substeps, chunks, stream, normals = _check_normals(
        sde.ops, normals, native, batch, sde.num_brownian
    )
    return IntervalCall(
        x,
        native,
        batch,
        substeps,
        chunks,
        stream,
        normals,
        dt,
        kind,
        k,
        None,
        None,
        bool(options.get("measure", False)),
        None,
    )


def _check_interval(
    sde: Any, x: Any, dt: float, normals: Any, options: Mapping[str, Any]
) -> IntervalCall:
    """Every check of :func:`check_interval`."""
    unknown = sorted(set(options) - _OPTIONS)
    if unknown:
        raise TypeError(
            f"integrate() got unexpected keyword argument(s) {', '.join(unknown)}; it takes "
            f"{', '.join(IntervalOptions.__annotations__)}"
        )
    gain, gain_matrix = options.get("gain"), options.get("gain_matrix")
    noise_scale, drive = options.get("noise_scale"), options.get("drive")
    measure = options.get("measure", False)
    ops, net = sde.ops, sde.network
    stream = isinstance(normals, NormalStream)
    arrays = {"x": x, "normals": None if stream else normals, "gain": gain}
    arrays |= {"gain_matrix": gain_matrix, "noise_scale": noise_scale, "drive": drive}
    native = io_mode(ops, arrays)
    x = _check_state(x, native, net.num_agents, sde.state_dim)
    if drive is not None:
        if not native:
            drive = np.asarray(drive)
        check_real_array(drive, "drive")
    batch = x.shape[0]
    substeps, chunks, stream_obj, normals = _check_normals(
        ops, normals, native, batch, sde.num_brownian
    )
    if not (dt > 0 and np.isfinite(dt)):
        raise ValueError(f"dt must be > 0 and finite, found {dt}")
    kind, k = normalise_gain(
        _host(ops, gain),
        _host(ops, gain_matrix),
        num_agents=net.num_agents,
        state_dim=sde.state_dim,
        batch=batch,
        dtype=sde.dtype,
    )
    noise_scale = _check_noise_scale(ops, sde.dtype, batch, noise_scale)
    if drive is not None and (not all_finite(drive) or tuple(drive.shape) != tuple(x.shape)):
        raise ValueError(
            f"drive must be finite with the state's shape {tuple(x.shape)}, found "
            f"{tuple(np.shape(drive))}"
        )
    cw = _check_channel_weight(
        ops, sde.dtype, batch, net.num_channels, options.get("channel_weight")
    )
    if kind != "scalar" and not ops.supports_gain_matrix:
        raise ValueError(
            f"backend={ops.name!r} covers scalar gains (common, per path or per agent); "
            "gain_matrix needs backend='numpy' or 'torch'"
        )
    return IntervalCall(
        x,
        native,
        batch,
        substeps,
        chunks,
        stream_obj,
        normals,
        float(dt),
        kind,
        k,
        noise_scale,
        drive,
        bool(measure),
        cw,
    )
