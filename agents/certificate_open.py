r"""The closed-loop certificate of the open-problem models: leader, link failures, delay.

Model
-----
Each model runs, on the integrator's Euler-Maruyama chain at step ``h``, the
switched linear chain of :mod:`agents.certificate_maps`: ``X_{j+1} = F_m(k) X_j +
sqrt(h) sum_c H_{m,c}(k) X_j z_{c,j}`` with ``F_m`` affine and ``H_{m,c}`` linear in the
per-agent gains ``k``, held over the ``s = substeps`` steps of a control interval:

* **leader** (:mod:`consensus_env.open_problems.leader`): the env forces the
  leader's gain to 0, so ``X = delta_bar`` with ``F(k) = I + h sum_{i != l} k_i A_i``,
  ``H_c(k) = sum_{i != l} k_i H_{c,i}`` (the operators annihilate consensus even
  with unequal gains), plus the constant input ``h b``, ``b = phi^T (e_l (x) v)``
  of a moving leader; the tracking error is ``e = T delta`` (``e_i = delta_i - delta_l``);
* **link failures** (:mod:`consensus_env.open_problems.link_failure`): one mode
  per link state ``b in {0, 1}^M``, drawn per interval (i.i.d. or Gilbert-Elliott
  Markov) after the gain is chosen, ``F_b(k) = I + h sum_l b_l A_l(k)``,
  ``H_{b,c}(k) = b_{l(c)} G_c(k)``;
* **delay** (:mod:`consensus_env.open_problems.delay`): the augmented history
  ``X = (delta(t), .., delta(t - tau))``, ``F(k) = F_0 + sum_i k_i F_i`` (the shift,
  with ``h A(k)`` acting on ``delta(t - tau)``), ``H_c(k) X = (G_c(k) delta(t - tau), 0..)``:
  affine in ``k`` because the env applies the *current* gain to the delayed
  measurement.  The augmented moment map is therefore quadratic in ``k``, and the
  convexity argument below goes through.

Certified set and its convexity
-------------------------------
Fix ``P = R R^T > 0`` on ``X`` and per-mode factors ``beta_m > 0``.  The set is

.. math::

    C(P, \beta) = \{k : \Phi^*_{m,k}(P) = F_m(k)^T P F_m(k)
        + h \textstyle\sum_c H_{m,c}(k)^T P H_{m,c}(k) \preceq \beta_m P\ \ \forall m\}
      = \{k : \|W_m(k)\|_2 \le \sqrt{\beta_m}\ \ \forall m\},

with ``W_m(k) = [R^T F_m(k) R^{-T}; sqrt(h) R^T H_{m,1}(k) R^{-T}; ..]`` affine in
``k``.  A spectral norm of an affine function is convex, so each condition, and
their intersection, is convex in ``k`` (equivalently: ``x^T Phi*_{m,k}(P) x =
||P^{1/2} F_m(k) x||^2 + h sum_c ||P^{1/2} H_{m,c}(k) x||^2`` is a convex quadratic
in ``k`` for every ``x``).  The box ``[lo, hi]^N`` is convex too.

Guarantee.  Let the gain ``k_t`` of interval ``t`` be any function of the past
(any policy, any observation, switching every interval) with ``k_t in C``.  The
mode of interval ``t`` is drawn after ``k_t`` from the link chain, and the
normals are independent of both, so with ``V = E[X^T P X]``:

* within the interval, ``E[V_{j+1} | past, m] <= beta_m V_j`` step by step, so
  ``E[V_{t+1} | F_t, m_t] <= beta_{m_t}^s V_t``;
* one mode (leader with ``v = 0``, delay): ``rho = beta^s``;
* i.i.d. links: ``rho = sum_m pi(m) beta_m^s``;
* Markov links: ``P(m_t = m' | F_t) = Pi(m_{t-1}, m')``, so
  ``rho = max_m sum_{m'} Pi(m, m') beta_{m'}^s``,

and ``E[V_t] <= rho^t V_0``: the certified rate per unit time is
``alpha = -ln(rho) / D`` (``D`` the control interval), and
``E||delta_t||^2 <= cond(P) rho^t E||delta_0||^2`` (for the delay, with ``V_0`` the
history's moment).  For a moving leader Minkowski's inequality in ``L^2`` gives
``sqrt(V_{j+1}) <= sqrt(beta) sqrt(V_j) + ||h b||_P``: the second moment stays below
``(sqrt(V_0) beta^{j/2} + ||h b||_P / (1 - sqrt(beta)))^2`` (mean-square bounded
tracking, not decay).

A single ``P`` for all modes makes the per-mode factors do the work: the
all-down mode has ``Phi* = P`` (``beta >= 1`` there), and with per-agent gains a
single-link mode moves the plain average, so no ``P`` gives ``beta_m < 1`` in
every mode; only ``rho < 1`` is needed.

Choice of ``P`` and ``beta``
----------------------------
:func:`open_certificate` takes anchor gains (the paper's ``k*`` at ``sigma_bar``,
fractions of an upper gain, the caller's), drops those whose frozen per-step
moment map (mode-averaged) has no positive-definite Lyapunov solution
``E_m Phi*_{m,k}(P) - P = -h I``, and tries ``P = I`` and each anchor's solution.
For a candidate, ``b_m(k_a) = lambda_max(P^{-1} Phi*_{m,k_a}(P))``; the anchors with
``rho < 1`` at ``beta_m = b_m(k_a)`` are certified.  The candidate that certifies
the most anchors (then the smallest ``rho``) wins; ``beta_m = max_a b_m(k_a) +
eps`` over the certified anchors, with ``eps > 0`` set by bisection so that the
certified rate is ``rate_fraction`` times that at ``eps = 0``; the centre of the
projection is the anchor of the smallest ``rho``.

Projection
----------
As in :mod:`agents.certificate`: per-agent gains move along the ray to the
centre, ``c + t (k - c)`` with the largest feasible ``t in [0, 1]`` (bisection
with a batched Cholesky test of ``beta_m I - Gram_m``; convexity makes the
feasible ``t`` an interval); common gains are clipped to the certified
interval of common gains (found once by bisection on the line ``s 1``).

Where it refuses
----------------
Several open-problem fields at once, the discrete channel laws
(``channel_law``: another model), noise that is not scalar linear
(``sigma_e x``, which the model operators need), more than
:data:`~consensus_env.open_problems.link_failure.MAX_LINKS` links (``2^M`` modes),
or a moment dimension above :data:`MAX_DIM` (the Lyapunov solve is
``D^2 x D^2``): :class:`UnsupportedModel` names the field and the reason.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from agents.certificate_form import CertifiedInterval, NoCertifiedGain, positive_definite
from agents.certificate_maps import build_maps
from consensus_env.open_problems.link_failure import MAX_LINKS
from consensus_env.scenario.spec import Scenario

__all__ = [
    "MAX_DIM",
    "OpenProblemCertificate",
    "UnsupportedModel",
    "check_supported",
    "interval_factor",
    "open_certificate",
    "open_problem_field",
]

#: Largest moment dimension ``D`` (the Lyapunov solve of the design is ``D^2 x D^2``).
MAX_DIM = 50
#: Gain vectors whose ray polynomials are held at once in :meth:`OpenProblemCertificate.max_step`.
_ROWS = 32
#: Fields the certificate supports (one at a time).
SUPPORTED = ("leader", "link_failure", "delay_steps")


class UnsupportedModel(ValueError):
    """The scenario's open-problem model has no certificate here (the message says why)."""


