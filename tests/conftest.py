"""Fixtures shared by the env test folders."""

from __future__ import annotations

import os
from typing import Any

import pytest
from hypothesis import settings

#: PettingZoo's batteries (``parallel_api_test``, ``api_test``) check that
#: ``reset`` takes an ``options`` keyword by passing this dummy option; the
#: envs refuse unknown reset options with a ValueError.
PETTINGZOO_PROBE = {"options": 1}


@pytest.fixture
def pz_battery() -> Any:
    """Wrap a ParallelEnv for PettingZoo's batteries: drop exactly their probe option.

    The wrapper checks that the env refuses the probe (``ValueError`` naming
    it), then resets without it; every other call goes through unchanged.
    """
    from pettingzoo.utils.wrappers import BaseParallelWrapper

    class SignatureProbe(BaseParallelWrapper):
        def reset(self, seed: int | None = None, options: dict | None = None) -> tuple:
            if options == PETTINGZOO_PROBE:
                with pytest.raises(ValueError, match="unknown option"):
                    self.env.reset(seed=seed, options=options)
                options = None
            return self.env.reset(seed=seed, options=options)

    return SignatureProbe


# Hypothesis: derandomised in CI (``CI=true``), so that CI never fails on an example
# it has not met before; random exploration (with the local example database) elsewhere.
# Every failure found so far is pinned with ``@example``.
settings.register_profile("ci", derandomize=True, database=None, deadline=None)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI", "").lower() in ("1", "true") else "dev")
