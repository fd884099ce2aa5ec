"""What the integrator returns: :class:`IntervalResult` (one control interval),
:class:`SimulationResult` (a Monte Carlo run), and the two summaries of a state,
the disagreement ``delta = [(I_N - J_N) (x) I_n] x`` and the network average."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus_env.sim.backends.torch_ops import is_torch_tensor

__all__ = ["IntervalResult", "SimulationResult", "disagreement", "network_average"]


@dataclass(frozen=True)
class IntervalResult:
    """Result of one control interval.

    Arrays are numpy, or torch tensors on the integrator's device when the
    call passed tensors (``backend="torch"``).

    Attributes
    ----------
    state : ndarray, shape (batch, N, n)
        State at the end of the interval.  A diverged path keeps its state
        from the start of the interval (finite), and is flagged.
    measurements : ndarray, shape (batch, E, n) or None
        ``(1/D) int (y_ji - x_i) dt`` of each channel ``e = (i, j)`` over the
        interval (network channel order), when requested; zero for a diverged
        path.
    diverged : ndarray of bool, shape (batch,)
        Paths that became non-finite or exceeded the blow-up threshold.
    """

    state: Any
    measurements: Any
    diverged: Any

    def numpy(self) -> IntervalResult:
        """The same result with numpy arrays (copied from the device if needed)."""

        def host(a: Any) -> Any:
            return a.detach().cpu().numpy() if is_torch_tensor(a) else a

        return IntervalResult(host(self.state), host(self.measurements), host(self.diverged))


def disagreement(x: np.ndarray) -> np.ndarray:
    """``delta = [(I_N - J_N) (x) I_n] x``: states minus their network average."""
    return x - x.mean(axis=-2, keepdims=True)


def network_average(x: np.ndarray) -> np.ndarray:
    """Network average ``(1/N) sum_i x_i``, shape (..., n)."""
    return x.mean(axis=-2)


@dataclass(frozen=True)
class SimulationResult:
    """Monte Carlo result of :func:`simulate`.

    Attributes
    ----------
    times : ndarray, shape (T,)
        Recorded times (``0`` first).
    disagreement : ndarray, shape (paths, T)
        Per-path ``||delta(t)||^2``.
    average : ndarray, shape (paths, T, n)
        Per-path network average ``(1/N) sum_i x_i(t)``.
    diverged_time : ndarray, shape (paths,)
        Recorded time at which a path was first flagged diverged (``inf``
        if never); after it the path's records are frozen.
    """

    times: np.ndarray
    disagreement: np.ndarray
    average: np.ndarray
    diverged_time: np.ndarray

    @property
    def paths(self) -> int:
        """Number of Monte Carlo paths."""
        return int(self.disagreement.shape[0])

    @property
    def diverged(self) -> np.ndarray:
        """Per-path divergence flag, shape (paths,)."""
        return np.isfinite(self.diverged_time)

    @property
    def diverged_fraction(self) -> np.ndarray:
        """Fraction of paths diverged by each recorded time, shape (T,)."""
        return (self.diverged_time[:, None] <= self.times[None, :]).mean(axis=0)

    @property
    def msd(self) -> np.ndarray:
        """Monte Carlo ``E ||delta(t)||^2``, shape (T,); ``inf`` once a path diverged."""
        m = self.disagreement.mean(axis=0)
        return np.where(self.diverged_fraction > 0, np.inf, m)

    @property
    def msd_se(self) -> np.ndarray:
        """Standard error of :attr:`msd`, shape (T,)."""
        return self.disagreement.std(axis=0, ddof=1) / np.sqrt(self.paths)

    @property
    def average_drift(self) -> np.ndarray:
        """Per-path drift of the network average from its start, shape (paths, T, n)."""
        return self.average - self.average[:, :1, :]

    @property
    def drift_ms(self) -> np.ndarray:
        """``E ||avg x(t) - avg x(0)||^2``, shape (T,)."""
        return (self.average_drift**2).sum(axis=-1).mean(axis=0)
