"""The choice of ``P`` and of the rate ``alpha`` of a scenario's closed-loop certificate.

:func:`design_certificate` carries out :mod:`agents.certificate`'s "Choice of ``P``":
anchor gains (``k*``, the exact rate-optimal common gain, :func:`local_k_star`
for per-agent gains, the caller's), candidate Lyapunov matrices (``I``, each
anchor's frozen-chain Lyapunov solution and its mixture with ``I``, and
:func:`common_lyapunov` of all anchors), and the candidate that certifies the
most anchors and reaches furthest along them.
:meth:`~agents.certificate.ClosedLoopCertificate.for_scenario` builds the
certificate from its result.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.certificate_form import (
    NoCertifiedGain,
    QuadraticForm,
    positive_definite,
    unit_operators,
)
from consensus_env.exact.dense import MomentEngine, ms_gain_threshold
from consensus_env.scenario.spec import Scenario

__all__ = ["CertificateChoice", "common_lyapunov", "design_certificate", "local_k_star"]


@dataclass(frozen=True)
class CertificateChoice:
    """The arguments of :class:`~agents.certificate.ClosedLoopCertificate` for a scenario.

    Attributes
    ----------
    engine : MomentEngine
        The scenario's exact moment engine.
    p : ndarray, shape (d, d)
        The chosen ``P``, scaled to spectral norm 1.
    rate : float
        ``alpha = rate_fraction * min_a r_P(k_a)`` over the certified anchors.
    step : float
        The Euler-Maruyama step ``h`` certified.
    gain_range : (float, float)
        The scenario's action box.
    centre : ndarray, shape (N,)
        The certified anchor of the largest exact frozen-gain rate.
    """

    engine: MomentEngine
    p: np.ndarray
    rate: float
    step: float
    gain_range: tuple[float, float]
    centre: np.ndarray


def design_certificate(
    scenario: Scenario,
    *,
    anchors: Sequence[Any] = (),
    per_agent: bool | None = None,
    rate_fraction: float = 0.05,
    step: float | None = None,
    engine: MomentEngine | None = None,
) -> CertificateChoice:
    """``P``, ``alpha`` and the centre of the certificate of a scenario
    (:mod:`agents.certificate`, "Choice of P").

    Parameters
    ----------
    scenario : Scenario
        Fixed graph, linear noise, no open-problem model.
    anchors : sequence of float or array_like (N,)
        Gains the set should contain (besides ``k*`` and the exact rate-optimal
        common gain); clipped to the action range; unstable ones are dropped.
    per_agent : bool, optional
        Also anchor the per-agent gains of :func:`local_k_star` (the
        paper's rule at each agent's own channels; a cheap stand-in for
        the exact per-agent optimum, which can be passed in ``anchors``).
        Default: for per-agent action modes (``"gain"``).
    rate_fraction : float
        ``alpha`` as a fraction in ``(0, 1)`` of the smallest certified rate of
        the anchors under the chosen ``P``.
    step : float, optional
        Euler-Maruyama step to certify; default the scenario's ``dt``.
    engine : MomentEngine, optional
        Reuse an engine built for the scenario.

    Raises
    ------
    NoCertifiedGain
        If no anchor in the action range is m.s. stable, or no candidate
        ``P`` certifies them; the message names the range and the exact
        frozen-gain interval of common gains (the certified one lies inside).

    Notes
    -----
    The score of a candidate ``P`` is the size of ``C_0(P)`` along the anchors:
    ``sum_a log(min(s_a, s_box,a) / s_box,a)`` over the anchor directions
    ``u_a = k_a`` and the common direction ``1``, with ``s_a`` the largest
    ``s`` such that ``s u_a in C_0(P)`` and ``s_box,a = hi / max(u_a)`` where
    the ray leaves the action box.  Candidates that do not certify every
    anchor are discarded.
    """
    if isinstance(rate_fraction, bool) or not (
        isinstance(rate_fraction, int | float) and 0 < rate_fraction < 1
    ):
        raise ValueError(f"rate_fraction must be in (0, 1), found {rate_fraction!r}")
    net = scenario.build_network()
    noise = scenario.build_noise(net).bind(net, scenario.state_dim)
    eng = engine if engine is not None else MomentEngine(net, noise, scenario.state_dim)
    lo, hi = scenario.gain_range
    h = scenario.dt if step is None else float(step)
    if per_agent is None:
        per_agent = scenario.action_mode == "gain"
    vecs = _anchor_vectors(scenario, eng, net, noise, anchors, per_agent)
    anchor_k, exact = _stable_anchors(eng, vecs, lo, hi)
    best = best_r = None
    if anchor_k:
        ks = np.array(anchor_k)
        a_unit, h_unit = unit_operators(eng)
        cands = _candidates(eng, a_unit, h_unit, anchor_k, exact, h)
        best, best_r = _best_candidate(cands, a_unit, h_unit, ks, hi, h)
    if not anchor_k or best is None:
        k_c = ms_gain_threshold(net, noise, state_dim=eng.n)
        raise NoCertifiedGain(
            f"scenario {scenario.name!r}: its action range [{lo:g}, {hi:g}] contains no "
            "gain the closed-loop certificate can certify (no m.s.-stable anchor gain in "
            f"it); the common gains that are m.s. stable even frozen are (0, {k_c:.6g}), "
            "and the certified ones lie inside that interval"
        )
    alpha = rate_fraction * float(np.min(best_r[best_r > 0]))
    # The centre: the certified anchor of the largest exact frozen-gain rate.
    centre = ks[int(np.argmax(np.where(best_r > 0, exact, -np.inf)))]
    return CertificateChoice(eng, best / np.linalg.norm(best, 2), alpha, h, (lo, hi), centre)


def _anchor_vectors(
    scenario: Scenario,
    eng: MomentEngine,
    net: Any,
    noise: Any,
    anchors: Sequence[Any],
    per_agent: bool,
) -> list[np.ndarray]:
    """``k*`` and the exact rate-optimal common gain (cached per scenario), the
    per-agent rule where ``per_agent``, and the caller's ``anchors``, as (N,) vectors."""
    from consensus_env.exact.dense import optimal_constant_gain
    from consensus_env.theory import k_star_sigma_bar

    big_n = eng.N
    key = json.dumps(scenario.to_dict(), sort_keys=True, default=str)
    if key not in _ANCHORS:
        found = [float(k_star_sigma_bar(net, noise, scenario.state_dim))]
        found.append(float(optimal_constant_gain(net, noise, state_dim=eng.n).gain))
        _ANCHORS[key] = [np.full(big_n, g) for g in found]
    vecs = list(_ANCHORS[key])
    if per_agent:
        vecs.append(local_k_star(eng))
    for a in anchors:
        av = np.asarray(a, dtype=np.float64).reshape(-1)
        vecs.append(np.broadcast_to(av, (big_n,)).copy() if av.size == 1 else av)
    return vecs


