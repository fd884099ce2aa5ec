"""Fixtures shared by the env test folders."""

from __future__ import annotations

import os

# One BLAS/OpenMP thread for the suite and every command it starts, set before numpy
# loads: the suite's matrices are small (a 100 x 100 moment operator), where a second
# thread only adds hand-offs, and on a loaded 2-core machine its spin-waits made the
# exact-moment tests several times slower in CPU seconds. A value set by the caller wins.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import re  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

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
