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
"""

from __future__ import annotations

import json
from typing import Any

from consensus_env.scenario.spec import Scenario

__all__ = ["resolve_backend"]

_DECISIONS: dict[str, tuple[str, str | None]] = {}


def resolve_backend(scenario: Scenario, backend: str | None) -> tuple[str, str | None]:
    """``(backend, reason)``: the named back end, or for ``None`` the automatic choice.

    Parameters
    ----------
    scenario : Scenario
        The env's scenario.
    backend : str or None
        ``None`` for the automatic choice; any other value is returned as is
        (the engine checks it).

    Returns
    -------
    (str, str or None)
        ``"numba"`` where the fused one-episode step serves the scenario (the
        reason is then ``None``), else ``"numpy"`` and why not numba.
    """
    if backend is not None:
        return backend, None
    key = json.dumps(scenario.to_dict(), sort_keys=True, default=str)
    if key not in _DECISIONS:
        _DECISIONS[key] = _decide(scenario)
    return _DECISIONS[key]


def _decide(scenario: Scenario) -> tuple[str, str | None]:
    from consensus_env.envs.episode_batch import EpisodeBatch
    from consensus_env.envs.single_step import unsupported

    try:
        probe: Any = EpisodeBatch(scenario, 1, backend="numba")
    except ImportError as exc:
        return "numpy", f"numba is not importable ({exc})"
    except (TypeError, ValueError) as exc:
        return "numpy", f"the numba kernel does not cover this scenario ({exc})"
    why = unsupported(probe)
    return ("numba", None) if why is None else ("numpy", why)
