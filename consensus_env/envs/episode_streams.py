"""The per-episode random streams of a batch of episodes, drawn in one pass.

Stream contract
---------------
Episode ``b`` of an :class:`~consensus_env.envs.episode_batch.EpisodeBatch`
owns one :class:`numpy.random.Generator` (seeded from the episode's own seed;
the vector env seeds sub-env ``i`` with ``seed + i``).  Everything random in
the episode comes from it, in a fixed order: at reset ``sigma`` (if drawn),
the graph (if redrawn), the initial state, then the normals of the sensing
interval; at every step the ``S x C`` standard normals of the interval
(``S`` substeps, ``C`` Brownian motions), in C order ``z[s, c]``, always the
same count whatever the action.  No draw depends on another episode, so an
episode's trajectory does not depend on which episodes share its batch, nor
on the array back end (torch integrates the same numpy draws);
``tests/envs/test_vector.py`` checks the first on both back ends.

:func:`episode_normals` draws one interval for the whole batch with these
streams: each generator fills its episode's contiguous ``(S, C)`` slab, and
one transposing copy gives the integrator's ``(S, B, C)`` layout.  The
numbers are those of
:meth:`~consensus_env.sim.dynamics.ConsensusSDE.draw_normals` with one
generator per row, draw for draw; it saves that loop's strided copy per
episode (a thousand small copies a step at 1,024 episodes).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["episode_normals"]


def episode_normals(
    rngs: Sequence[np.random.Generator], substeps: int, channels: int, dtype: type = np.float64
) -> np.ndarray:
    """Standard normals of one interval, shape ``(substeps, len(rngs), channels)``.

    Row ``b`` is ``rngs[b].standard_normal((substeps, channels))``: the
    stream contract of the module docstring.

    Parameters
    ----------
    rngs : sequence of numpy Generators
        One per episode, in batch order.
    substeps, channels : int
        ``S`` and ``C``.
    dtype : numpy float dtype
        The integrator's precision (float64 or float32, as numpy draws them).
    """
    for name, v in (("substeps", substeps), ("channels", channels)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise ValueError(f"{name} must be an integer >= 0, found {v!r}")
    slabs = np.empty((len(rngs), substeps, channels), dtype=dtype)
    for b, rng in enumerate(rngs):
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rngs[{b}] must be a numpy Generator, found {type(rng).__name__}")
        rng.standard_normal(out=slabs[b], dtype=dtype)
    return np.ascontiguousarray(slabs.transpose(1, 0, 2))
