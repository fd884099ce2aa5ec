"""Fixtures shared by the training tests."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest


@pytest.fixture
def interrupt_at() -> Callable[[int], Any]:
    """A factory of SB3 callbacks that kill a run (KeyboardInterrupt) at a step."""
    from stable_baselines3.common.callbacks import BaseCallback

    def make(step: int) -> BaseCallback:
        class Interrupt(BaseCallback):
            def _on_step(self) -> bool:
                if self.model.num_timesteps >= step:
                    raise KeyboardInterrupt(f"interrupted at step {self.model.num_timesteps}")
                return True

        return Interrupt()

    return make
