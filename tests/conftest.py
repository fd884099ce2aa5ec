"""Fixtures shared by the env test folders."""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import settings

#: The one warning PettingZoo's batteries may raise on these envs: they probe
#: ``reset`` with the dummy option ``{"options": 1}``, which the env ignores
#: with a warning naming it.
PROBE_WARNING = r"reset\(options=\.\.\.\): ignoring unknown option\(s\) 'options'; it accepts none"


def _run_unmodified(battery: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
    """Call a peer's battery exactly as a user would; fail on any warning but the probe's.

    ``parallel_api_test`` reports dict-key problems as warnings, so every
    warning is recorded and each must be the probe's (:data:`PROBE_WARNING`).
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        battery(*args, **kwargs)
    other = [str(w.message) for w in caught if not re.search(PROBE_WARNING, str(w.message))]
    assert not other, other


@pytest.fixture
def run_unmodified() -> Callable[..., None]:
    """:func:`_run_unmodified`: a peer's battery, called as written, warnings checked."""
    return _run_unmodified


# Hypothesis: derandomised in CI (``CI=true``), so that CI never fails on an example
# it has not met before; random exploration (with the local example database) elsewhere.
# Every failure found so far is pinned with ``@example``.
settings.register_profile("ci", derandomize=True, database=None, deadline=None)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI", "").lower() in ("1", "true") else "dev")
