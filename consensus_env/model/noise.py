"""Noise intensity models ``f_ji`` and the Brownian coupling of the channels.

Agent ``i`` measures neighbour ``j`` as (paper, eq. (2))::

    y_ji = x_j + f_ji(x_j - x_i) xi_ji,       int_0^t xi_ji ds = w_ji(t),

with ``f_ji: R^n -> R^n`` and one *scalar* Brownian motion ``w_ji`` per
channel, shared by the ``n`` components of ``f_ji(x_j - x_i)``.

Intensity models (all satisfy Assumption 2.1, ``||f_ji(x)|| <= sigma_bar ||x||``):

* :class:`HomogeneousNoise` -- ``f_ji(x) = sigma x`` (Corollary 4.1).
* :class:`ChannelNoise` -- ``f_ji(x) = sigma_ji x`` (Theorem 4.2).
* :class:`MatrixNoise` -- ``f_ji(x) = Sigma_ji x`` with ``Sigma_ji`` an
  ``n x n`` matrix that may couple state components (Theorem 4.1).
* :class:`FunctionNoise` -- a general vectorised callable with a declared
  growth bound ``sigma_bar`` (Assumption 2.1, Theorems 3.1-3.2).
* :func:`log_quantizer` -- Remark 2.1, logarithmic quantisation as white noise.
* :func:`gaussian_fading` -- Remark 2.2, Gaussian fading channels.

Brownian coupling (``coupling=``):

* ``"independent"`` -- one Brownian motion per directed channel (Assumption 2.2).
* ``"symmetric"`` -- one per undirected link, ``w_ji = w_ij`` (Assumption 4.1).

A model is network-agnostic; :meth:`NoiseModel.bind` resolves it against a
:class:`~consensus_env.model.network.Network` and state dimension ``n`` into a
:class:`BoundNoise` holding per-channel arrays in the network's channel order,
in one of the forms of :data:`BOUND_FORMS` (``"scalar"``, ``"matrix"``,
``"function"``).

Named noise kinds (:data:`NOISE_KINDS`) turn the plain fields of a
:class:`NoiseSpec` (a scenario's ``noise``, ``sigma``, ``sigma_links``, ...) into a
model: ``"homogeneous"``, ``"channel"``, ``"matrix"`` and ``"log_quantizer"``.
A new kind is one :class:`NoiseKind` subclass and one :func:`register_noise_kind`.

The models live in :mod:`consensus_env.model.noise_models`, the named kinds in
:mod:`consensus_env.model.noise_kinds`; every name is served from here.
"""

from __future__ import annotations

from consensus_env.model.bound_noise import BOUND_FORMS, BoundNoise
from consensus_env.model.noise_kinds import (
    NOISE_KINDS,
    NoiseFields,
    NoiseKind,
    NoiseSpec,
    NoiseSpecError,
    register_noise_kind,
)
from consensus_env.model.noise_kinds import ChannelKind as ChannelKind
from consensus_env.model.noise_kinds import HomogeneousKind as HomogeneousKind
from consensus_env.model.noise_kinds import LogQuantizerKind as LogQuantizerKind
from consensus_env.model.noise_kinds import MatrixKind as MatrixKind
from consensus_env.model.noise_models import (
    COUPLINGS,
    ChannelNoise,
    Coupling,
    FunctionNoise,
    HomogeneousNoise,
    MatrixNoise,
    NoiseModel,
    bind_noise,
    gaussian_fading,
    log_quantizer,
)
from consensus_env.model.noise_models import _check_coupling as _check_coupling

__all__ = [
    "BOUND_FORMS",
    "COUPLINGS",
    "NOISE_KINDS",
    "BoundNoise",
    "ChannelNoise",
    "Coupling",
    "FunctionNoise",
    "HomogeneousNoise",
    "MatrixNoise",
    "NoiseFields",
    "NoiseKind",
    "NoiseModel",
    "NoiseSpec",
    "NoiseSpecError",
    "bind_noise",
    "gaussian_fading",
    "log_quantizer",
    "register_noise_kind",
]
