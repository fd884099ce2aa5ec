"""The Monte Carlo driver: :func:`simulate` runs many paths of the closed loop
through :class:`~consensus_env.sim.sde.ConsensusSDE` with memory bounded by what
is recorded (``||delta(t)||^2`` and the network average per path and record)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.sim.backends.protocol import Ops
from consensus_env.sim.backends.registry import backend_class
from consensus_env.sim.results import SimulationResult
from consensus_env.sim.sde import ConsensusSDE, GainLike
from consensus_env.sim.streams import block_generators

__all__ = ["MAX_SIMULATION_STEPS", "simulate"]

#: Default bound on Euler-Maruyama steps per path in :func:`simulate`.
MAX_SIMULATION_STEPS = 10**7


def _check_run(paths: Any, block_paths: Any, horizon: float, dt: float, max_steps: int) -> None:
    """The run's sizes: positive integers, ``0 < dt <= horizon``, at most ``max_steps``."""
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


def _check_x0(x0: Any, paths: int, n_agents: int, n: int) -> np.ndarray | None:
    """``x0`` as a finite ``(N, n)`` or ``(paths, N, n)`` float64 array (or ``None``)."""
    if x0 is None:
        return None
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.shape not in ((n_agents, n), (paths, n_agents, n)):
        raise ValueError(
            f"x0 must have shape (N, n) = ({n_agents}, {n}) or (paths, N, n), found {x0.shape}"
        )
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 must be finite")
    return x0


