"""Random streams of the integrator: which generator draws which normals.

Standard normals for an interval are drawn up front from one or several
generators: each generator owns a contiguous block of rows and draws
``(substeps, rows, C)`` in one call, which is the same stream as drawing
``(rows, C)`` substep by substep.  Hence a path's increments depend only on its
generator, not on how intervals or batches are split, and the number of draws
never depends on the gain (common random numbers).  A back end with the
``native_generator`` capability (torch) draws on its device, one ``(C, rows)``
block per substep and generator, so its streams too do not depend on how
substeps are split into intervals; numpy generators give the same normals on
every back end.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from consensus_env.sim.backends.protocol import Ops
from consensus_env.sim.backends.torch_ops import is_torch_tensor

__all__ = [
    "CHUNK_NORMALS",
    "NormalStream",
    "as_generators",
    "block_generators",
    "draw_normals",
    "generator_kind",
    "spawn_generators",
]

#: Normals drawn per chunk by :meth:`ConsensusSDE.step` (about 1 MB of float64).
CHUNK_NORMALS = 1 << 17


def as_generators(rngs: Any) -> Sequence[Any]:
    """One generator or a sequence of them, as a sequence."""
    if isinstance(rngs, np.random.Generator) or not isinstance(rngs, Sequence):
        return (rngs,)
    return rngs


def generator_kind(ops: Ops, rngs: Sequence[Any]) -> bool:
    """Whether ``rngs`` are the back end's own generators (else numpy generators).

    Raises
    ------
    TypeError
        A generator of neither kind, or a mix of the two kinds.
    ValueError
        A native generator on another device type.
    """
    kinds = set()
    for g in rngs:
        if isinstance(g, np.random.Generator):
            kinds.add(False)
        elif ops.native_generator and ops.is_native_generator(g):
            kinds.add(True)
        else:
            raise TypeError(
                f"rngs must be {' or '.join(ops.generator_names)} objects "
                f"(backend={ops.name!r}), found {type(g).__name__}"
            )
    if len(kinds) > 1:
        raise TypeError("rngs mixes numpy and torch generators; use one kind")
    return kinds.pop() if kinds else False


def spawn_generators(ops: Ops, seed: Any, count: int) -> list[Any]:
    """``count`` generators; child ``b`` from ``SeedSequence(seed).spawn(count)[b]``."""
    return [ops.generator(c) for c in np.random.SeedSequence(seed).spawn(int(count))]


def block_generators(ops: Ops, seed: Any, blocks: int) -> list[Any]:
    """One generator per path block ``b``, from ``SeedSequence(seed, spawn_key=(b,))``."""
    root = np.random.SeedSequence(seed)
    return [
        ops.generator(np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, b)))
        for b in range(blocks)
    ]


def _split_rows(groups: int, batch: int) -> int:
    if groups == 0 or batch % groups:
        raise ValueError(f"{groups} generators cannot split a batch of {batch} rows evenly")
    return batch // groups


def _draw_native(ops: Ops, rngs: Sequence[Any], shape: tuple[int, int, int], out: Any) -> Any:
    """Device generators: substep by substep, each its ``(C, rows)`` block."""
    substeps, batch, c = shape
    rows = batch // len(rngs)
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


def _draw_host(
    rngs: Sequence[Any], shape: tuple[int, int, int], dtype: np.dtype, out: Any
) -> np.ndarray:
    """numpy generators: each its ``(substeps, rows, C)`` block in one call."""
    substeps, batch, c = shape
    rows = batch // len(rngs)
    if out is None:
        out = np.empty(shape, dtype=dtype)
    elif (
        not isinstance(out, np.ndarray)
        or out.shape != shape
        or out.dtype != dtype
        or not out.flags.c_contiguous
    ):
        raise ValueError(
            f"out must be a C-contiguous {dtype} array of shape {shape}, found "
            f"{getattr(out, 'dtype', type(out).__name__)} {np.shape(out)}"
        )
    if len(rngs) == 1:
        rngs[0].standard_normal(out=out, dtype=dtype)
        return out
    buf = np.empty((substeps, rows, c), dtype=dtype)
    for g, rng in enumerate(rngs):
        rng.standard_normal(out=buf, dtype=dtype)
        out[:, g * rows : (g + 1) * rows, :] = buf
    return out


def draw_normals(
    ops: Ops, num_brownian: int, rngs: Any, batch: int, substeps: int, out: Any = None
) -> Any:
    """Standard normals of shape ``(substeps, batch, C)``; see
    :meth:`consensus_env.sim.dynamics.ConsensusSDE.draw_normals`."""
    rngs = as_generators(rngs)
    native = generator_kind(ops, rngs)
    _split_rows(len(rngs), batch)
    shape = (substeps, batch, num_brownian)
    if native:
        return _draw_native(ops, rngs, shape, out)
    return _draw_host(rngs, shape, ops.np_dtype, out)


class NormalStream:
    """The normals of one interval, drawn in cache-sized chunks of substeps.

    Each generator draws its rows substep-major, so the concatenated chunks
    equal one :func:`draw_normals` call for the whole interval.  ``sde`` holds
    the reused buffer (``sde._buffer``) and draws (``sde.draw_normals``).
    """

    def __init__(self, sde: Any, rngs: Any, batch: int, substeps: int) -> None:
        rngs = as_generators(rngs)
        self.native = generator_kind(sde.ops, rngs)
        if not rngs or batch % len(rngs):
            raise ValueError(f"{len(rngs)} generators cannot split a batch of {batch} rows evenly")
        self.sde, self.rngs, self.batch, self.substeps = sde, rngs, batch, substeps
        per = max(1, batch * sde.num_brownian)
        self.chunk = max(1, min(substeps, CHUNK_NORMALS // per))

    def __iter__(self) -> Iterator[Any]:
        if self.native:
            yield from self._native_slabs()
            return
        sde, shape = self.sde, (self.chunk, self.batch, self.sde.num_brownian)
        buf = sde._buffer
        if buf is None or tuple(buf.shape) != shape or is_torch_tensor(buf) != self.native:
            buf = sde._buffer = np.empty(shape, sde.dtype)
        done = 0
        while done < self.substeps:
            m = min(self.chunk, self.substeps - done)
            yield sde.draw_normals(self.rngs, self.batch, m, out=buf[:m])
            done += m

    def native_buffer(self) -> tuple[Any, Callable[[], None]]:
        """The ``(C, batch)`` buffer of one substep's normals and the call that fills it.

        Each call draws exactly what :func:`draw_normals` draws for one substep
        (every generator its ``(C, rows)`` block).
        """
        sde, c, batch = self.sde, self.sde.num_brownian, self.batch
        buf = sde._buffer
        if buf is None or not sde.ops.native(buf) or tuple(buf.shape) != (c, batch):
            buf = sde._buffer = sde.ops.empty((c, batch))
        if len(self.rngs) == 1:
            return buf, functools.partial(buf.normal_, generator=self.rngs[0])
        rows = batch // len(self.rngs)
        blocks = [(buf[:, g * rows : (g + 1) * rows], gen) for g, gen in enumerate(self.rngs)]

        def draw() -> None:
            for block, gen in blocks:
                block.normal_(generator=gen)

        return buf, draw

    def _native_slabs(self) -> Iterator[Any]:
        """One substep at a time: exactly what :func:`draw_normals` draws."""
        buf, draw = self.native_buffer()
        slab = (buf.T,)
        for _ in range(self.substeps):
            draw()
            yield slab
