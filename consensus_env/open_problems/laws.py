"""Laws of the multiplicative channel factor of discrete-time consensus.

A channel ``(i, j)`` of the discrete-time protocol delivers the relative
measurement ``y_ji(t) - x_i(t) = c_ji(t) (x_j(t) - x_i(t))`` with a random
factor ``c_ji(t)`` drawn i.i.d. over time (and over channels or links).  Its
mean ``mu`` and variance ``v`` are all that the second moments of the closed
loop see; the samplers here draw the *standardised* factor
``z = (c - mu) / sqrt(v)`` (zero mean, unit variance), which is what the one
integrator of :mod:`consensus_env.sim.dynamics` consumes in place of Gaussian
normals, so ``c (x_j - x_i) = mu (x_j - x_i) (1 + (sqrt(v) / mu) z)``.

Every sampler draws a fixed number of uniforms or normals per factor, so the
number of random draws never depends on the gain (common random numbers).

Laws
----
:class:`GaussianFactor`
    ``c ~ N(mu, s^2)``: the Gaussian fading channel of Remark 2.2 sampled in
    discrete time; with ``mu = 1`` this is the Euler-Maruyama chain.
:class:`BernoulliFading`
    Packet-dropping channel: ``y_ji = theta x_j + (1 - theta) x_i``,
    ``theta ~ Bernoulli(p)``, i.e. the relative measurement is received with
    probability ``p`` and replaced by ``0`` (the receiver's own state) when it
    is lost.  The factor ``c = theta`` has mean ``p`` and variance
    ``p (1 - p)`` (``variant="received"``, the default).  ``variant="unbiased"``
    divides by ``p`` (``c = theta / p``, mean ``1``, variance ``(1 - p) / p``),
    the receiver rescaling what arrives so that the mean protocol is the
    noise-free one.
:class:`DitheredLogQuantizer`
    Stochastic logarithmic quantiser with a random log-uniform dither (see its
    docstring): unbiased, relative error bounded in ``[rho - 1, 1/rho - 1]``,
    variance ``(1 - rho^2) / (2 rho ln(1/rho)) - 1`` independent of the value.
:class:`StudentTFactor`
    ``c = 1 + s T_nu``: a heavy-tailed law, finite variance only for
    ``nu > 2`` (refused otherwise).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

__all__ = [
    "LAW_KINDS",
    "BernoulliFading",
    "ChannelLaw",
    "DitheredLogQuantizer",
    "GaussianFactor",
    "StudentTFactor",
    "make_law",
]


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, found {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, found {value!r}")
    return v


class ChannelLaw(ABC):
    """Law of the channel factor ``c``: its mean, variance and a standardised sampler.

    Subclasses set :attr:`mean` and :attr:`variance` (finite, checked by
    :meth:`_check`) and implement :meth:`standardized`.
    """

    mean: float
    variance: float

    def _check(self) -> None:
        if not (math.isfinite(self.mean) and self.mean > 0):
            raise ValueError(
                f"the channel factor needs a finite mean > 0 (received information on "
                f"average), found mean {self.mean!r}"
            )
        if not (math.isfinite(self.variance) and self.variance >= 0):
            raise ValueError(
                f"the channel factor needs a finite variance >= 0 (second moments exist "
                f"only then), found variance {self.variance!r}"
            )

    @property
    def relative_std(self) -> float:
        """``sqrt(v) / mu``: the intensity ``sigma`` of the equivalent linear noise."""
        return math.sqrt(self.variance) / self.mean

    @abstractmethod
    def standardized(
        self, rng: np.random.Generator, shape: tuple[int, ...], dtype: Any = np.float64
    ) -> np.ndarray:
        """I.i.d. draws of ``(c - mu) / sqrt(v)`` (zeros when ``v = 0``)."""

    def sample(
        self, rng: np.random.Generator, shape: tuple[int, ...], dtype: Any = np.float64
    ) -> np.ndarray:
        """I.i.d. draws of the factor ``c`` itself."""
        z = self.standardized(rng, shape, dtype)
        return (self.mean + math.sqrt(self.variance) * z).astype(dtype, copy=False)


class GaussianFactor(ChannelLaw):
    """``c ~ N(mean, std^2)`` (Gaussian fading, Remark 2.2, in discrete time)."""

    def __init__(self, std: float, mean: float = 1.0) -> None:
        self.mean = _real("mean", mean)
        s = _real("std", std)
        if s < 0:
            raise ValueError(f"std must be >= 0, found {std!r}")
        self.variance = s * s
        self._check()

    def standardized(self, rng, shape, dtype=np.float64):
        return rng.standard_normal(shape, dtype=np.dtype(dtype).type)

    def __repr__(self) -> str:
        return f"GaussianFactor(std={math.sqrt(self.variance):g}, mean={self.mean:g})"


class BernoulliFading(ChannelLaw):
    """Bernoulli fading (packet loss) with reception probability ``p in (0, 1]``.

    Parameters
    ----------
    p : float
        Probability that a relative measurement is received.
    variant : {"received", "unbiased"}
        ``"received"``: ``c = theta`` (mean ``p``, variance ``p (1 - p)``), the
        model ``y_ji = theta x_j + (1 - theta) x_i``.  ``"unbiased"``:
        ``c = theta / p`` (mean ``1``, variance ``(1 - p) / p``).
    """

    VARIANTS = ("received", "unbiased")

    def __init__(self, p: float, variant: str = "received") -> None:
        q = _real("p", p)
        if not 0.0 < q <= 1.0:
            raise ValueError(f"reception probability p must lie in (0, 1], found {p!r}")
        if variant not in self.VARIANTS:
            raise ValueError(f"variant must be one of {self.VARIANTS}, found {variant!r}")
        self.p = q
        self.variant = variant
        if variant == "received":
            self.mean, self.variance = q, q * (1.0 - q)
        else:
            self.mean, self.variance = 1.0, (1.0 - q) / q
        self._check()

    def standardized(self, rng, shape, dtype=np.float64):
        u = rng.random(shape)
        if self.p == 1.0:
            return np.zeros(shape, dtype=dtype)
        theta = (u < self.p).astype(np.float64)
        return ((theta - self.p) / math.sqrt(self.p * (1.0 - self.p))).astype(dtype)

    def __repr__(self) -> str:
        return f"BernoulliFading(p={self.p:g}, variant={self.variant!r})"


class DitheredLogQuantizer(ChannelLaw):
    """Stochastic logarithmic quantiser with log-uniform dither, density ``rho in (0, 1)``.

    Quantiser: levels ``{+- rho^(k + u) : k in Z}`` with a dither ``u ~ U[0, 1)``;
    a value ``v`` with ``rho U <= |v| <= U`` between two adjacent levels goes to
    ``U`` with probability ``(|v| - rho U) / (U - rho U)`` and to ``rho U``
    otherwise (stochastic rounding, so ``E[q(v) | v, u] = v``).  Writing
    ``|v| = s U``, the dither makes ``log_rho s`` uniform on ``[0, 1)`` whatever
    ``v`` is, so the relative error ``eta = q(v) / v - 1`` is i.i.d., independent
    of ``v``, with zero mean, support ``[rho - 1, 1/rho - 1]`` (bounded) and

        Var(eta) = E[(1 - s)(s - rho) / s^2] = (1 - rho^2) / (2 rho ln(1/rho)) - 1.

    The channel factor is ``c = 1 + eta`` (mean 1).  A vector relative state is
    quantised radially (its norm), so one factor multiplies the whole vector,
    as in the paper's noise model.  :meth:`standardized` draws ``eta`` through
    ``(log_rho s, rounding uniform)``, which has the same law as quantising any
    value; :meth:`quantize` is the quantiser itself.
    """

    def __init__(self, rho: float) -> None:
        r = _real("rho", rho)
        if not 0.0 < r < 1.0:
            raise ValueError(f"quantiser density rho must lie in (0, 1), found {rho!r}")
        self.rho = r
        self.mean = 1.0
        self.variance = (1.0 - r * r) / (2.0 * r * math.log(1.0 / r)) - 1.0
        self._check()

    def _eta(self, f: np.ndarray, w: np.ndarray) -> np.ndarray:
        s = self.rho**f  # |v| / upper level, in (rho, 1]
        up = w < (s - self.rho) / (1.0 - self.rho)
        return np.where(up, 1.0 / s, self.rho / s) - 1.0

    def standardized(self, rng, shape, dtype=np.float64):
        u = rng.random((2, *shape))
        return (self._eta(u[0], u[1]) / math.sqrt(self.variance)).astype(dtype)

    def quantize(self, v: Any, rng: np.random.Generator) -> np.ndarray:
        """Quantise values ``v`` (array, last axis a vector, quantised radially).

        Draws a dither and a rounding uniform per vector; zero maps to zero.
        """
        v = np.asarray(v, dtype=np.float64)
        norm = np.linalg.norm(v, axis=-1, keepdims=True) if v.ndim else np.abs(v)
        u = rng.random((2, *norm.shape))
        with np.errstate(divide="ignore"):
            a = np.log(np.where(norm > 0, norm, 1.0)) / math.log(self.rho) - u[0]
        upper = self.rho ** (np.floor(a) + u[0])  # rho^(k+u) >= |v| > rho^(k+1+u)
        s = norm / upper
        up = u[1] < (s - self.rho) / (1.0 - self.rho)
        level = np.where(up, upper, self.rho * upper)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(norm > 0, v * (level / np.where(norm > 0, norm, 1.0)), 0.0)
        return out

    def __repr__(self) -> str:
        return f"DitheredLogQuantizer(rho={self.rho:g})"


class StudentTFactor(ChannelLaw):
    """``c = mean + scale T_nu`` with Student's t of ``nu`` degrees of freedom.

    The variance ``scale^2 nu / (nu - 2)`` is finite only for ``nu > 2``; a
    smaller ``nu`` is refused (no second-moment theory exists for it).
    """

    def __init__(self, df: float, scale: float = 1.0, mean: float = 1.0) -> None:
        nu = _real("df", df)
        s = _real("scale", scale)
        if nu <= 2.0:
            raise ValueError(
                f"a Student-t channel factor has finite variance only for df > 2, found "
                f"df={df!r} (infinite variance: no mean-square theory)"
            )
        if s < 0:
            raise ValueError(f"scale must be >= 0, found {scale!r}")
        self.df, self.scale, self.mean = nu, s, _real("mean", mean)
        self.variance = s * s * nu / (nu - 2.0)
        self._check()

    def standardized(self, rng, shape, dtype=np.float64):
        return (rng.standard_t(self.df, shape) * math.sqrt((self.df - 2.0) / self.df)).astype(
            dtype
        )

    def __repr__(self) -> str:
        return f"StudentTFactor(df={self.df:g}, scale={self.scale:g}, mean={self.mean:g})"


LAW_KINDS = {
    "gaussian": GaussianFactor,
    "bernoulli": BernoulliFading,
    "log_quantizer": DitheredLogQuantizer,
    "student_t": StudentTFactor,
}


def make_law(spec: Any) -> ChannelLaw:
    """A :class:`ChannelLaw` from itself or a mapping ``{"kind": ..., **params}``.

    Examples: ``{"kind": "bernoulli", "p": 0.7}``, ``{"kind": "log_quantizer",
    "rho": 0.5}``, ``{"kind": "gaussian", "std": 0.3}``.
    """
    if isinstance(spec, ChannelLaw):
        return spec
    if not isinstance(spec, dict) or "kind" not in spec:
        raise TypeError(
            f"a channel law must be a ChannelLaw or a mapping with a 'kind' among "
            f"{sorted(LAW_KINDS)}, found {spec!r}"
        )
    params = dict(spec)
    kind = params.pop("kind")
    if kind not in LAW_KINDS:
        raise ValueError(f"law kind must be one of {sorted(LAW_KINDS)}, found {kind!r}")
    try:
        return LAW_KINDS[kind](**params)
    except TypeError as exc:
        raise TypeError(f"bad parameters {sorted(params)} for law {kind!r}: {exc}") from None