class OpenProblemCertificate:
    """``C(P, beta)`` of the module docstring and its projection.

    Parameters
    ----------
    maps : SingleModeMaps or LinkModeMaps
        The model's one-step maps.
    p : ndarray, shape (D, D)
        Symmetric positive definite ``P``.
    betas : ndarray, shape (modes,)
        Per-step factors ``beta_m``.
    substeps : int
        Steps per control interval ``s``.
    interval : float
        Control interval ``D``.
    gain_range : (float, float)
        Action box of each agent's gain.
    centre : ndarray, shape (N,)
        A gain vector in ``C`` and the box.
    free : ndarray of bool, shape (N,)
        Agents whose gain the env uses (``False``: the leader, forced to 0).
    weights : ndarray, shape (modes,), optional
        Stationary mode probabilities (i.i.d. links); ``None`` for one mode.
    link_transition : ndarray, shape (2, 2), optional
        One link's transition matrix (Markov links).
    field : str
        The open-problem field certified.
    """

    def __init__(
        self,
        maps: Any,
        p: np.ndarray,
        betas: np.ndarray,
        *,
        substeps: int,
        interval: float,
        gain_range: tuple[float, float],
        centre: np.ndarray,
        free: np.ndarray,
        weights: np.ndarray | None = None,
        link_transition: np.ndarray | None = None,
        field: str = "",
    ) -> None:
        self.maps, self.field = maps, field
        self.p = 0.5 * (p + p.T)
        self.betas = np.asarray(betas, dtype=np.float64)
        self.substeps, self.control_interval = int(substeps), float(interval)
        self.gain_range = (float(gain_range[0]), float(gain_range[1]))
        self.free = np.asarray(free, dtype=bool)
        self.num_agents = self.free.size
        self.weights, self.link_transition = weights, link_transition
        self.factor = interval_factor(self.betas, substeps, weights, link_transition)
        self.rate = -np.log(self.factor) / self.control_interval if self.factor > 0 else np.inf
        maps.whiten(np.linalg.cholesky(self.p))
        c = np.asarray(centre, dtype=np.float64).reshape(-1)
        lo, hi = self.gain_range
        if not (self.factor < 1 and self._in_box(c[None])[0] and self.contains(c[None])[0]):
            raise NoCertifiedGain(
                f"the centre {np.round(c, 6).tolist()} is not a certified gain in the action "
                f"range [{lo:g}, {hi:g}] ({field} certificate, factor {self.factor:.6g})"
            )
        self.centre = c
        self.interval_common = self._common_interval()

    # ------------------------------------------------------------ queries
    @property
    def interval(self) -> CertifiedInterval:
        """The certified common gains ``{s : s 1 in C}`` (before the action range)."""
        return self.interval_common

    def _in_box(self, k: np.ndarray) -> np.ndarray:
        lo, hi = self.gain_range
        f = k[:, self.free] if k.shape[1] > 1 else k
        return np.all((f >= lo) & (f <= hi), axis=1)

    def _full(self, gains: Any) -> np.ndarray:
        k = np.asarray(gains, dtype=np.float64)
        if k.ndim != 2 or k.shape[1] not in (1, self.num_agents):
            raise ValueError(
                f"gains must have shape (B, {self.num_agents}) or (B, 1), found {k.shape}"
            )
        return np.ascontiguousarray(np.broadcast_to(k, (k.shape[0], self.num_agents)))

    def step_factors(self, gains: Any) -> np.ndarray:
        """``b_m(k) = lambda_max(P^{-1} Phi*_{m,k}(P))`` per row and mode, (B, modes)."""
        return np.linalg.eigvalsh(self.maps.gram(self._full(gains)))[..., -1]

    def contains(self, gains: Any) -> np.ndarray:
        """Whether each gain vector (B, N) (or common gain (B, 1)) lies in ``C``."""
        k = self._full(gains)
        g = self.maps.gram(k)
        b, m, dim = g.shape[0], g.shape[1], g.shape[2]
        x = -g
        x[:, :, np.arange(dim), np.arange(dim)] += self.betas[None, :, None]
        return positive_definite(x.reshape(b * m, dim, dim)).reshape(b, m).all(axis=1)

    def interval_in_range(self) -> CertifiedInterval:
        """The certified common-gain interval intersected with the action range."""
        lo, hi = self.gain_range
        iv = self.interval_common
        return CertifiedInterval(max(lo, iv.low), min(hi, iv.high))

    def _common_interval(self) -> CertifiedInterval:
        hi = self.gain_range[1]
        top = max(hi if np.isfinite(hi) else 1.0, float(self.centre.max()), 1e-6)
        grid = np.concatenate([[float(self.centre[self.free].mean())], np.linspace(0, top, 65)])
        inside = self.contains(grid[:, None])
        if not inside.any():
            return CertifiedInterval(np.inf, -np.inf)
        s0 = float(grid[np.argmax(inside)])
        far = max(2.0 * s0, top)
        while self.contains(np.array([[far]]))[0] and far < 1e9:
            far *= 2.0
        # Both ends at once: a[j] inside, b[j] outside (or the end of the search).
        a, b = np.array([s0, s0]), np.array([0.0, far])
        edge = self.contains(b[:, None])
        for _ in range(40):
            mid = 0.5 * (a + b)
            ok = self.contains(mid[:, None])
            a, b = np.where(ok, mid, a), np.where(ok, b, mid)
        ends = np.where(edge, b, a)
        return CertifiedInterval(ends[0], ends[1])

    # --------------------------------------------------------- projection
    def max_step(self, directions: np.ndarray, *, iterations: int = 16) -> np.ndarray:
        """Largest ``t in [0, 1]`` with ``c + t u`` in ``C`` per row ``u`` (bisection).

        ``Gram_m(c + t u) = G_0 + t G_1 + t^2 G_2`` (quadratic in the gains), with
        ``G_1 = (Gram(c + u) - Gram(c - u)) / 2`` and ``G_2 = (Gram(c + u) + Gram(c - u))
        / 2 - G_0``: two evaluations per row, then each bisection step is a sum
        and a batched Cholesky test of ``beta_m I - Gram_m``.
        """
        u = np.asarray(directions, dtype=np.float64)
        out = np.zeros(u.shape[0])
        g0 = self.maps.gram(self.centre[None])
        dim = g0.shape[-1]
        diag = np.arange(dim)
        for lo in range(0, u.shape[0], _ROWS):
            uc = u[lo : lo + _ROWS]
            b = uc.shape[0]
            plus = self.maps.gram(self.centre + uc)
            minus = self.maps.gram(self.centre - uc)
            g1 = 0.5 * (plus - minus)
            g2 = 0.5 * (plus + minus) - g0
            del plus, minus
            lo_t, hi_t = np.zeros(b), np.ones(b)
            for _ in range(iterations):
                mid = 0.5 * (lo_t + hi_t)
                m4 = mid[:, None, None, None]
                x = -(g0 + m4 * (g1 + m4 * g2))
                x[:, :, diag, diag] += self.betas[None, :, None]
                ok = positive_definite(x.reshape(-1, dim, dim)).reshape(b, -1).all(axis=1)
                lo_t, hi_t = np.where(ok, mid, lo_t), np.where(ok, hi_t, mid)
            out[lo : lo + _ROWS] = lo_t
        return out

    def project(self, gains: Any, *, iterations: int = 16) -> np.ndarray:
        """Project onto ``C`` (module docstring, "Projection"); rows inside are unchanged.

        Gains are first clipped to the action box; the leader's entry is kept as
        given (the env ignores it).
        """
        k = np.array(gains, dtype=np.float64)
        self._full(k)
        lo, hi = self.gain_range
        k = np.clip(k, lo, hi)
        if k.shape[1] == 1 and self.num_agents > 1:
            box = self.interval_in_range()
            return np.clip(k, box.low, box.high)
        inside = self.contains(k)
        if inside.all():
            return k
        rows = np.flatnonzero(~inside)
        u = k[rows] - self.centre
        u[:, ~self.free] = 0.0
        t = self.max_step(u, iterations=iterations)
        moved = self.centre + t[:, None] * u
        for shrink in (1.0 - 1e-6, 0.0):  # rounding at the boundary: step back, else the centre
            bad = ~self.contains(moved)
            if not bad.any():
                break
            moved[bad] = self.centre + shrink * t[bad, None] * u[bad]
        moved[:, ~self.free] = k[rows][:, ~self.free]
        k[rows] = moved
        return k

    def bound(self, intervals: int, v0: float = 1.0) -> float:
        """The certified ``E[X^T P X]`` after ``intervals`` intervals from ``V_0 = v0``
        (with a moving leader's input, the Minkowski bound of the module docstring)."""
        drift = getattr(self.maps, "drift_norm", 0.0) if self.weights is None else 0.0
        if not drift:
            return float(self.factor**intervals * v0)
        beta = float(self.betas[0])
        w = np.sqrt(v0)
        for _ in range(intervals * self.substeps):
            w = np.sqrt(beta) * w + drift
        return float(w * w)


