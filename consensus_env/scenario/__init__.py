"""Scenarios: the spec (``spec``: one dataclass, its validation, presets, files and the
resolver), the open-problem fields (``open_problem_fields``) and the exact expected returns of
open-problem scenarios (``returns``)."""

from __future__ import annotations

from consensus_env.scenario.spec import (
    PRESETS,
    SCENARIO_FIELDS,
    SCENARIO_FILE_SUFFIXES,
    Scenario,
    check_fields,
    get_scenario,
    resolve_scenario,
)

__all__ = [
    "PRESETS",
    "SCENARIO_FIELDS",
    "SCENARIO_FILE_SUFFIXES",
    "Scenario",
    "check_fields",
    "get_scenario",
    "resolve_scenario",
]
