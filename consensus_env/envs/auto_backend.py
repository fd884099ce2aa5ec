"""The integrator back end an env takes when none is named (``backend=None``).

``GainTuning-v0`` made with no ``backend`` takes the fused one-episode step
(:mod:`consensus_env.envs.single_step`, compiled with numba) wherever it
serves the scenario, and the general numpy path elsewhere (matrix intensities,
gain matrices, open-problem mechanisms, a graph redrawn per episode...).
The choice depends on the scenario only, so that the native vector env made
with no ``backend`` takes the same integrator and its sub-env ``i`` still
reproduces the single env bit for bit.  The env says what it took in
``env.unwrapped.backend`` (and why not the fused step in
``env.unwrapped.backend_reason``).

Why numba and not a fused numpy step: one env step is ten Euler-Maruyama
substeps on ten agents and twenty channels; numpy pays about a microsecond
per array call, and a substep needs several, so no numpy formulation gets
near CartPole's few microseconds, while the compiled kernel does the whole
interval and its bookkeeping in one call.  numba is a core dependency
(about 64 MB of wheels, numba and llvmlite, beside torch's several hundred);
its machine code is cached on disk (``cache=True``), so only the first
process after an install compiles.

``NoisyConsensus-v0`` (the PettingZoo env) made with no ``backend`` takes the
same fused interval in its gain mode (``per_agent=True``), but only where the
compiled arithmetic is the numpy path's bit for bit, so that its seeded
trajectories are those of ``backend="numpy"``: every agent has at most two
neighbours over unit weights (a receiver's sum has at most two terms, which
any order adds alike) and the noise level is fixed (a per-episode level
multiplies in another order).  Elsewhere (the star, a random noise level, the
control mode) it stays on numpy unless ``backend="numba"`` is named.
"""

from __future__ import annotations

import json
from typing import Any

from consensus_env.scenario.spec import Scenario

__all__ = ["resolve_backend"]

_DECISIONS: dict[str, tuple[str, str | None]] = {}


def resolve_backend(
    scenario: Scenario, backend: str | None, *, per_agent: bool = False
) -> tuple[str, str | None]:
    """``(backend, reason)``: the named back end, or for ``None`` the automatic choice.

    Parameters
    ----------
    scenario : Scenario
        The env's scenario.
    backend : str or None
        ``None`` for the automatic choice; any other value is returned as is
        (the engine checks it).
    per_agent : bool, default False
        The choice for the PettingZoo env's per-agent gains (see the module
        docstring) instead of the Gymnasium env's.

    Returns
    -------
    (str, str or None)
        ``"numba"`` where the fused one-episode step serves the scenario (the
        reason is then ``None``), else ``"numpy"`` and why not numba.
    """
    if backend is not None:
        return backend, None
    key = json.dumps([scenario.to_dict(), per_agent], sort_keys=True, default=str)
    if key not in _DECISIONS:
        _DECISIONS[key] = _decide(scenario, per_agent)
    return _DECISIONS[key]


def _decide(scenario: Scenario, per_agent: bool) -> tuple[str, str | None]:
    from consensus_env.envs.episode_batch import EpisodeBatch
    from consensus_env.envs.single_step import unsupported

    try:
        probe: Any = EpisodeBatch(scenario, 1, backend="numba")
    except ImportError as exc:
        return "numpy", f"numba is not importable ({exc})"
    except (TypeError, ValueError) as exc:
        return "numpy", f"the numba kernel does not cover this scenario ({exc})"
    why = unsupported(probe, per_agent=per_agent)
    if why is None and per_agent:
        why = _not_numpy_exact(scenario, probe)
    return ("numba", None) if why is None else ("numpy", why)


def _not_numpy_exact(scenario: Scenario, probe: Any) -> str | None:
    """Why the compiled interval may round differently from numpy's, or ``None``."""
    net = probe.network
    if int(net.neighbor_counts.max(initial=0)) > 2:
        return "an agent with more than two neighbours (numba sums in another order than numpy)"
    if not bool((net.weights == 1.0).all()):
        return "weighted links (numba multiplies in another order than numpy)"
    if scenario.sigma_range is not None:
        return "a noise level drawn per episode (numba multiplies in another order than numpy)"
    return None
