"""Validation of the open-problem scenario fields (called by ``Scenario``).

Fields (all optional; see :mod:`consensus_env.envs.open_problem_intervals` for what
they do in the environments):

``channel_law`` : mapping
    A law for :func:`~consensus_env.open_problems.laws.make_law`, e.g.
    ``{"kind": "bernoulli", "p": 0.7}``; needs ``noise="homogeneous"`` with
    ``sigma`` equal to the law's ``sqrt(v) / mu`` (so that every consumer of
    the scenario, theory included, sees the same linear noise) and
    ``control_interval / substeps == 1`` (the discrete-time protocol).
``link_failure`` : mapping
    ``{"p": p in (0, 1], "recover": r in (0, 1] or None}``.
``leader`` : mapping
    ``{"agent": index of an agent of the graph, "velocity": float or list of n}``.
``delay_steps`` : int
    ``0 <= tau <= max_steps * substeps`` integrator steps (at most one episode).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from consensus_env.open_problems.checks import check_delay
from consensus_env.open_problems.laws import make_law
from consensus_env.scenario.checks import fail

__all__ = ["OPEN_PROBLEM_FIELDS", "check_open_problem_fields", "has_open_problem_fields"]

OPEN_PROBLEM_FIELDS = ("channel_law", "link_failure", "leader", "delay_steps")


def has_open_problem_fields(scenario: Any) -> bool:
    """Whether ``scenario`` sets any open-problem field."""
    return bool(
        getattr(scenario, "channel_law", None)
        or getattr(scenario, "link_failure", None)
        or getattr(scenario, "leader", None)
        or getattr(scenario, "delay_steps", 0)
    )


def _prob(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        fail(key, "a probability in (0, 1]", value)
    v = float(value)
    if not (math.isfinite(v) and 0.0 < v <= 1.0):
        fail(key, "a probability in (0, 1]", value)
    return v


def check_open_problem_fields(sc: Any) -> None:
    """Raise ``ValueError`` naming the field for any bad open-problem value."""
    if sc.channel_law is not None:
        if not isinstance(sc.channel_law, dict):
            fail(
                "channel_law", "a mapping such as {'kind': 'bernoulli', 'p': 0.7}", sc.channel_law
            )
        try:
            law = make_law(dict(sc.channel_law))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"scenario field 'channel_law': {exc}") from None
        if sc.noise != "homogeneous" or sc.sigma_range is not None:
            fail("noise", "'homogeneous' (fixed sigma) with channel_law", sc.noise)
        if not math.isclose(sc.sigma, law.relative_std, rel_tol=1e-9, abs_tol=1e-12):
            fail("sigma", f"sqrt(v)/mu = {law.relative_std!r} of {law!r}", sc.sigma)
        if not math.isclose(sc.control_interval / sc.substeps, 1.0, rel_tol=1e-12):
            fail(
                "substeps",
                f"control_interval / substeps = 1 with channel_law (one protocol step per "
                f"substep); control_interval = {sc.control_interval}",
                sc.substeps,
            )
    if sc.link_failure is not None:
        lf = sc.link_failure
        if not isinstance(lf, dict) or "p" not in lf or set(lf) - {"p", "recover"}:
            fail("link_failure", "a mapping {'p': p, 'recover': r or None}", lf)
        p = _prob("link_failure.p", lf["p"])
        if lf.get("recover") is not None:
            r = _prob("link_failure.recover", lf["recover"])
            if r * (1 - p) / p > 1 + 1e-12:
                fail("link_failure.recover", f"<= p / (1 - p) = {p / (1 - p):g}", r)
    if sc.leader is not None:
        ld = sc.leader
        if not isinstance(ld, dict) or "agent" not in ld or set(ld) - {"agent", "velocity"}:
            fail("leader", "a mapping {'agent': index, 'velocity': v}", ld)
        a = ld["agent"]
        n_agents = sc.num_agents
        if isinstance(a, bool) or not isinstance(a, int | np.integer) or not 0 <= a < n_agents:
            fail("leader.agent", f"an agent of the graph, an integer in [0, {n_agents})", a)
        try:
            v = np.asarray(ld.get("velocity", 0.0), dtype=float)
        except (TypeError, ValueError):
            v = np.asarray(np.nan)  # not numbers: refused below
        if (
            v.ndim > 1
            or (v.ndim == 1 and v.shape[0] != sc.state_dim)
            or not np.all(np.isfinite(v))
        ):
            fail(
                "leader.velocity",
                f"a finite number or a list of {sc.state_dim}",
                ld.get("velocity"),
            )
    try:
        check_delay(sc.delay_steps)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scenario field 'delay_steps': {exc}") from None
    if isinstance(sc.delay_steps, float):
        fail("delay_steps", "an integer", sc.delay_steps)
    # The delayed state history holds delay_steps + 1 states per episode: a delay
    # longer than the episode's integrator steps only costs memory and time (every
    # measurement would be of the start state), so it is refused.
    episode_steps = sc.max_steps * sc.substeps
    if sc.delay_steps > episode_steps:
        fail(
            "delay_steps",
            f"at most the episode's integrator steps max_steps * substeps = {episode_steps}",
            sc.delay_steps,
        )
    if (sc.channel_law or sc.link_failure or sc.leader or sc.delay_steps) and sc.resample_graph:
        fail("resample_graph", "False with the open-problem fields", True)
