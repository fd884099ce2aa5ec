"""A safety layer: gains projected onto a set certified for the closed loop.

:class:`SafetyLayer` wraps any gain policy (a trained RL model, a baseline)
and, at every step, replaces the gain vector ``k`` it chose by a gain in a
set whose *every switching sequence* is mean-square stable, when the model
allows it, and by a labelled heuristic cap otherwise.  ``mode`` says which:

* ``"certificate"`` (fixed graph, linear noise, the scenario's ``sigma``,
  ``(N n)^2 <= exact_limit``; the default there): the closed-loop certificate
  of :mod:`agents.certificate`.  A common quadratic Lyapunov function
  ``V = E[delta_bar^T P delta_bar]`` with ``L*_k(P) + h A(k)^T P A(k) <= -alpha P``
  certifies a convex set ``C_alpha(P)`` of per-agent gain vectors; any policy
  whose gains stay in it, switching every step on any observation, has
  ``E[V]`` decaying at rate ``>= alpha`` on the Euler-Maruyama chain the envs
  run (step ``h = dt``) and on the SDE.  Per-agent gains are moved along the
  ray to the certified centre, common gains clipped to the certified interval
  (:meth:`~agents.certificate.ClosedLoopCertificate.project`); gains already in
  the set are left exactly as the inner policy chose them.  A scenario whose
  action range holds no certified gain is refused
  (:class:`~agents.certificate.NoCertifiedGain`, naming the range and the
  certified interval), never played clipped.
  A scenario with one open-problem field (a ``leader``, ``link_failure``,
  ``delay_steps``) gets the certificate of :mod:`agents.certificate_open`
  instead: the same construction on that model's exact one-step moment map
  (the follower disagreement, the link modes, the delayed history), with
  the guarantee stated there.  Other fields (``channel_law``, several at
  once, non-scalar noise under them) are refused with the field and the reason.
* ``"frozen"`` (opt in): the largest ``alpha k`` whose *constant-gain* closed
  loop is m.s. stable (moment engine verdict, bisection on ``alpha``), shrunk
  by ``margin``; for a common gain Corollary 4.1's ``(0, k_c)``.  Frozen-gain
  stability only: a sequence of individually stable gains need not be m.s.
  stable as a switched system, so this mode is not a certificate of the
  closed loop, and its rows are named "frozen-gain cap".
* ``"small_gain"`` (nonlinear noise, ``(N n)^2 > exact_limit``, or random link
  failures under homogeneous noise beyond the link-mode certificate): agent
  ``i``'s gain is capped at ``margin N / ((N-1) sigma_i^2)``,
  ``sigma_i`` the largest intensity of its channels -- Theorem 3.2's bound
  applied agent by agent.  A common gain is capped at
  ``margin 2 / (2 sigma_bar^2 (N-1)/N + h l_N)`` (``l_N <= 2 max degree``,
  the Gershgorin bound used): Theorem 3.2's function ``V = ||delta||^2`` on the Euler-Maruyama
  chain at step ``h`` (``h = 0``: Theorem 3.2's bound); ``V`` does not depend on
  the gain or on which links are up, so switched common gains below the cap
  are certified too.  For unequal per-agent gains it is a heuristic, and such
  rows are named so.
* ``"estimate"`` (``sigma="estimate"``, e.g. ``unknown_sigma``): the small-gain
  cap at the upper confidence value of the online estimate
  (:class:`~agents.adaptive.NoiseEstimator`, pooled for a central policy, per
  agent for a per-agent one): a heuristic, named so.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import numpy as np

from agents.adaptive import NoiseEstimator
from agents.base import AgentGains, ConstantGain, Policy, StepContext
from agents.certificate import ClosedLoopCertificate, NoCertifiedGain
from agents.certificate_open import (
    OpenProblemCertificate,
    UnsupportedModel,
    check_supported,
    open_certificate,
    open_problem_field,
)
from consensus_env.constants import DENSE_MOMENT_LIMIT
from consensus_env.envs.action_gain import action_from_gain, gain_from_action
from consensus_env.exact.dense import MomentEngine, ms_gain_threshold
from consensus_env.model.noise import BoundNoise
from consensus_env.scenario.spec import Scenario

__all__ = ["SafetyLayer"]

_TINY = 1e-300
#: Most per-agent stability verdicts kept (least recently used are evicted).
_CACHE_SIZE = 200_000


class SafetyLayer(Policy):
    """Wrap ``inner`` and project its gains onto a closed-loop certified set (module docstring).

    Parameters
    ----------
    inner : Policy
        Any policy whose actions map to gains (:mod:`consensus_env.envs.action_gain`).
    scenario : Scenario
        The task (gain mapping, graph, noise model).
    multi_agent : bool
        Per-agent actions ``(B, N, 1)`` (else central ``(B, 1)``).
    sigma : {"model", "estimate"}
        Use the scenario's noise (exact test where it fits) or the online
        estimate (small-gain cap at its upper confidence value).  Default:
        ``"estimate"`` for scenarios that redraw ``sigma``, else ``"model"``.
    margin : float
        Factor in ``(0, 1]`` applied to the largest stable ``alpha`` of the
        ``"frozen"`` mode and to the small-gain caps.
    exact_limit : int
        Largest ``(N n)^2`` for the certificate (and the frozen-gain test);
        at most :data:`~consensus_env.constants.DENSE_MOMENT_LIMIT` is used.
    exact : {"certificate", "frozen"}
        What to use where the exact moments apply (module docstring).
    rate_fraction : float
        The certificate's ``alpha`` as a fraction of its anchors' certified
        rate (:meth:`~agents.certificate.ClosedLoopCertificate.for_scenario`).
    anchors : sequence of float or array_like (N,)
        Further gains the certified set ``C_alpha(P)`` is built to contain
        (``"certificate"`` mode), besides ``k*``, the rate-optimal common gain,
        the paper's rule per agent and the inner policy's own constant gains:
        e.g. the exact per-agent optimum, so that a learned policy near it is
        not projected toward a common gain.  Unstable ones are dropped
        (:func:`~agents.certificate_design.design_certificate`).
    name : str, optional
        Default ``"<inner name> + safety layer"`` for the certificate, and a
        name that says what the layer is in the other modes.

    Attributes
    ----------
    mode : str
        ``"certificate"``, ``"frozen"``, ``"small_gain"`` or ``"estimate"``.
    certified : bool
        Whether every switching sequence of the played gains is certified
        m.s. stable (the certificate; the small-gain cap of a common gain).
    certificate : ClosedLoopCertificate or None
        The certified set in ``"certificate"`` mode.

    Raises
    ------
    NoCertifiedGain
        If the scenario's action range contains no gain the mode can certify
        (e.g. ``ring10`` with gains on ``[6, 10]``: every one is unstable).
    """

    def __init__(
        self,
        inner: Policy,
        scenario: Scenario,
        *,
        multi_agent: bool = False,
        sigma: str | None = None,
        margin: float = 0.9,
        exact_limit: int = 400,
        exact: str = "certificate",
        rate_fraction: float = 0.05,
        anchors: Sequence[Any] = (),
        name: str = "",
    ) -> None:
        sigma = _check_arguments(inner, scenario, multi_agent, sigma, margin, exact_limit, exact)
        if isinstance(anchors, str | bytes) or not isinstance(anchors, Sequence | np.ndarray):
            raise TypeError(f"anchors must be a sequence of gains, found {anchors!r}")
        self.inner = inner
        self.scenario = scenario
        self.multi_agent = bool(multi_agent)
        self.sigma_mode = sigma
        self.margin = float(margin)
        self.oracle = inner.oracle
        #: Forwarded so that the evaluation builds the observation the inner policy needs.
        self.observation_options = getattr(inner, "observation_options", None)
        net = scenario.build_network()
        self.network = net
        n_agents, n = net.num_agents, scenario.state_dim
        self._factor = n_agents / (n_agents - 1)
        self.engine: MomentEngine | None = None
        self._k_c: float | None = None
        self.certificate: ClosedLoopCertificate | OpenProblemCertificate | None = None
        self._cap: np.ndarray | None = None
        self.estimator: NoiseEstimator | None = None
        per_agent = self.multi_agent or scenario.action_mode == "gain"
        open_field = _open_field(scenario)
        if sigma == "model":
            bound = scenario.build_noise(net).bind(net, n)
            dense = (n_agents * n) ** 2 <= min(exact_limit, DENSE_MOMENT_LIMIT)
            if open_field is not None:
                self.mode = self._open_mode(open_field, dense, exact, bound)
            elif bound.is_linear and dense:
                self.engine = MomentEngine(net, bound, n)
                self.mode = exact
            else:
                self.mode = "small_gain"
            if self.mode == "small_gain":
                self._set_small_gain_caps(bound)
        else:
            self.mode = "estimate"
            self.estimator = NoiseEstimator(net, scenario.control_interval)
        if self.mode == "certificate":
            self._certify(inner, per_agent, rate_fraction, open_field, anchors)
        elif self.mode == "frozen":
            self._check_frozen()
        self.certified = self.mode == "certificate" or (
            self.mode == "small_gain" and not per_agent
        )
        self.name = name or f"{inner.name} + {_label(self.mode, per_agent)}"
        self._applied: np.ndarray | None = None
        self._cache: OrderedDict[bytes, bool] = OrderedDict()
        #: Fraction of (episode, step) gain vectors the layer changed, since reset.
        self.interventions = 0
        self.decisions = 0

    def _set_small_gain_caps(self, bound: BoundNoise) -> None:
        """Theorem 3.2's caps: per agent ``margin N / ((N-1) sigma_i^2)``, and for a
        common gain the Euler-Maruyama chain's (module docstring)."""
        net, sc, margin = self.network, self.scenario, self.margin
        n_agents = net.num_agents
        lo, hi = sc.gain_range
        # Largest channel intensity of each agent (Theorem 3.2's sigma_bar, per agent).
        if bound.kind == "scalar":
            per = bound.sigma
        elif bound.kind == "matrix":
            per = np.linalg.norm(bound.matrices, ord=2, axis=(1, 2))
        else:
            per = np.full(net.num_channels, bound.sigma_bar)
        sig_i = np.zeros(n_agents)
        np.maximum.at(sig_i, net.receivers, per)
        self._cap = margin * self._factor / np.maximum(sig_i**2, _TINY)
        # A common gain: V = ||delta||^2 on the Euler-Maruyama chain at step h,
        # L*_k(I) + h A^T A <= -2k Lam + 2k^2 sb^2 (N-1)/N Lam + h k^2 Lam^2, is <= 0
        # on every subgraph if k (2 sb^2 (N-1)/N + h l_N) <= 2 (l_N: largest
        # Laplacian eigenvalue; Theorem 3.2's bound N / ((N-1) sb^2) at h = 0).
        deg = np.bincount(net.receivers, weights=net.weights, minlength=n_agents)
        l_max = 2.0 * float(deg.max())  # >= l_N (Gershgorin), so the cap is safe
        sb2 = float(np.max(sig_i**2))
        self._common_cap = margin * 2.0 / (2.0 * sb2 / self._factor + sc.dt * l_max)
        if self._cap.min() < lo:
            raise NoCertifiedGain(
                f"scenario {sc.name!r}: its action range [{lo:g}, {hi:g}] lies "
                f"above the small-gain cap {self._cap.min():.6g} (Theorem 3.2 with "
                f"margin {margin:g}); the layer would play clipped, unstable gains"
            )

    def _open_mode(self, field: str, dense: bool, exact: str, bound: BoundNoise) -> str:
        """``"certificate"`` for a supported open-problem model, ``"small_gain"`` for link
        failures under homogeneous noise where it does not fit, else a refusal."""
        sc = self.scenario
        try:
            check_supported(sc)
            if not dense:
                raise UnsupportedModel(
                    f"scenario {sc.name!r} has {field}: (N n)^2 exceeds exact_limit"
                )
            if exact == "frozen":
                raise UnsupportedModel(
                    f"scenario {sc.name!r} has {field}: exact='frozen' tests the undelayed, "
                    "leaderless SDE's frozen gains, not this model's"
                )
            return "certificate"
        except UnsupportedModel as exc:
            if field == "link_failure" and sc.noise == "homogeneous" and bound.is_linear:
                return "small_gain"  # V = ||delta||^2 holds on every subgraph
            raise ValueError(f"the safety layer cannot certify this scenario: {exc}") from None

    def _certify(
        self,
        inner: Policy,
        per_agent: bool,
        rate_fraction: float,
        field: str | None,
        extra: Sequence[Any],
    ) -> None:
        """The closed-loop certificate, anchored at the inner policy's constant gains
        and at the gains ``extra``."""
        sc = self.scenario
        lo, hi = sc.gain_range
        anchors: list = []
        if isinstance(inner, ConstantGain):
            anchors.append(inner.gain)
        elif isinstance(inner, AgentGains):
            anchors.append(inner.values)
        anchors.extend(extra)
        if field is not None:
            try:
                self.certificate = open_certificate(
                    sc, anchors=anchors, rate_fraction=rate_fraction
                )
            except UnsupportedModel as exc:
                raise ValueError(f"the safety layer cannot certify this scenario: {exc}") from None
        else:
            self.certificate = ClosedLoopCertificate.for_scenario(
                sc,
                anchors=anchors,
                per_agent=per_agent,
                rate_fraction=rate_fraction,
                engine=self.engine,
            )
        box = self.certificate.interval_in_range()
        if not per_agent and box.low > box.high:
            raise NoCertifiedGain(
                f"scenario {sc.name!r}: its action range [{lo:g}, {hi:g}] contains no "
                f"certified common gain (certified interval {self.certificate.interval})"
            )

    def _check_frozen(self) -> None:
        """Refuse an action range above the exact frozen-gain interval ``(0, margin k_c)``."""
        sc = self.scenario
        lo, hi = sc.gain_range
        k_c = self.common_threshold
        if self.margin * k_c < lo:
            raise NoCertifiedGain(
                f"scenario {sc.name!r}: its action range [{lo:g}, {hi:g}] contains no "
                f"m.s.-stable common gain (stable interval (0, {k_c:.6g}), margin "
                f"{self.margin:g})"
            )

    # ------------------------------------------------------------- policy
    def reset(self, num_envs: int) -> None:
        self.inner.reset(num_envs)
        if self.estimator is not None:
            self.estimator.reset(num_envs)
        self._applied = None
        self.interventions = self.decisions = 0

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        action = np.asarray(self.inner.act(obs, ctx))
        sc = self.scenario
        b = ctx.step.shape[0]
        k = gain_from_action(sc, np.clip(action.astype(np.float64), -1.0, 1.0)).reshape(b, -1)
        safe = self.project(k, ctx)
        self._applied = safe
        changed = np.any(safe != k, axis=1)
        self.decisions += b
        self.interventions += int(changed.sum())
        out = action_from_gain(sc, safe).reshape(action.shape).astype(np.float32)
        # Rows the layer left alone play the inner policy's own action, bit for bit.
        keep = ~changed.reshape((b,) + (1,) * (action.ndim - 1))
        return np.where(keep, action.astype(np.float32), out)

    # --------------------------------------------------------- projection
    def project(self, gains: np.ndarray, ctx: StepContext | None = None) -> np.ndarray:
        """Safe gains for a batch of gain vectors, shape (B, N) or (B, 1)."""
        k = np.array(gains, dtype=np.float64)
        if self.estimator is not None:
            return self._project_estimate(k, ctx)
        if self.certificate is not None:
            return self.certificate.project(k)
        if self.engine is None:
            cap = self._cap if k.shape[1] > 1 else np.array([self._common_cap])
            return np.minimum(k, cap)
        if k.shape[1] == 1:
            # A common gain: the stable set is the interval (0, k_c) (Corollary 4.1's,
            # computed exactly once per layer), so the projection is a closed form.
            k_c = self.common_threshold
            return np.where(k < k_c, k, self.margin * k_c)
        out = k.copy()
        for row in range(k.shape[0]):
            out[row] = self._alpha(k[row]) * k[row]
        return out

    @property
    def common_threshold(self) -> float:
        """Exact upper end ``k_c`` of the m.s.-stable common gains ``(0, k_c)``."""
        if self._k_c is None:
            eng = self.engine
            self._k_c = ms_gain_threshold(self.network, eng.noise, state_dim=eng.n)
        return self._k_c

    def _stable(self, k: np.ndarray) -> bool:
        """Exact m.s. verdict for the constant per-agent gains ``k`` (LRU-cached)."""
        key = np.round(k, 12).tobytes()
        cache = self._cache
        verdict = cache.get(key)
        if verdict is None:
            eng = self.engine
            verdict = bool(eng.stability(eng.gains(k)).stable)
            cache[key] = verdict
            if len(cache) > _CACHE_SIZE:
                cache.popitem(last=False)
        else:
            cache.move_to_end(key)
        return verdict

    def _alpha(self, k: np.ndarray) -> float:
        """1 if ``k`` is m.s. stable, else ``margin`` times the largest stable ``alpha < 1``."""
        if self._stable(k):
            return 1.0
        return self.margin * self._bisect(k, 1.0)

    def _bisect(self, k: np.ndarray, hi: float) -> float:
        # Find a stable alpha from above (halving), then bisect on [lo, hi].
        a = hi
        while not self._stable(a * k):
            hi, a = a, a / 2
            if a < 1e-6:
                return 1e-6
        lo = a
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self._stable(mid * k) else (lo, mid)
            if hi - lo < 1e-4 * hi:
                break
        return lo

    def _project_estimate(self, k: np.ndarray, ctx: StepContext | None) -> np.ndarray:
        if ctx is None or ctx.measurements is None:
            raise ValueError(
                "sigma='estimate' needs StepContext.measurements (the evaluation runners supply "
                "them)"
            )
        est = self.estimator
        b = k.shape[0]
        if est.batch != b:
            est.reset(b)
        if self._applied is None or self._applied.shape[0] != b:
            self._applied = np.zeros_like(k)
        applied = np.where((np.asarray(ctx.step) == 0)[:, None], 0.0, self._applied)
        est.update(ctx.measurements, applied)
        if k.shape[1] > 1:
            s2 = est.agent_sigma2(z=2.0)
        else:
            s2 = est.pooled_sigma2(z=2.0)[:, None]
        cap = self.margin * self._factor / np.maximum(s2, _TINY)
        lo = self.scenario.gain_range[0]
        return np.maximum(np.minimum(k, cap), lo)


