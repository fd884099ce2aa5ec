"""Exact expected episode returns of open-problem scenarios, and their optimal gains.

For a scenario with one open-problem field (``channel_law``, ``link_failure``,
``leader`` or ``delay_steps``), the ``ms`` reward without clipping and
isotropic normal initial states, the expected return of an open-loop
schedule of common gains ``k_t`` is a linear functional of that model's exact
second-moment recursion::

    E[return] = -sum_t E[||delta_t||^2 / ||delta_0||^2] - effort_weight sum_t k_t^2,

started from the normalised moment ``E[delta_0 delta_0^T / ||delta_0||^2] =
I / d`` in disagreement coordinates (``d = (N - 1) n``; for the leader's
ramp also ``E[1 / ||delta_0||^2] = 1 / (s^2 (d - 2))``, ``s`` the init scale).
Each control interval applies ``substeps`` steps of the model's recursion (the integrator's chain):
:mod:`~consensus_env.open_problems.discrete` (``h = 1``),
:mod:`~consensus_env.open_problems.link_failure` (averaged or mode-conditioned
interval operators), :mod:`~consensus_env.open_problems.delay` (augmented state)
or :mod:`~consensus_env.open_problems.leader` (tracking error, read out as
``||delta||^2``).  Anything else (several fields at once, per-agent gains, the
drift weight, other rewards or initial laws) returns ``None``: no exact value
is claimed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from consensus_env.exact.returns import accumulated_return
from consensus_env.model.network import Network
from consensus_env.model.noise import NoiseModel
from consensus_env.open_problems.delay import DelayedConsensus
from consensus_env.open_problems.discrete import DiscreteConsensus
from consensus_env.open_problems.leader import LeaderTracking
from consensus_env.open_problems.link_failure import LinkFailures
from consensus_env.scenario.open_problem_fields import has_open_problem_fields

__all__ = ["open_problem_expected_return", "scenario_link_failures", "supports_exact_return"]

_CACHE: dict[str, Any] = {}


def _fields(sc: Any) -> list[str]:
    return [
        f
        for f, on in (
            ("channel_law", sc.channel_law),
            ("link_failure", sc.link_failure),
            ("leader", sc.leader),
            ("delay_steps", sc.delay_steps),
        )
        if on
    ]


def supports_exact_return(sc: Any) -> bool:
    """Whether :func:`open_problem_expected_return` has an exact value for ``sc``."""
    return (
        has_open_problem_fields(sc)
        and len(_fields(sc)) == 1
        and sc.reward == "ms"
        and sc.reward_clip is None
        and sc.drift_weight == 0
        and sc.init == "normal"
        and sc.sigma_range is None
        and not sc.resample_graph
    )


Model = tuple[np.ndarray, Callable[[float, np.ndarray], np.ndarray], np.ndarray]


def _model(sc: Any) -> Model:
    """``(initial state, one-interval map (k, state) -> state, readout weights)``."""
    net, noise = sc.build_network(), sc.build_noise()
    field = _fields(sc)[0]
    d = (net.num_agents - 1) * sc.state_dim
    return _BUILDERS[field](sc, net, noise, d)


def _cached_step(make: Callable[[float], np.ndarray]) -> Callable[[float, np.ndarray], np.ndarray]:
    """``(k, v) -> make(k) @ v`` with the matrices kept by gain."""
    mats: dict[float, np.ndarray] = {}

    def step(k: float, v: np.ndarray) -> np.ndarray:
        if k not in mats:
            mats[k] = make(k)
        return mats[k] @ v

    return step


def _discrete_model(sc: Any, net: Network, noise: NoiseModel, d: int) -> Model:
    """``substeps`` steps of the discrete chain's moment map ``M`` per interval."""
    dc = DiscreteConsensus(net, dict(sc.channel_law), coupling=sc.coupling, state_dim=sc.state_dim)
    ops = dc.operators
    step = _cached_step(lambda k: np.linalg.matrix_power(ops.em_step(k, 1.0), sc.substeps))
    return (np.eye(d) / d).ravel(), step, np.eye(d).ravel()


def scenario_link_failures(sc: Any, net: Network, noise: Any) -> LinkFailures:
    """The link-failure model of a scenario's ``link_failure`` field, on its interval grid
    (``dt`` the control interval, ``substeps`` Euler steps per interval)."""
    return LinkFailures(
        net,
        noise,
        float(sc.link_failure["p"]),
        recover=sc.link_failure.get("recover"),
        dt=sc.control_interval,
        substeps=sc.substeps,
        state_dim=sc.state_dim,
    )