def interval_factor(
    betas: np.ndarray,
    substeps: int,
    weights: np.ndarray | None,
    link_transition: np.ndarray | None,
) -> float:
    """``rho`` per interval (module docstring, "Guarantee")."""
    y = np.asarray(betas, dtype=np.float64) ** int(substeps)
    if weights is None:
        return float(y.max())
    if link_transition is None:
        return float(weights @ y)
    m = y.size.bit_length() - 1
    q = y.reshape((2,) * m)
    for ax in range(m):  # (Pi y)_m = sum_m' Pi(m, m') y_m', axis by axis
        q = np.moveaxis(np.tensordot(link_transition, q, axes=([1], [ax])), 0, ax)
    return float(q.max())


# ------------------------------------------------------------------- design
def open_problem_field(scenario: Scenario) -> str:
    """The one supported open-problem field of ``scenario``, else :class:`UnsupportedModel`."""
    on = [
        f
        for f in ("channel_law", "link_failure", "leader", "delay_steps")
        if getattr(scenario, f, None) not in (None, 0)
    ]
    if len(on) != 1:
        raise UnsupportedModel(
            f"scenario {scenario.name!r} sets the open-problem fields {on}: the certificate "
            "covers one model at a time (no exact second moments of the combination here)"
        )
    if on[0] not in SUPPORTED:
        raise UnsupportedModel(
            f"scenario {scenario.name!r} has {on[0]}={getattr(scenario, on[0])!r}, which the "
            f"open-problem certificate does not cover (it covers {', '.join(SUPPORTED)})"
        )
    return on[0]