def _stable_anchors(
    eng: MomentEngine, vecs: list[np.ndarray], lo: float, hi: float
) -> tuple[list[np.ndarray], list[float]]:
    """The distinct, nonzero anchors clipped to ``[lo, hi]`` that are m.s. stable
    frozen, with their exact rates."""
    anchor_k, exact = [], []
    for v in vecs:
        v = np.clip(v, lo, hi)
        if np.all(v == 0) or any(np.allclose(v, w) for w in anchor_k):
            continue
        st = eng.stability(eng.gains(v))
        if st.stable:
            anchor_k.append(v)
            exact.append(st.rate)
    return anchor_k, exact


def _candidates(
    eng: MomentEngine,
    a_unit: np.ndarray,
    h_unit: np.ndarray,
    anchor_k: list[np.ndarray],
    exact: list[float],
    h: float,
) -> list[np.ndarray]:
    """The candidate ``P`` (:mod:`agents.certificate`, "Choice of ``P``")."""
    d = eng.d
    eye = np.eye(d)
    cands = [eye]
    for v in anchor_k:
        # L*_v(P) + h A^T P A = -I (the Euler-Maruyama chain's Lyapunov equation
        # divided by h; the SDE's for h = 0), row-major vec(A^T P A) = (A^T (x) A^T) vec P.
        a_v = np.einsum("i,ipq->pq", v, a_unit)
        op = eng.generator(eng.gains(v), "dd").T + h * np.kron(a_v.T, a_v.T)
        pa = np.linalg.solve(op, -eye.reshape(-1)).reshape(d, d)
        pa = 0.5 * (pa + pa.T) / np.trace(pa)
        cands += [pa, 0.5 * (pa + eye / d)]
    if len(anchor_k) > 1:
        cands.append(common_lyapunov(a_unit, h_unit, np.array(anchor_k), np.array(exact), h))
    return cands


