"""Scenario files: the safe reading of a ``.yaml``/``.yml`` or ``.json`` scenario file.

A file holds one mapping of :class:`~consensus_env.scenario.spec.Scenario`
fields (and optionally ``preset``, a base preset to override); repeated keys
are refused in both formats.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from consensus_env.safe_yaml import load_yaml_unique
from consensus_env.scenario.checks import unique_pairs

__all__ = ["SCENARIO_FILE_SUFFIXES", "read_scenario_file"]

#: Scenario file suffixes :func:`~consensus_env.scenario.spec.resolve_scenario` reads.
SCENARIO_FILE_SUFFIXES = (".yaml", ".yml", ".json")


def read_scenario_file(path: str | Path) -> Any:
    """The data of a scenario file (safe YAML loader; JSON without repeated keys).

    Raises
    ------
    FileNotFoundError
        ``path`` is not a file.
    ValueError
        Another suffix, or a file that does not parse.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"scenario file not found: {p}")
    text = p.read_text()
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            return load_yaml_unique(text, "scenario file")
        if p.suffix.lower() == ".json":
            return json.loads(text, object_pairs_hook=unique_pairs)
        raise ValueError(f"scenario file must end in .yaml, .yml or .json, found {p.name}")
    except (json.JSONDecodeError, ImportError) as exc:
        raise ValueError(f"cannot parse scenario file {p}: {exc}") from None
    except Exception as exc:  # yaml.YAMLError and friends
        if isinstance(exc, ValueError):
            raise
        raise ValueError(f"cannot parse scenario file {p}: {exc}") from None