def check_supported(scenario: Scenario) -> tuple[str, Any, Any]:
    """The field, network and bound noise of a scenario the certificate covers.

    Raises
    ------
    UnsupportedModel
        Naming the field and the reason (module docstring, "Where it refuses").
    """
    field = open_problem_field(scenario)
    net = scenario.build_network()
    noise = scenario.build_noise(net).bind(net, scenario.state_dim)
    if noise.kind != "scalar":
        raise UnsupportedModel(
            f"scenario {scenario.name!r} has {field} with noise={scenario.noise!r}: the "
            f"open-problem moment operators need scalar linear noise sigma_e x, found noise "
            f"kind {noise.kind!r}"
        )
    d = (net.num_agents - 1) * scenario.state_dim
    dim = d * (int(scenario.delay_steps) + 1 if field == "delay_steps" else 1)
    if dim > MAX_DIM:
        raise UnsupportedModel(
            f"scenario {scenario.name!r} has {field}: its moment dimension {dim} exceeds "
            f"MAX_DIM = {MAX_DIM} (the design solves a D^2 x D^2 Lyapunov equation)"
        )
    if field == "link_failure" and net.num_links > MAX_LINKS:
        raise UnsupportedModel(
            f"scenario {scenario.name!r} has link_failure on M = {net.num_links} links: the "
            f"certificate has one condition per link state (2^M modes), M <= MAX_LINKS = "
            f"{MAX_LINKS}"
        )
    return field, net, noise