def _link_failure_model(sc: Any, net: Network, noise: NoiseModel, d: int) -> Model:
    """The averaged (i.i.d.) or mode-conditioned (Markov) interval operators."""
    lf = scenario_link_failures(sc, net, noise)
    p0, w = (np.eye(d) / d).ravel(), np.eye(d).ravel()
    if lf.is_iid:
        return p0, _cached_step(lf.averaged_operator), w
    pi = lf.stationary()
    mats: dict[float, np.ndarray] = {}

    def step(k: float, v: np.ndarray) -> np.ndarray:
        if k not in mats:
            mats.clear()
            mats[k] = lf.interval_operators(k)
        tm = mats[k]
        return lf._mix(np.einsum("mpq,mq->mp", tm, v.reshape(tm.shape[0], -1))).ravel()

    return (pi[:, None] * p0[None, :]).ravel(), step, np.tile(w, pi.size)


def _delay_model(sc: Any, net: Network, noise: NoiseModel, d: int) -> Model:
    """``substeps`` steps of the augmented-state moment map."""
    dl = DelayedConsensus(net, noise, sc.delay_steps, h=sc.dt, state_dim=sc.state_dim)
    s0 = np.kron(np.ones((dl.tau + 1, dl.tau + 1)), np.eye(d) / d)
    wd = np.zeros((dl.dim, dl.dim))
    wd[:d, :d] = np.eye(d)

    def step(k: float, v: np.ndarray) -> np.ndarray:
        s = v.reshape(dl.dim, dl.dim)
        for _ in range(sc.substeps):
            s = dl._apply(k, s)
        return s.ravel()

    return s0.ravel(), step, wd.ravel()


def _leader_model(sc: Any, net: Network, noise: NoiseModel, d: int) -> Model:
    """The tracking error's augmented EM recursion, read out as ``||delta||^2``."""
    n = sc.state_dim
    lt = LeaderTracking(
        net, noise, int(sc.leader["agent"]), velocity=sc.leader.get("velocity", 0.0), state_dim=n
    )
    big_n, lead, f = net.num_agents, lt.leader, lt.followers
    eye_n = np.eye(n)
    t = np.zeros((big_n - 1, big_n))
    t[np.arange(big_n - 1), f] = 1.0
    t[:, lead] -= 1.0  # e = T delta
    emb = np.zeros((big_n, big_n - 1))
    emb[f, np.arange(big_n - 1)] = 1.0  # x - 1 x_l = E e
    proj = np.eye(big_n) - 1.0 / big_n
    fn = (big_n - 1) * n
    s0 = np.zeros((fn + 1, fn + 1))
    s0[:fn, :fn] = np.kron(t @ proj @ t.T / d, eye_n)
    # ||delta_0||^2 = init_scale^2 chi^2_d: E[1 / ||delta_0||^2] = 1 / (init_scale^2 (d - 2))
    s0[-1, -1] = 1.0 / (sc.init_scale**2 * (d - 2)) if d > 2 else math.inf
    wl = np.zeros((fn + 1, fn + 1))
    wl[:fn, :fn] = np.kron(emb.T @ proj @ emb, eye_n)
    h = sc.dt

    def step(k: float, v: np.ndarray) -> np.ndarray:
        a, g = lt._augmented(k)
        phi = np.eye(a.shape[0]) + h * a
        s = v.reshape(fn + 1, fn + 1)
        for _ in range(sc.substeps):
            s = phi @ s @ phi.T + h * np.einsum("cij,jk,clk->il", g, s, g)
        return s.ravel()

    if not np.any(lt.velocity):
        s0[-1, -1] = 0.0  # the constant component never enters
    return s0.ravel(), step, wl.ravel()


_BUILDERS: dict[str, Callable[[Any, Network, NoiseModel, int], Model]] = {
    "channel_law": _discrete_model,
    "link_failure": _link_failure_model,
    "delay_steps": _delay_model,
    "leader": _leader_model,
}


def open_problem_expected_return(sc: Any, schedule: Any) -> float | None:
    """Exact expected return of a schedule of common gains (module docstring), or
    ``None`` where no exact value exists (see :func:`supports_exact_return`)."""
    if not supports_exact_return(sc):
        return None
    ks = np.asarray(schedule, dtype=np.float64)
    if ks.ndim != 1:
        if ks.ndim == 2 and np.all(ks == ks[:, :1]):
            ks = ks[:, 0]
        else:
            return None
    if ks.shape[0] != sc.max_steps:
        raise ValueError(f"schedule needs {sc.max_steps} steps, found {ks.shape[0]}")
    key = repr(sorted(sc.to_dict().items()))
    if key not in _CACHE:
        if len(_CACHE) > 16:
            _CACHE.clear()
        _CACHE[key] = _model(sc)
    v, step, w = _CACHE[key]
    total = accumulated_return(v, lambda k, v: step(float(k), v), w, ks)
    return total - sc.effort_weight * float(np.sum(ks**2))
