"""Monte Carlo summaries of sample paths shared by the open-problem models.

``path_mean`` and ``path_se`` are the mean over paths (axis 0) and its standard
error ``s / sqrt(paths)`` (sample s.d., ``ddof=1``); :class:`DisagreementPaths`
gives a run with ``disagreement`` (paths, T) its ``msd`` and ``msd_se``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DisagreementPaths", "path_mean", "path_se"]


def path_mean(samples: np.ndarray) -> np.ndarray:
    """Monte Carlo mean over the paths (axis 0) of ``samples`` (paths, T)."""
    return samples.mean(axis=0)


def path_se(samples: np.ndarray) -> np.ndarray:
    """Standard error of :func:`path_mean`: sample s.d. (``ddof=1``) over ``sqrt(paths)``."""
    return samples.std(axis=0, ddof=1) / np.sqrt(samples.shape[0])


class DisagreementPaths:
    """``msd`` and ``msd_se`` of a Monte Carlo result with ``disagreement`` (paths, T)."""

    disagreement: np.ndarray

    @property
    def msd(self) -> np.ndarray:
        """Monte Carlo ``E||delta||^2``."""
        return path_mean(self.disagreement)

    @property
    def msd_se(self) -> np.ndarray:
        """Its standard error."""
        return path_se(self.disagreement)