@dataclass
class _Run:
    """One run's fixed data: the integrator, the schedule and the record arrays."""

    sde: ConsensusSDE
    paths: int
    block_paths: int
    dt: float
    record_steps: list[int]
    times: np.ndarray
    max_normals: int
    dis: np.ndarray
    avg: np.ndarray

    @classmethod
    def plan(
        cls,
        sde: ConsensusSDE,
        paths: int,
        block_paths: int,
        horizon: float,
        dt: float,
        record_every: int | None,
        max_normals: int,
    ) -> _Run:
        """Records at steps ``0, record_every, ...`` and the last (about 100 by default)."""
        steps = max(1, round(horizon / dt))
        if record_every is None:
            record_every = max(1, steps // 100)
        if record_every < 1:
            raise ValueError(f"record_every must be >= 1, found {record_every}")
        record_steps = [*range(0, steps, record_every), steps]
        times = np.array(record_steps, dtype=np.float64) * dt
        n_rec, n = len(record_steps), sde.state_dim
        dis, avg = np.empty((paths, n_rec)), np.empty((paths, n_rec, n))
        return cls(sde, paths, block_paths, dt, record_steps, times, max_normals, dis, avg)

    @property
    def ops(self) -> Ops:
        return self.sde.ops

    def record(self, idx: int, st: Any, lo: int, hi: int) -> None:
        """Record ``||delta||^2`` and the average of rows ``lo:hi`` at record ``idx``."""
        self.dis[lo:hi, idx], self.avg[lo:hi, idx] = self.ops.path_summaries(st[: hi - lo])


def _chunk_gain(
    run: _Run, g: Any, is_matrix: bool, t_now: float, lo: int, hi: int, rows: int
) -> Any:
    """The gain at time ``t_now`` for rows ``lo:hi``, padded to ``rows``."""
    if g is None:
        return None
    paths, ops, on_device = run.paths, run.ops, not run.ops.host_arrays
    n_agents, n = run.sde.network.num_agents, run.sde.state_dim
    arr = np.asarray(g(t_now) if callable(g) else g, dtype=np.float64)
    shared = arr.ndim < (3 if is_matrix else 1) or (
        arr.ndim == (4 if is_matrix else 2) and arr.shape[0] == 1 and paths > 1
    )  # a scalar, K, or per agent (1, N) / (1, N, n, n): the same for every path
    if shared:
        if on_device:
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
    return ops.from_numpy(part, ops.dtype) if on_device else part


def _initial_state(
    run: _Run, x0: np.ndarray | None, rngs: list[Any], lo: int, hi: int, rows: int
) -> Any:
    """Rows ``lo:hi`` of ``x0`` (padded to ``rows``), or i.i.d. normals per block."""
    sde, ops, bp = run.sde, run.ops, run.block_paths
    n_agents, n = sde.network.num_agents, sde.state_dim
    if x0 is None and ops.native_generator:
        state = ops.empty((rows, n_agents, n))
        for b, r in enumerate(rngs):
            ops.normal_(state[b * bp : (b + 1) * bp], r)
        return state
    if x0 is None:
        return np.concatenate([r.standard_normal((bp, n_agents, n)) for r in rngs]).astype(
            sde.dtype
        )
    full = np.broadcast_to(x0, (run.paths, n_agents, n)) if x0.ndim == 2 else x0
    state = np.zeros((rows, n_agents, n), dtype=sde.dtype)
    state[: hi - lo] = full[lo:hi]
    return state if ops.host_arrays else ops.from_numpy(state)


def _run_chunk(
    run: _Run, gain: Any, gain_matrix: Any, x0: Any, rngs: list[Any], lo: int, hi: int
) -> np.ndarray:
    """Integrate and record rows ``lo:hi``; their diverged times."""
    sde, ops, bp, dt = run.sde, run.ops, run.block_paths, run.dt
    blocks = range(lo // bp, -(-hi // bp))
    # Pad the last block so each generator owns exactly block_paths rows.
    rows = len(blocks) * bp
    chunk_rngs = [rngs[b] for b in blocks]
    state = _initial_state(run, x0, chunk_rngs, lo, hi, rows)
    alive = ops.path_flags(rows)
    died = np.full(rows, np.inf)
    run.record(0, state, lo, hi)
    max_sub = max(1, run.max_normals // max(1, sde.num_brownian * rows))
    buffers: dict[int, Any] = {}
    steps = run.record_steps
    for r in range(1, len(steps)):
        t_now = float(steps[r - 1] * dt)
        todo = steps[r] - steps[r - 1]
        g = _chunk_gain(run, gain, False, t_now, lo, hi, rows)
        gm = _chunk_gain(run, gain_matrix, True, t_now, lo, hi, rows)
        while todo > 0:
            sub = min(todo, max_sub)
            if ops.native_generator:  # device streams: drawn substep by substep
                res = sde.step(state, sub * dt, sub, chunk_rngs, gain=g, gain_matrix=gm)
            else:
                if sub not in buffers:
                    buffers[sub] = np.empty((sub, rows, sde.num_brownian), dtype=sde.dtype)
                normals = sde.draw_normals(chunk_rngs, rows, sub, out=buffers[sub])
                res = sde.integrate(state, sub * dt, normals, gain=g, gain_matrix=gm)
            died[ops.to_numpy(res.diverged & alive)] = run.times[r]
            alive &= ~res.diverged
            state = ops.where_paths(alive, res.state, state)
            todo -= sub
        run.record(r, state, lo, hi)
    return died[: hi - lo]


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
    network, noise, state_dim :
        The model (``state_dim`` is ``n``).
    gain, gain_matrix :
        As in :meth:`ConsensusSDE.integrate` with ``batch = paths`` (per-path
        forms need shape ``(paths, ...)``; ``(1, N)`` / ``(1, N, n, n)`` are
        per agent, shared by every path), or a callable ``t -> gain`` giving
        a schedule that is piecewise constant between recorded times.  A
        gain of shape ``(N,)`` or a matrix ``(N, n, n)`` with ``paths == N``
        is refused as ambiguous (per path here, per agent in
        :mod:`consensus_env.sim.lyapunov`): use ``(paths, 1)`` or ``(1, N)``.
    x0 : ndarray, optional
        Initial state ``(N, n)`` shared by all paths or ``(paths, N, n)``;
        by default i.i.d. standard normal, drawn per path.
    paths, horizon, dt, record_every :
        Number of paths, final time and Euler-Maruyama step (``0 < dt <=
        horizon``; ``horizon / dt`` is rounded to an integer number of steps);
        record every ``record_every`` steps (default: about 100 records).
    seed : int or None
        Path block ``b`` (rows ``b*block_paths ...``) draws from
        ``Generator(PCG64(SeedSequence(seed, spawn_key=(b,))))`` (numpy), or
        from a ``torch.Generator`` on the device seeded from that
        ``SeedSequence`` (torch), so results do not depend on ``chunk_paths``
        or ``record_every``.
    dtype, backend, device :
        As in :class:`ConsensusSDE` (float64 by default).  On torch the paths
        stay on the device; only the recorded summaries come back to the host.
    block_paths : int, optional
        Rows per random stream (default 256 on numpy and numba; on torch, ``paths``:
        one stream, since every torch stream costs one draw call per substep).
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
    if block_paths is None:  # one stream on a device (each costs a draw call per substep)
        block_paths = paths if backend_class(backend).native_generator else 256
    _check_run(paths, block_paths, horizon, dt, max_steps)
    sde = ConsensusSDE(network, noise, state_dim, dtype=dtype, backend=backend, device=device)
    run = _Run.plan(sde, paths, block_paths, horizon, dt, record_every, max_normals)
    x0 = _check_x0(x0, paths, network.num_agents, state_dim)
    chunk = paths if chunk_paths is None else int(chunk_paths)
    chunk = max(block_paths, (chunk // block_paths) * block_paths)
    dtime = np.full(paths, np.inf)
    rngs = block_generators(sde.ops, seed, -(-paths // block_paths))
    for lo in range(0, paths, chunk):
        hi = min(paths, lo + chunk)
        dtime[lo:hi] = _run_chunk(run, gain, gain_matrix, x0, rngs, lo, hi)
    return SimulationResult(run.times, run.dis, run.avg, dtime)
