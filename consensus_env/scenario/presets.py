"""The named scenarios, as the fields that differ from the defaults.

``ring10``
    Ring of 10 agents, homogeneous ``sigma = 0.5``, independent channels --
    the paper's own setting (Corollary 4.1); the default.
``hetero_ring10``
    Ring of 10 where the two links of agent 0 are much noisier
    (``sigma = 1.2``) than the rest (``sigma = 0.3``): per-agent gains pay.
    Gains on ``[0.05, 8]`` with the log mapping (the quiet links tolerate
    gains far above k* at ``sigma_bar``).
``hetero_star8``
    Star of 8 agents with heterogeneous leaf links (``sigma`` from 0.2 to 1.0),
    gains as in ``hetero_ring10``.
``unknown_sigma``
    Ring of 10 with ``sigma`` redrawn each episode from ``U[0.2, 1.0]``
    (nominal 0.5; k* ranges from 1.1 to 13.9): the gain must adapt to noise
    it does not know.  Log gain mapping on ``[0.1, 16]``, ``log`` reward.
``fading_ring10``, ``link_failure_ring10``, ``delay_ring10``, ``leader_ring10``
    The paper's open problems on the ring of 10 (:mod:`consensus_env.open_problems`):
    discrete-time Bernoulli fading (reception probability 0.7, one protocol
    step per env step, gain ``k = eps p`` on ``[0, 0.6]``); links up with
    probability 0.7 per control interval (i.i.d.); a measurement delay of 4
    integrator steps (``h = 0.05``, gains on ``[0, 3]``: the delay makes
    ``k* = 2.22`` m.s. unstable, the exact limit is 1.43); agent 0 a leader
    moving at 0.2 that the others track.
``speed_vs_error``
    Ring of 10, ``sigma = 0.5``, reward weighting disagreement against the
    drift of the network average (the consensus-value error).  The exact
    optimal open-loop schedule *increases* the gain over time: the noise is
    proportional to the relative state, so the average drifts most while the
    disagreement is large, and a small early gain protects it.

:data:`consensus_env.scenario.spec.PRESETS` holds them as scenarios.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator, Mapping
from typing import Any, Generic, TypeVar

__all__ = ["PRESET_FIELDS", "PresetTable"]

#: Per-agent gains on ``[0.05, 8]`` with the log mapping (the heterogeneous presets).
_PER_AGENT_LOG_GAINS: dict[str, Any] = {
    "action_mode": "gain",
    "gain_low": 0.05,
    "gain_high": 8.0,
    "gain_mapping": "log",
}

#: Name -> the scenario fields of each preset (module docstring), in listing order.
PRESET_FIELDS: dict[str, dict[str, Any]] = {
    "ring10": {"name": "ring10"},
    "hetero_ring10": {
        "name": "hetero_ring10",
        "noise": "channel",
        "sigma": 0.3,
        "sigma_links": [[0, 1, 1.2], [0, 9, 1.2]],
        **_PER_AGENT_LOG_GAINS,
    },
    "hetero_star8": {
        "name": "hetero_star8",
        "graph": "star",
        "graph_params": {"num_agents": 8},
        "noise": "channel",
        "sigma": 0.2,
        "sigma_links": [[0, j, 0.2 + 0.8 * (j - 1) / 6] for j in range(1, 8)],
        **_PER_AGENT_LOG_GAINS,
    },
    "unknown_sigma": {
        "name": "unknown_sigma",
        "sigma": 0.5,
        "sigma_range": (0.2, 1.0),
        "reward": "log",
        "gain_low": 0.1,
        "gain_high": 16.0,
        "gain_mapping": "log",
    },
    "speed_vs_error": {"name": "speed_vs_error", "sigma": 0.5, "drift_weight": 10.0},
    "fading_ring10": {
        "name": "fading_ring10",
        "channel_law": {"kind": "bernoulli", "p": 0.7},
        "sigma": math.sqrt(0.7 * 0.3) / 0.7,  # sqrt(v) / mu of the law
        "control_interval": 1.0,
        "substeps": 1,
        "horizon": 50.0,
        "gain_high": 0.6,
    },
    "link_failure_ring10": {"name": "link_failure_ring10", "link_failure": {"p": 0.7}},
    "delay_ring10": {"name": "delay_ring10", "substeps": 2, "delay_steps": 4, "gain_high": 3.0},
    "leader_ring10": {"name": "leader_ring10", "leader": {"agent": 0, "velocity": 0.2}},
}

T = TypeVar("T")


class PresetTable(Mapping[str, T], Generic[T]):
    """Read-only name -> object table whose lookups are fresh copies.

    ``PRESETS["ring10"]`` is a deep copy, so changing one of its mutable
    fields in place (``graph_params``, ``sigma_links``, ...) never changes the
    preset for later callers; the table itself has no item assignment.
    """

    def __init__(self, presets: Mapping[str, T]) -> None:
        self._presets = dict(presets)

    def __getitem__(self, name: str) -> T:
        return copy.deepcopy(self._presets[name])

    def __iter__(self) -> Iterator[str]:
        return iter(self._presets)

    def __len__(self) -> int:
        return len(self._presets)

    def __repr__(self) -> str:
        return f"PRESETS({sorted(self._presets)})"