def open_certificate(
    scenario: Scenario, *, anchors: Sequence[Any] = (), rate_fraction: float = 0.05
) -> OpenProblemCertificate:
    """The certificate of a leader, link-failure or delay scenario (module docstring).

    Raises
    ------
    UnsupportedModel
        Naming the field and the reason, where no certificate is built.
    NoCertifiedGain
        If the action range holds no anchor that a candidate ``P`` certifies.
    """
    if isinstance(rate_fraction, bool) or not (
        isinstance(rate_fraction, int | float) and 0 < rate_fraction < 1
    ):
        raise ValueError(f"rate_fraction must be in (0, 1), found {rate_fraction!r}")
    field, net, noise = check_supported(scenario)
    maps, free, upper, solve, weights, trans = build_maps(field, scenario, net, noise)
    lo, hi = scenario.gain_range
    from consensus_env.theory import k_star_sigma_bar

    top = min(hi, upper)
    common = [float(k_star_sigma_bar(net, noise, scenario.state_dim))]
    common += [f * top for f in (0.7, 0.5, 0.35, 0.2, 0.1, 0.05)]
    vecs = [np.full(net.num_agents, g) for g in common]
    for a in anchors:
        av = np.asarray(a, dtype=np.float64).reshape(-1)
        vecs.append(np.broadcast_to(av, (net.num_agents,)).copy() if av.size == 1 else av)
    ks, cands = _stable_anchors(vecs, lo, hi, free, solve, maps.dim, maps.h)
    kwargs = dict(
        substeps=scenario.substeps,
        interval=scenario.control_interval,
        gain_range=(lo, hi),
        free=free,
        weights=weights,
        link_transition=trans,
        field=field,
    )
    choice = _choose(maps, ks, [np.eye(maps.dim), *cands], kwargs) if ks.size else None
    if choice is None:
        raise NoCertifiedGain(
            f"scenario {scenario.name!r} ({field}): its action range [{lo:g}, {hi:g}] contains "
            "no gain the closed-loop certificate can certify (no anchor gain whose frozen "
            f"moment map is stable and certified; anchors tried {np.round(common, 4).tolist()})"
        )
    p, b_anchor, keep, centre = choice
    betas = _betas(b_anchor[keep], rate_fraction, kwargs)
    return OpenProblemCertificate(maps, p, betas, centre=centre, **kwargs)


