"""The one gain validator and normaliser.

Protocol (3) of the paper applies ``u_i = K_i sum_j a_ij (y_ji - x_i)``.  A
caller gives the gains either as ``gain`` -- scalars, ``K_i = k I_n`` or
``K_i = k_i I_n`` -- or as ``gain_matrix`` -- ``K`` or ``K_i`` -- never both.
The simulator (:mod:`consensus_env.sim.dynamics`, with a leading batch axis of
paths), the moment engine (:mod:`consensus_env.exact.dense`, one deterministic
system) and the theory toolkit (:mod:`consensus_env.theory`, a common
``K``) all check and classify them here, so that they accept the same forms
and reject bad ones with the same messages.

The one shape rule
    Without a batch axis (moments, theory, :func:`consensus_env.sim.lyapunov.lyapunov`)
    a 1-D ``gain`` is per agent, ``(N,)``, and a 3-D ``gain_matrix`` is per
    agent, ``(N, n, n)``.  With a batch axis (``ConsensusSDE.integrate`` /
    ``step``, :func:`consensus_env.sim.dynamics.simulate`) the leading axis is
    the batch: ``(batch,)`` / ``(batch, n, n)`` are per path.  When
    ``batch == N > 1`` these two readings disagree, so the 1-D gain and the
    ``(batch, n, n)`` matrix are refused there; spell the meaning out with a
    broadcast axis: per path ``(batch, 1)`` / ``(batch, 1, n, n)``, per agent
    ``(1, N)`` / ``(1, N, n, n)``, or both ``(batch, N)`` /
    ``(batch, N, n, n)``.  The broadcast forms are accepted for every batch.

Actions and gains
    :func:`action_to_gain` and :func:`gain_to_action` are the map between
    actions in ``[-1, 1]`` and gains in ``[low, high]`` (:data:`GAIN_MAPPINGS`)
    that the environments apply (:mod:`consensus_env.envs.action_gain`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "GAIN_FORMS",
    "GAIN_MAPPINGS",
    "action_to_gain",
    "agent_gain_matrices",
    "common_gain_matrix",
    "common_scalar_gain",
    "gain_to_action",
    "parse_gain",
]

#: How actions in ``[-1, 1]`` map onto a gain range (:func:`action_to_gain`).
GAIN_MAPPINGS = ("linear", "log")

#: What :func:`parse_gain` reports, with the shape of the value it returns.
GAIN_FORMS = {
    "scalar": "()  K_i = k I_n",
    "path": "(batch,) or (batch, 1)  K_i = k_b I_n, one k per path",
    "path_agent": "(batch, N) or (1, N)  K_i = k_bi I_n",
    "agent": "(N,)  K_i = k_i I_n (no batch axis)",
    "matrix": "(n, n)  K_i = K",
    "path_matrix": "(batch, n, n) or (batch, 1, n, n)  K_i = K_b",
    "path_agent_matrix": "(batch, N, n, n) or (1, N, n, n)  K_i = K_bi",
    "agent_matrix": "(N, n, n)  K_i (no batch axis)",
}


def parse_gain(
    gain: Any,
    gain_matrix: Any,
    *,
    num_agents: int,
    state_dim: int,
    batch: int | None = None,
) -> tuple[str, np.ndarray]:
    """Check a gain and say which form it has.

    Parameters
    ----------
    gain : float or array_like, optional
        ``k`` (scalar); with ``batch``: ``(batch,)`` or ``(batch, 1)`` per
        path, ``(1, N)`` per agent, ``(batch, N)`` per path and agent;
        without: ``(N,)`` per agent.  ``(batch,)`` is refused when
        ``batch == N > 1`` (see the module's shape rule).
    gain_matrix : array_like, optional
        ``K`` as ``(n, n)``; with ``batch``: ``(batch, n, n)`` or
        ``(batch, 1, n, n)`` per path, ``(1, N, n, n)`` per agent,
        ``(batch, N, n, n)`` per path and agent (``(batch, n, n)`` refused
        when ``batch == N > 1``); without: ``(N, n, n)``.
    num_agents, state_dim : int
        ``N`` and ``n``.
    batch : int, optional
        Number of paths when the caller has a batch axis (the simulator).

    Returns
    -------
    form : str
        A key of :data:`GAIN_FORMS`.
    value : ndarray of float64
        The gain (finite, not copied when already float64) in the form's
        canonical shape: the broadcast forms are squeezed (``(batch, 1)`` ->
        ``(batch,)``) or broadcast (``(1, N)`` -> ``(batch, N)``, read-only).

    Raises
    ------
    TypeError
        Both or neither of ``gain`` and ``gain_matrix``.
    ValueError
        A NaN or infinite entry, or a shape not listed above.
    """
    n_ag, n = int(num_agents), int(state_dim)
    if (gain is None) == (gain_matrix is None):
        raise TypeError(
            "give exactly one of gain (scalar k or k_i) and gain_matrix (K or K_i); found "
            + ("both" if gain is not None else "neither")
        )
    if gain is not None:
        return _parse_scalar_gain(gain, n_ag, batch)
    return _parse_gain_matrix(gain_matrix, n_ag, n, batch)


def _parse_scalar_gain(gain: Any, n_ag: int, batch: int | None) -> tuple[str, np.ndarray]:
    """:func:`parse_gain` for ``gain`` (scalars ``k``, ``k_b``, ``k_i`` or ``k_bi``)."""
    try:
        g = np.asarray(gain, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"gain must be a real number or an array of them, found {gain!r}"
        ) from None
    if not np.all(np.isfinite(g)):
        raise ValueError("gain must be finite, found NaN or inf")
    if g.ndim == 0:
        return "scalar", g
    if batch is None:
        if g.shape == (n_ag,):
            return "agent", g
        raise ValueError(
            f"gain must be a scalar or per-agent shape (N,) = ({n_ag},), found {g.shape}"
        )
    if g.shape == (batch,):
        if batch == n_ag > 1:
            raise ValueError(
                f"gain of shape ({batch},) is ambiguous with batch = N = {n_ag}: give "
                f"per-path gains as shape (batch, 1) = ({batch}, 1), per-agent gains as "
                f"(1, N) = (1, {n_ag}), or both as (batch, N)"
            )
        return "path", g
    if g.shape == (batch, n_ag):
        return "path_agent", g
    if g.shape == (batch, 1):
        return "path", g[:, 0]
    if g.shape == (1, n_ag):
        return "path_agent", np.broadcast_to(g, (batch, n_ag))
    raise ValueError(
        f"gain must be a scalar, per-path (batch,) or (batch, 1) = ({batch}, 1), "
        f"per-agent (1, N) = (1, {n_ag}), or per-path-and-agent (batch, N) = "
        f"({batch}, {n_ag}); found {g.shape}"
    )


def _parse_gain_matrix(
    gain_matrix: Any, n_ag: int, n: int, batch: int | None
) -> tuple[str, np.ndarray]:
    """:func:`parse_gain` for ``gain_matrix`` (``K``, ``K_b``, ``K_i`` or ``K_bi``)."""
    k = np.asarray(gain_matrix, dtype=np.float64)
    if not np.all(np.isfinite(k)):
        raise ValueError("gain_matrix must be finite, found NaN or inf")
    if k.shape == (n, n):
        return "matrix", k
    if batch is None:
        if k.shape == (n_ag, n, n):
            return "agent_matrix", k
        raise ValueError(
            f"gain_matrix must have shape (n, n) = ({n}, {n}) or (N, n, n) = "
            f"({n_ag}, {n}, {n}); found {k.shape}"
        )
    if k.shape == (batch, n, n):
        if batch == n_ag > 1:
            raise ValueError(
                f"gain_matrix of shape ({batch}, {n}, {n}) is ambiguous with batch = N = "
                f"{n_ag}: give per-path matrices as (batch, 1, n, n) = ({batch}, 1, {n}, {n}), "
                f"per-agent matrices as (1, N, n, n) = (1, {n_ag}, {n}, {n}), or both as "
                "(batch, N, n, n)"
            )
        return "path_matrix", k
    if k.shape == (batch, n_ag, n, n):
        return "path_agent_matrix", k
    if k.shape == (batch, 1, n, n):
        return "path_matrix", k[:, 0]
    if k.shape == (1, n_ag, n, n):
        return "path_agent_matrix", np.broadcast_to(k, (batch, n_ag, n, n))
    raise ValueError(
        f"gain_matrix must have shape (n, n) = ({n}, {n}), per-path (batch, n, n) or "
        f"(batch, 1, n, n), per-agent (1, N, n, n) = (1, {n_ag}, {n}, {n}), or "
        f"per-path-and-agent (batch, N, n, n); found {k.shape}"
    )


def agent_gain_matrices(
    num_agents: int, state_dim: int, gain: Any = None, gain_matrix: Any = None
) -> np.ndarray:
    """Per-agent gain matrices ``K_i``, shape (N, n, n), of one system (no batch axis).

    Parameters
    ----------
    gain : float or array_like of shape (N,), optional
        ``K_i = k I_n`` (common) or ``K_i = k_i I_n`` (per agent).
    gain_matrix : array_like of shape (n, n) or (N, n, n), optional
        ``K`` common or per agent.  Give exactly one of the two.
    """
    n_ag, n = int(num_agents), int(state_dim)
    form, v = parse_gain(gain, gain_matrix, num_agents=n_ag, state_dim=n)
    eye = np.eye(n)
    if form == "scalar":
        return np.broadcast_to(v * eye, (n_ag, n, n)).copy()
    if form == "agent":
        return v[:, None, None] * eye
    if form == "matrix":
        return np.broadcast_to(v, (n_ag, n, n)).copy()
    return v.copy()


def common_gain_matrix(gain: Any, state_dim: int) -> np.ndarray:
    """The common gain ``K`` (n, n) from a scalar ``k`` (``K = k I_n``) or a matrix ``K``.

    The theorems of sections III-IV take one gain for all agents.

    Raises
    ------
    ValueError
        A non-finite entry or a shape other than ``()`` and ``(n, n)``.
    """
    n = int(state_dim)
    if np.ndim(gain) == 0:
        _, k = parse_gain(gain, None, num_agents=1, state_dim=n)
        return float(k) * np.eye(n)
    if np.shape(gain) != (n, n):
        raise ValueError(f"K must be a scalar k (K = k I_n) or ({n}, {n}), found {np.shape(gain)}")
    return parse_gain(None, gain, num_agents=1, state_dim=n)[1]


def common_scalar_gain(gain: Any, state_dim: int, theorem: str) -> float:
    """``k`` of a common gain ``K = k I_n`` (a scalar, or a multiple of the identity).

    Raises
    ------
    ValueError
        ``K`` is not ``k I_n`` (``theorem`` names the assumption), or bad input.
    """
    kk = common_gain_matrix(gain, state_dim)
    if np.ndim(gain) == 0 or np.array_equal(kk, kk[0, 0] * np.eye(int(state_dim))):
        return float(kk[0, 0])
    raise ValueError(f"{theorem} assumes K = k I_n; found a general gain matrix")


def action_to_gain(action: Any, low: float, high: float, mapping: str) -> np.ndarray:
    """Map actions in ``[-1, 1]`` onto gains in ``[low, high]`` (out-of-range actions clipped).

    With ``u = (a + 1) / 2``: ``linear``, ``k = low + u (high - low)``; ``log``,
    ``k = low (high / low)^u`` (needs ``low > 0``).
    """
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    u = (a + 1.0) / 2.0
    if mapping == "linear":
        return low + u * (high - low)
    return low * (high / low) ** u


def gain_to_action(gain: Any, low: float, high: float, mapping: str) -> np.ndarray:
    """Inverse of :func:`action_to_gain` (gains clipped to ``[low, high]``)."""
    k = np.clip(np.asarray(gain, dtype=np.float64), low, high)
    if mapping == "linear":
        u = (k - low) / (high - low)
    else:
        u = np.log(k / low) / np.log(high / low)
    return 2.0 * u - 1.0
