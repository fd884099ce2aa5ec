"""Validation of a :class:`~consensus_env.scenario.spec.Scenario`, a group of fields at a time.

The flat fields of a scenario fall into groups, checked in this order by
:meth:`Scenario.__post_init__ <consensus_env.scenario.spec.Scenario>`:

graph
    ``graph``, ``graph_params``, ``adjacency``, ``resample_graph``
    (:func:`graph_params`, :func:`check_graph`).
noise
    ``noise``, ``sigma``, ``coupling``, ``state_dim``, ``sigma_links``,
    ``sigma_matrix``, ``quantizer_rho``, ``sigma_range`` (:func:`check_noise`;
    the rules of each noise kind come from its
    :class:`~consensus_env.model.noise.NoiseKind`).
episode
    ``horizon``, ``control_interval``, ``substeps``, ``init``, ``init_scale``,
    ``init_state`` (:func:`check_episode`).
task
    ``gain_low``, ``gain_high``, ``gain_mapping``, ``action_mode``,
    ``observation``, ``reward``, ``reward_clip``, ``drift_weight``,
    ``effort_weight``, ``divergence_threshold`` (:func:`check_task`).
open problems
    ``channel_law``, ``link_failure``, ``leader``, ``delay_steps``
    (:mod:`consensus_env.scenario.open_problem_fields`).

Every function takes the scenario being built and raises ``ValueError``
naming the field (:func:`~consensus_env.scenario.checks.fail`).
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

import numpy as np

from consensus_env.constants import NAMED_TOPOLOGY_MAX_AGENTS
from consensus_env.model.gains import GAIN_MAPPINGS
from consensus_env.model.network import TOPOLOGIES, check_topology_params
from consensus_env.model.noise import COUPLINGS, NOISE_KINDS
from consensus_env.scenario.checks import (
    MAX_EPISODE_STEPS,
    SCALE_LIMIT,
    choice,
    fail,
    integer,
    number,
    sigma_value,
)

__all__ = [
    "ACTION_MODES",
    "FIELD_GROUPS",
    "INIT_KINDS",
    "OBSERVATION_MODES",
    "RANDOM_TOPOLOGIES",
    "REWARD_MODES",
    "check_episode",
    "check_graph",
    "check_noise",
    "check_task",
    "graph_params",
]

INIT_KINDS = ("normal", "uniform", "fixed")
REWARD_MODES = ("ms", "log")
OBSERVATION_MODES = ("features", "measurements")
ACTION_MODES = ("scalar", "matrix", "gain", "control")
# Random families whose draws keep the number of links (so batched episodes
# with redrawn graphs keep one channel count).
RANDOM_TOPOLOGIES = ("watts_strogatz", "random_regular")

#: The scenario fields by group (module docstring); ``name`` stands alone.
FIELD_GROUPS: dict[str, tuple[str, ...]] = {
    "graph": ("graph", "graph_params", "adjacency", "resample_graph"),
    "noise": (
        "noise",
        "sigma",
        "coupling",
        "state_dim",
        "sigma_links",
        "sigma_matrix",
        "quantizer_rho",
        "sigma_range",
    ),
    "episode": ("horizon", "control_interval", "substeps", "init", "init_scale", "init_state"),
    "task": (
        "gain_low",
        "gain_high",
        "gain_mapping",
        "action_mode",
        "observation",
        "reward",
        "reward_clip",
        "drift_weight",
        "effort_weight",
        "divergence_threshold",
    ),
    "open_problem": ("channel_law", "link_failure", "leader", "delay_steps"),
}


# ------------------------------------------------------------------ graph
def graph_params(sc: Any) -> dict[str, Any]:
    """``graph`` names a topology (or ``"adjacency"``); ``graph_params`` as a plain dict."""
    if sc.graph != "adjacency" and sc.graph not in TOPOLOGIES:
        fail("graph", f"one of {sorted(TOPOLOGIES)} or 'adjacency'", sc.graph)
    if not isinstance(sc.graph_params, Mapping):
        fail("graph_params", "a mapping", sc.graph_params)
    return dict(sc.graph_params)


def check_graph(sc: Any) -> None:
    """The graph group: an adjacency exactly for ``graph="adjacency"``, the topology's
    parameters, and ``resample_graph`` only for a family with a fixed number of links."""
    if sc.graph == "adjacency" and sc.adjacency is None:
        fail("adjacency", "a matrix when graph='adjacency'", None)
    if sc.graph == "adjacency":
        _check_adjacency(sc.adjacency)
    else:
        _check_topology(sc)
    if not isinstance(sc.resample_graph, bool):
        fail("resample_graph", "a bool", sc.resample_graph)
    if sc.resample_graph and sc.graph not in RANDOM_TOPOLOGIES:
        fail("resample_graph", f"True only for graph in {RANDOM_TOPOLOGIES}", sc.graph)
    if sc.adjacency is not None and sc.graph != "adjacency":
        fail("adjacency", f"None unless graph='adjacency' (graph is {sc.graph!r})", "a matrix")


def _check_adjacency(adjacency: Any) -> None:
    """``adjacency`` is a square numeric matrix with at least 2 rows."""
    expected = "a square matrix of real numbers with N >= 2 rows"
    try:
        arr = np.asarray(adjacency, dtype=np.float64)
    except (TypeError, ValueError):
        fail("adjacency", expected, adjacency)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] < 2:
        fail("adjacency", f"{expected} (shape (N, N))", f"shape {arr.shape}")


def _check_topology(sc: Any) -> None:
    """``graph_params`` names the topology's parameters, with integer sizes and a
    seed for a random topology."""
    params = sc.graph_params
    try:
        check_topology_params(sc.graph, params)
    except TypeError as exc:
        raise ValueError(f"scenario field 'graph_params': {exc}") from None
    for key, value in params.items():
        # A huge integer (hundreds of digits) would overflow float arithmetic
        # long before a graph of it could be built.
        if isinstance(value, int | np.integer) and abs(int(value)) > 10**18:
            digits = len(str(abs(int(value))))
            fail(f"graph_params {key}", "an integer of at most 18 digits", f"{digits} digits")
    for key, low in (("num_agents", 2), ("rows", 1), ("cols", 1)):
        if key in params:
            integer(f"graph_params {key}", params[key], low)
    n_agents = sc.num_agents
    if n_agents > NAMED_TOPOLOGY_MAX_AGENTS:
        fail(
            "graph_params",
            f"at most {NAMED_TOPOLOGY_MAX_AGENTS} agents for a named topology",
            f"{n_agents} agents",
        )
    takes_seed = "seed" in inspect.signature(TOPOLOGIES[sc.graph]).parameters
    if takes_seed and not sc.resample_graph and params.get("seed") is None:
        fail(
            "graph_params",
            f"an integer 'seed' for the random graph {sc.graph!r} (or resample_graph: "
            "true); without one every build would draw another graph",
            dict(params),
        )


# ------------------------------------------------------------------ noise
def _kinds_with(flag: str) -> str:
    """``noise='a' or noise='b'``: the registered kinds whose ``flag`` holds."""
    return " or ".join(f"noise={k.name!r}" for k in NOISE_KINDS.values() if getattr(k, flag))


def check_noise(sc: Any) -> tuple[float, float] | None:
    """The noise group (and ``state_dim``); returns ``sigma_range`` as a tuple.

    The kind's own rules (:class:`~consensus_env.model.noise.NoiseKind`): a per-link
    kind needs one fixed graph, a field exclusive to a kind stays empty under the
    others, :meth:`~consensus_env.model.noise.NoiseKind.problem`, and only a kind
    with ``random_sigma`` takes a ``sigma_range``.
    """
    choice("noise", sc.noise, tuple(NOISE_KINDS))
    kind = NOISE_KINDS[sc.noise]
    sigma_value("sigma", sc.sigma)
    choice("coupling", sc.coupling, COUPLINGS)
    integer("state_dim", sc.state_dim, 1)
    _check_sigma_links(sc)
    if kind.per_link and sc.resample_graph:
        fail("resample_graph", f"False for per-link noise={sc.noise!r}", True)
    for key in {k for other in NOISE_KINDS.values() for k in other.exclusive}:
        if getattr(sc, key) and key not in kind.exclusive:
            owners = " or ".join(
                f"noise={k.name!r}" for k in NOISE_KINDS.values() if key in k.exclusive
            )
            fail(key, f"empty unless {owners}", getattr(sc, key))
    problem = kind.problem(sc, sc.state_dim)
    if problem is not None:
        fail(*problem)
    rho = number("quantizer_rho", sc.quantizer_rho)
    if not 0 < rho < 1:
        fail("quantizer_rho", "a number in (0, 1)", sc.quantizer_rho)
    if sc.sigma_range is None:
        return None
    if not (isinstance(sc.sigma_range, list | tuple) and len(sc.sigma_range) == 2):
        fail("sigma_range", "[low, high]", sc.sigma_range)
    lo = sigma_value("sigma_range[0]", sc.sigma_range[0])
    hi = sigma_value("sigma_range[1]", sc.sigma_range[1])
    if sc.sigma == 0:
        fail("sigma", "> 0 with sigma_range (the drawn sigma scales the nominal one)", 0)
    if hi < lo:
        fail("sigma_range", "low <= high", sc.sigma_range)
    if not kind.random_sigma:
        fail("sigma_range", f"None unless {_kinds_with('random_sigma')}", sc.sigma_range)
    return lo, hi


def _is_index(end: Any) -> bool:
    """An agent index: an integer (or integral float) >= 0, not a bool."""
    return (
        not isinstance(end, bool)
        and (isinstance(end, int | np.integer) or (isinstance(end, float) and end.is_integer()))
        and end >= 0
    )


def _check_sigma_links(sc: Any) -> None:
    """Entries ``[i, j, sigma]`` naming two distinct agents of the graph, each link once."""
    if not isinstance(sc.sigma_links, list | tuple):
        fail("sigma_links", "a list of [i, j, sigma]", sc.sigma_links)
    for item in sc.sigma_links:
        if not (isinstance(item, list | tuple) and len(item) == 3):
            fail("sigma_links", "entries [i, j, sigma]", item)
        if not all(_is_index(end) for end in item[:2]):
            fail("sigma_links", "agent indices i, j that are integers >= 0", item)
        sigma_value("sigma_links sigma", item[2])
    if not sc.sigma_links:
        return
    n_agents = sc.num_agents
    seen: dict[tuple[int, int], Any] = {}
    for item in sc.sigma_links:
        i, j = int(item[0]), int(item[1])
        if i == j or i >= n_agents or j >= n_agents:
            fail("sigma_links", f"two distinct agents in 0..{n_agents - 1}", list(item))
        key = (min(i, j), max(i, j))
        if key in seen:
            fail("sigma_links", "each link once", f"{list(seen[key])} and {list(item)}")
        seen[key] = item


# ---------------------------------------------------------------- episode
def check_episode(sc: Any) -> None:
    """The episode group: timing (at most ``MAX_EPISODE_STEPS`` intervals) and the
    initial-state distribution."""
    number("horizon", sc.horizon, low=0.0, strict=True)
    number("control_interval", sc.control_interval, low=0.0, strict=True)
    if sc.control_interval > sc.horizon:
        fail("control_interval", f"<= horizon = {sc.horizon}", sc.control_interval)
    if sc.horizon / sc.control_interval > MAX_EPISODE_STEPS:
        fail(
            "horizon",
            f"at most {MAX_EPISODE_STEPS:.0e} control intervals of {sc.control_interval}",
            sc.horizon,
        )
    integer("substeps", sc.substeps, 1)
    choice("init", sc.init, INIT_KINDS)
    number("init_scale", sc.init_scale, low=0.0, strict=True)
    if float(sc.init_scale) > SCALE_LIMIT:
        # The squared disagreement of the start state must stay finite.
        fail("init_scale", f"a number <= {SCALE_LIMIT:g}", sc.init_scale)
    if sc.init == "fixed":
        s = np.asarray(sc.init_state, dtype=float) if sc.init_state else None
        if s is None or s.ndim != 2 or s.shape[1] != sc.state_dim:
            fail("init_state", f"an (N, {sc.state_dim}) list for init='fixed'", s)
        if not np.all(np.isfinite(s)):
            fail("init_state", "finite entries", sc.init_state)
        if np.max(np.abs(s)) > SCALE_LIMIT:
            fail("init_state", f"entries of magnitude <= {SCALE_LIMIT:g}", "larger entries")


# ------------------------------------------------------------------- task
def check_task(sc: Any) -> None:
    """The task group: a non-empty gain range for the mapping, the action,
    observation and reward modes, and the reward weights."""
    for key in ("gain_low", "gain_high"):
        if getattr(sc, key) is not None:
            number(key, getattr(sc, key))
    choice("gain_mapping", sc.gain_mapping, GAIN_MAPPINGS)
    lo, hi = sc.gain_range
    if not hi > lo:
        fail("gain_high", f"> gain_low = {lo}", hi)
    if sc.gain_mapping == "log" and lo <= 0:
        fail("gain_low", "> 0 for gain_mapping='log'", lo)
    choice("action_mode", sc.action_mode, ACTION_MODES)
    choice("observation", sc.observation, OBSERVATION_MODES)
    choice("reward", sc.reward, REWARD_MODES)
    if sc.reward_clip is not None:
        number("reward_clip", sc.reward_clip, low=0.0, strict=True)
    number("drift_weight", sc.drift_weight, low=0.0)
    number("effort_weight", sc.effort_weight, low=0.0)
    number("divergence_threshold", sc.divergence_threshold, low=1.0, strict=True)
    if sc.divergence_threshold > SCALE_LIMIT:
        fail("divergence_threshold", f"a number <= {SCALE_LIMIT:g}", sc.divergence_threshold)