def _stable_anchors(
    vecs: list[np.ndarray],
    lo: float,
    hi: float,
    free: np.ndarray,
    solve: Any,
    dim: int,
    h: float,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Anchors clipped to the box whose mode-averaged per-step map has a positive
    definite Lyapunov solution ``E Phi*(P) - P = -h I`` (``solve(k, q)``); with those
    solutions."""
    ks, cands = [], []
    q = h * np.eye(dim)
    for v in vecs:
        v = np.where(free, np.clip(v, lo, hi), lo)
        if np.all(v[free] == 0) or any(np.allclose(v, w) for w in ks):
            continue
        sol = solve(v, q)
        if sol is None:
            continue
        sol = 0.5 * (sol + sol.T)
        if np.all(np.isfinite(sol)) and positive_definite(sol[None])[0]:
            ks.append(v)
            cands.append(sol / np.linalg.norm(sol, 2))
    return np.array(ks), cands


def _factor(betas: np.ndarray, kw: dict) -> float:
    """:func:`interval_factor` with the certificate's keyword arguments ``kw``."""
    return interval_factor(betas, kw["substeps"], kw["weights"], kw["link_transition"])


def _choose(
    maps: Any, ks: np.ndarray, cands: list[np.ndarray], kw: dict
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The candidate ``P`` certifying most anchors (then the smallest ``rho``), the
    anchors' per-mode factors, the kept anchors and the centre."""
    best, best_score = None, (0, -np.inf)
    for p in cands:
        maps.whiten(np.linalg.cholesky(p))
        b = np.linalg.eigvalsh(maps.gram(ks))[..., -1]  # (A, modes)
        rho = np.array([_factor(r, kw) for r in b])
        ok = rho < 1
        if not ok.any():
            continue
        order = np.argsort(rho)
        keep = [order[0]]  # greedily add anchors while the joint factor stays < 1
        for j in order[1:]:
            if ok[j]:
                joint = b[[*keep, j]].max(axis=0)
                if _factor(joint, kw) < 1:
                    keep.append(j)
        score = (len(keep), -float(rho[order[0]]))
        if score > best_score:
            best_score, best = score, (p, b, np.array(keep), ks[order[0]])
    return best


def _betas(b: np.ndarray, rate_fraction: float, kw: dict) -> np.ndarray:
    """``max_a b_m(k_a) + eps`` with the rate at ``eps`` equal to ``rate_fraction`` times
    the rate at ``eps = 0`` (bisection; ``eps > 0`` keeps the anchors inside)."""
    base = b.max(axis=0)

    def rate(eps: float) -> float:
        f = _factor(base + eps, kw)
        return -np.log(f) if 0 < f < 1 else -np.inf

    target = rate_fraction * rate(0.0)
    lo_e, hi_e = 0.0, 1.0
    while rate(hi_e) > target:
        hi_e *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo_e + hi_e)
        lo_e, hi_e = (mid, hi_e) if rate(mid) >= target else (lo_e, mid)
    return base + lo_e
