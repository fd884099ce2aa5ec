"""Monte Carlo summaries of sample paths shared by the open-problem models.

``path_mean`` and ``path_se`` are the mean over paths (axis 0) and its standard
error ``s / sqrt(paths)`` (sample s.d., ``ddof=1``); :class:`DisagreementPaths`
gives a run with ``disagreement`` (paths, T) its ``msd`` and ``msd_se``, built by
:func:`mean_over_paths` and :func:`se_over_paths` (the properties of any field).
"""

from __future__ import annotations

import numpy as np

__all__ = ["DisagreementPaths", "mean_over_paths", "path_mean", "path_se", "se_over_paths"]


def path_mean(samples: np.ndarray) -> np.ndarray:
    """Monte Carlo mean over the paths (axis 0) of ``samples`` (paths, T)."""
    return samples.mean(axis=0)


def path_se(samples: np.ndarray) -> np.ndarray:
    """Standard error of :func:`path_mean`: sample s.d. (``ddof=1``) over ``sqrt(paths)``."""
    return samples.std(axis=0, ddof=1) / np.sqrt(samples.shape[0])


def mean_over_paths(field: str, doc: str) -> property:
    """A read-only property: :func:`path_mean` of the attribute ``field`` (paths, T)."""
    return property(lambda self: path_mean(getattr(self, field)), doc=doc)


def se_over_paths(field: str, doc: str) -> property:
    """A read-only property: :func:`path_se` of the attribute ``field`` (paths, T)."""
    return property(lambda self: path_se(getattr(self, field)), doc=doc)


class DisagreementPaths:
    """``msd`` and ``msd_se`` of a Monte Carlo result with ``disagreement`` (paths, T)."""

    disagreement: np.ndarray

    msd = mean_over_paths("disagreement", "Monte Carlo ``E||delta||^2``.")
    msd_se = se_over_paths("disagreement", "Its standard error.")