def _best_candidate(
    cands: list[np.ndarray],
    a_unit: np.ndarray,
    h_unit: np.ndarray,
    ks: np.ndarray,
    hi: float,
    h: float,
) -> tuple[np.ndarray | None, np.ndarray]:
    """The candidate of the best score (:func:`design_certificate`, Notes) and the
    certified rates of the anchors under it."""
    big_n = ks.shape[1]
    dirs = np.vstack([ks, np.ones((1, big_n))])
    s_box = hi / dirs.max(axis=1)
    best, best_score, best_r = None, (0, -np.inf), np.zeros(0)
    for p in cands:
        if not positive_definite(p[None])[0]:
            continue
        form = QuadraticForm(a_unit, h_unit, p, h)
        r = form.rate(ks)
        if not np.any(r > 0):
            continue
        reach = np.array([form.extent(u, 0.0).high for u in dirs])
        score = (
            int(np.sum(r > 0)),
            float(np.sum(np.log(np.clip(reach, 1e-300, s_box) / s_box))),
        )
        if best is None or score > best_score:
            best, best_score, best_r = p, score, r
    return best, best_r


def common_lyapunov(
    a_unit: np.ndarray,
    h_unit: np.ndarray,
    gains: np.ndarray,
    weights: np.ndarray,
    h: float = 0.0,
    *,
    iterations: int = 400,
    step: float = 0.5,
) -> np.ndarray:
    r"""A common ``P`` for several gains: mirror descent on the spectraplex.

    Minimises the convex function ``phi(P) = max_a lambda_max(F_a(P)) / w_a``
    over ``{P >= 0, tr P = 1}``, where ``F_a(P) = L*_{k_a}(P) + h A_a^T P A_a`` is
    linear in ``P`` (``phi(P) < 0`` iff ``P`` certifies every ``k_a``).  A
    subgradient is ``F_a^*(v v^T) / w_a`` for the maximising ``a`` and its top
    eigenvector ``v``, with the adjoint ``F_a^*(X) = A_a X + X A_a^T + sum_c G_c X
    G_c^T + h A_a X A_a^T``.  Matrix exponentiated gradient,
    ``P_{t+1} = exp(Y_{t+1}) / tr exp(Y_{t+1})``, ``Y_{t+1} = Y_t - eta_t g_t / ||g_t||``
    with ``eta_t = step / sqrt(t + 1)``, keeps ``P`` positive definite; the
    best iterate is returned.

    Parameters
    ----------
    a_unit, h_unit : ndarray
        :func:`unit_operators`.
    gains : ndarray, shape (M, N)
        The gains ``k_a``.
    weights : ndarray, shape (M,)
        Positive ``w_a`` (e.g. the exact frozen-gain rates).
    h : float
        Euler-Maruyama step (``0``: the SDE).
    """
    d = a_unit.shape[1]
    a = np.einsum("mi,ipq->mpq", gains, a_unit)
    g = np.einsum("mi,icpq->mcpq", gains, h_unit)
    y = np.zeros((d, d))
    p = np.eye(d) / d
    best, best_val = p, np.inf
    for it in range(iterations):
        fa = a.transpose(0, 2, 1) @ p + p @ a
        fa += np.einsum("mcqp,qr,mcrs->mps", g, p, g)
        if h:
            fa += h * a.transpose(0, 2, 1) @ p @ a
        ev, vec = np.linalg.eigh(0.5 * (fa + fa.transpose(0, 2, 1)))
        vals = ev[:, -1] / weights
        j = int(np.argmax(vals))
        if vals[j] < best_val:
            best, best_val = p, float(vals[j])
        v = vec[j, :, -1]
        av = a[j] @ v
        gv = g[j] @ v
        grad = np.outer(av, v) + np.outer(v, av) + gv.T @ gv + h * np.outer(av, av)
        grad /= max(np.linalg.norm(grad), 1e-300)
        y -= step / np.sqrt(it + 1.0) * grad
        w, u = np.linalg.eigh(0.5 * (y + y.T))
        e = np.exp(w - w.max())
        p = (u * (e / e.sum())) @ u.T
    return best


def local_k_star(engine: MomentEngine) -> np.ndarray:
    """``k_i = N / (2 (N-1) s_i^2)``, ``s_i^2`` the mean squared intensity
    ``||Sigma_e||_2^2`` of agent ``i``'s incoming channels (the paper's ``k*``
    rule applied agent by agent), shape (N,)."""
    net = engine.network
    s2 = np.linalg.norm(engine.sigmas, ord=2, axis=(1, 2)) ** 2
    tot = np.zeros(engine.N)
    cnt = np.zeros(engine.N)
    np.add.at(tot, net.receivers, s2)
    np.add.at(cnt, net.receivers, 1.0)
    mean = np.maximum(tot / np.maximum(cnt, 1.0), 1e-300)
    return engine.N / (2.0 * (engine.N - 1) * mean)


#: Anchor gains per scenario (k*, the rate-optimal common and per-agent gains).
_ANCHORS: dict[str, list[np.ndarray]] = {}
