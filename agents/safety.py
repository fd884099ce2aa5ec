"""A safety layer: gains projected onto a certified mean-square-stable set.

:class:`SafetyLayer` wraps any gain policy (a trained RL model, a baseline)
and, at every step, replaces the gain vector ``k`` it chose by the largest
``alpha k`` (``alpha in (0, 1]``) whose *constant-gain* closed loop is m.s.
stable, shrunk by ``margin``:

* **exact** (fixed graph, linear noise, the scenario's ``sigma``): the moment
  engine's verdict :meth:`~consensus_env.moments.MomentEngine.stability` --
  the spectral abscissa of the generator of ``P = E[delta delta^T]`` is
  negative -- for ``K_i = alpha k_i I_n``; ``alpha`` by bisection along the
  ray (the stable set contains a neighbourhood of the small gains, and the
  ray is scanned from ``alpha = 1`` downward).  For a common gain this is
  Corollary 4.1's interval ``0 < k < k_c`` exactly.
* **small gain** (fallback when ``(N n)^2`` exceeds ``exact_limit``, or when
  ``sigma`` is unknown): agent ``i``'s gain is capped at
  ``margin N / ((N-1) sigma_i^2)`` with ``sigma_i`` the largest intensity of
  its channels -- Theorem 3.2's bound ``N / ((N-1) sigma_bar^2)`` applied
  agent by agent.  For a common gain it is Theorem 3.2 (sufficient); for
  unequal per-agent gains it is a heuristic, not a certificate.
* **estimated** ``sigma`` (``sigma="estimate"``, e.g. ``unknown_sigma``): the
  small-gain cap at the upper confidence value of the online estimate
  (:class:`~agents.adaptive.NoiseEstimator`, pooled for a central policy,
  per agent for a per-agent one).

What is certified is the constant-gain closed loop at each step's gains
(frozen-gain stability); a sequence of individually stable gains need not be
m.s. stable as a switched system, so the layer bounds the tail but does not
prove a bound on it.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from agents.adaptive import NoiseEstimator
from agents.base import Policy, StepContext
from consensus_env.moments import MomentEngine, ms_gain_threshold
from consensus_env.scenarios import Scenario

__all__ = ["SafetyLayer"]

_TINY = 1e-300
#: Most per-agent stability verdicts kept (least recently used are evicted).
_CACHE_SIZE = 200_000


class SafetyLayer(Policy):
    """Wrap ``inner`` and project its gains onto a certified m.s.-stable set.

    Parameters
    ----------
    inner : Policy
        Any policy whose actions map to gains (``Scenario.gain_from_action``).
    scenario : Scenario
        The task (gain mapping, graph, noise model).
    multi_agent : bool
        Per-agent actions ``(B, N, 1)`` (else central ``(B, 1)``).
    sigma : {"model", "estimate"}
        Use the scenario's noise (exact test where it fits) or the online
        estimate (small-gain cap at its upper confidence value).  Default:
        ``"estimate"`` for scenarios that redraw ``sigma``, else ``"model"``.
    margin : float
        Factor in ``(0, 1]`` applied to the largest stable ``alpha`` (and to
        the small-gain caps).
    exact_limit : int
        Largest ``(N n)^2`` for the exact test.
    name : str, optional
        Default ``"<inner name> + safety layer"``.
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
        name: str = "",
    ) -> None:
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
        if scenario.resample_graph:
            raise ValueError(
                f"scenario {scenario.name!r} redraws its graph; the safety layer needs one graph"
            )
        # Its certificate is the undelayed, leaderless SDE's (Theorem 3.x / the moment
        # engine); a delay or a leader changes the stable set (delay_ring10: k* is
        # stable without the delay and unstable with it), as do link failures under
        # per-link noise (homogeneous noise keeps the threshold: link_failure.py).
        unmodelled = [
            f"{f}={getattr(scenario, f)!r}"
            for f in ("delay_steps", "leader")
            if getattr(scenario, f, None) not in (None, 0)
        ]
        if getattr(scenario, "link_failure", None) is not None and scenario.noise != "homogeneous":
            unmodelled.append(f"link_failure with noise={scenario.noise!r}")
        if unmodelled:
            raise ValueError(
                f"the safety layer certifies the undelayed, leaderless model; scenario "
                f"{scenario.name!r} has {', '.join(unmodelled)}, whose stable set it does not know"
            )
        if scenario.action_mode in ("matrix", "control"):
            raise ValueError(
                "the safety layer projects scalar gains; found action_mode="
                f"{scenario.action_mode!r}"
            )
        self.inner = inner
        self.scenario = scenario
        self.multi_agent = bool(multi_agent)
        self.sigma_mode = sigma
        self.margin = float(margin)
        self.name = name or f"{inner.name} + safety layer"
        self.oracle = inner.oracle
        #: Forwarded so that the evaluation builds the observation the inner policy needs.
        self.observation_options = getattr(inner, "observation_options", None)
        net = scenario.build_network()
        self.network = net
        n_agents, n = net.num_agents, scenario.state_dim
        self._factor = n_agents / (n_agents - 1)
        self.engine: MomentEngine | None = None
        self._cap: np.ndarray | None = None
        if sigma == "model":
            bound = scenario.build_noise(net).bind(net, n)
            if bound.is_linear and (n_agents * n) ** 2 <= exact_limit:
                self.engine = MomentEngine(net, bound, n)
            else:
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
            self.estimator = None
        else:
            self.estimator = NoiseEstimator(net, scenario.control_interval)
        self._applied: np.ndarray | None = None
        self._cache: OrderedDict[bytes, bool] = OrderedDict()
        self._k_c: float | None = None
        #: Fraction of (episode, step) gain vectors the layer changed, since reset.
        self.interventions = 0
        self.decisions = 0

    # ------------------------------------------------------------- policy
    def reset(self, num_envs: int) -> None:
        self.inner.reset(num_envs)
        if self.estimator is not None:
            self.estimator.reset(num_envs)
        self._applied = None
        self.interventions = self.decisions = 0

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        action = np.asarray(self.inner.act(obs, ctx), dtype=np.float64)
        sc = self.scenario
        b = ctx.step.shape[0]
        k = sc.gain_from_action(np.clip(action, -1.0, 1.0)).reshape(b, -1)
        safe = self.project(k, ctx)
        self._applied = safe
        self.decisions += b
        self.interventions += int(np.any(safe < k - 1e-12, axis=1).sum())
        out = sc.action_from_gain(safe).reshape(action.shape)
        return out.astype(np.float32)

    # --------------------------------------------------------- projection
    def project(self, gains: np.ndarray, ctx: StepContext | None = None) -> np.ndarray:
        """Safe gains for a batch of gain vectors, shape (B, N) or (B, 1)."""
        k = np.array(gains, dtype=np.float64)
        if self.estimator is not None:
            return self._project_estimate(k, ctx)
        if self.engine is None:
            cap = self._cap if k.shape[1] > 1 else np.array([self._cap.min()])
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
