"""Scenarios: the schema and its resolver (``spec``), the validation of each group of
fields (``validation``, ``checks``), the builders (``builders``), the presets
(``presets``), scenario files (``io``), the open-problem fields
(``open_problem_fields``) and the exact expected returns of open-problem scenarios
(``returns``)."""

from __future__ import annotations

from consensus_env.scenario.io import SCENARIO_FILE_SUFFIXES, read_scenario_file
from consensus_env.scenario.presets import PRESET_FIELDS
from consensus_env.scenario.spec import (
    PRESETS,
    SCENARIO_FIELDS,
    Scenario,
    check_fields,
    get_scenario,
    resolve_scenario,
)
from consensus_env.scenario.validation import FIELD_GROUPS

__all__ = [
    "FIELD_GROUPS",
    "PRESETS",
    "PRESET_FIELDS",
    "SCENARIO_FIELDS",
    "SCENARIO_FILE_SUFFIXES",
    "Scenario",
    "check_fields",
    "get_scenario",
    "read_scenario_file",
    "resolve_scenario",
]