def _label(mode: str, per_agent: bool) -> str:
    """What the layer is in ``mode``: the suffix of its default name."""
    labels = {
        "certificate": "safety layer",
        "frozen": "frozen-gain cap (not a closed-loop certificate)",
        "small_gain": "small-gain cap" if not per_agent else "small-gain cap (heuristic)",
        "estimate": "σ̂ small-gain cap (heuristic)",
    }
    return labels[mode]


def _check_arguments(
    inner: Any,
    scenario: Any,
    multi_agent: bool,
    sigma: str | None,
    margin: Any,
    exact_limit: Any,
    exact: str,
) -> str:
    """Check the arguments of :class:`SafetyLayer`; return ``sigma`` with its default.

    Raises
    ------
    TypeError
        ``inner`` not a Policy, ``scenario`` not a Scenario.
    ValueError
        A bad option, or a scenario whose stable set the layer does not know
        (a redrawn graph, a channel law, several open-problem fields, matrix or
        control actions).
    """
    if not isinstance(inner, Policy):
        raise TypeError(f"inner must be a Policy, found {type(inner).__name__}")
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, found {type(scenario).__name__}")
    if isinstance(margin, bool) or not (isinstance(margin, int | float) and 0 < margin <= 1):
        raise ValueError(f"margin must be in (0, 1], found {margin!r}")
    if isinstance(exact_limit, bool) or not isinstance(exact_limit, int) or exact_limit < 0:
        raise ValueError(f"exact_limit must be an integer >= 0, found {exact_limit!r}")
    if getattr(inner, "multi_agent", multi_agent) != multi_agent:
        raise ValueError(
            f"inner policy {inner.name!r} has multi_agent={inner.multi_agent}, the safety "
            f"layer multi_agent={multi_agent}: both must act on the same env"
        )
    if sigma is None:
        sigma = "estimate" if scenario.sigma_range is not None else "model"
    if sigma not in ("model", "estimate"):
        raise ValueError(f"sigma must be 'model' or 'estimate', found {sigma!r}")
    if exact not in ("certificate", "frozen"):
        raise ValueError(f"exact must be 'certificate' or 'frozen', found {exact!r}")
    if scenario.resample_graph:
        raise ValueError(
            f"scenario {scenario.name!r} redraws its graph; the safety layer needs one graph"
        )
    # The open-problem fields: one supported model at a time (agents.certificate_open);
    # refused here with the field and the reason when the certificate has none.
    _open_field(scenario)
    if scenario.action_mode in ("matrix", "control"):
        raise ValueError(
            f"the safety layer projects scalar gains; found action_mode={scenario.action_mode!r}"
        )
    return sigma


def _open_field(scenario: Scenario) -> str | None:
    """The scenario's one supported open-problem field, ``None`` if it has none.

    Raises
    ------
    ValueError
        Naming the field and the reason for a model without a certificate.
    """
    if not any(
        getattr(scenario, f, None) not in (None, 0)
        for f in ("channel_law", "link_failure", "leader", "delay_steps")
    ):
        return None
    try:
        return open_problem_field(scenario)
    except UnsupportedModel as exc:
        raise ValueError(f"the safety layer cannot certify this scenario: {exc}") from None
