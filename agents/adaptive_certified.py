r"""Adaptive k* that is never catastrophic: a certified start, confidence-weighted moves.

:class:`CertifiedAdaptiveKStar` knows the model and the scenario's nominal
``sigma_bar`` (what the paper's ``k*`` uses) but not the channels' ``sigma``.
It estimates ``sigma^2`` from the interval-averaged measurements over the
whole episode (:class:`~agents.adaptive.NoiseEstimator`: pooled increments,
a ratio estimator ``R`` with the linearised variance ``V``), and combines the
estimate with the nominal value by precision weighting,

.. math::

    \tilde\sigma^2 = \frac{\sigma_0^2 / v_0 + R / V}{1 / v_0 + 1 / V},\qquad
    v_0 = (\rho\,\sigma_0^2)^2,

with ``sigma_0 = sigma_bar`` and ``rho`` the prior's relative spread
(``prior_rel_sd``), so that the gain starts at ``k*(sigma_bar)`` -- the
conservative value -- and moves to ``k*`` at the estimate only as its standard
error ``sqrt(V)`` shrinks below the prior's.  ``V`` is floored at the
frozen-interval variance of the ratio, ``R^2 (2 + 2a^2 + a^4) / u`` (``a^2 =
R / D``, ``u`` the effective number of link-intervals, ``R`` clipped to
``[sigma_0^2 / 4, 4 sigma_0^2]``), since the linearised variance of a ratio of
a few noisy sums is too small exactly where the estimate is far off.  The gain
is the paper's rule at an upper confidence value,
``k = N / (2 (N-1) sigma_g^2)``, ``sigma_g^2 = sigma_tilde^2 + 2 sqrt(V_tilde)``
(``V_tilde = 1 / (1/v_0 + 1/V)``), capped at ``sigma_0^2`` where ``sigma_bar`` bounds
the model (no ``sigma_range``): the gain starts at ``k*(sigma_bar)`` and only
rises above it once the data show a smaller ``sigma`` with confidence.  One
pooled estimate for the network, or agent ``i``'s own links (``scope="local"``,
per-agent gains).

Safety: where the scenario's noise is known to the model (no ``sigma_range``)
every gain vector is projected onto the closed-loop certificate
:class:`~agents.certificate.ClosedLoopCertificate` of the nominal model
(a common Lyapunov function for every switching sequence), so the policy's
gains, however they move with the estimate, keep ``E[V]`` decaying.  Where
``sigma`` is redrawn per episode (``sigma_range``), a common gain is capped at
Theorem 3.2's ``N / ((N-1) sigma_u^2)`` with ``sigma_u^2 = sigma_tilde^2 + z
sqrt(V_tilde)`` an upper confidence value (``V_tilde`` the posterior variance
``1 / (1/v_0 + 1/V)``): Theorem 3.2's ``V = ||delta||^2`` certifies every
switching sequence of common gains below the bound when ``sigma <= sigma_u``,
which holds at the confidence level of ``z``, not surely.
"""

from __future__ import annotations

import numpy as np

from agents.adaptive import _TINY, _Adaptive, check_scope
from agents.base import StepContext
from agents.certificate import ClosedLoopCertificate
from consensus_env.scenario.spec import Scenario

__all__ = ["CertifiedAdaptiveKStar"]


class CertifiedAdaptiveKStar(_Adaptive):
    """``k*`` at a confidence-weighted estimate of ``sigma``, inside a certified set.

    Parameters
    ----------
    scenario : Scenario
        Fixed graph, scalar linear noise, independent channels.
    multi_agent : bool
        Per-agent env (actions ``(B, N, 1)``).
    scope : {"central", "local"}
        One pooled estimate and gain, or each agent's own links (per-agent env).
    prior_rel_sd : float
        ``rho > 0``: relative spread of the nominal ``sigma_bar^2`` as a prior.
    confidence_z : float
        ``z >= 0`` of the upper confidence value that caps the gain under an
        unknown ``sigma`` (``sigma_range`` scenarios).
    max_rise : float or None
        Gains may rise by at most this factor per step (fall at once).
    name : str, optional
        Display name.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        multi_agent: bool = False,
        scope: str = "central",
        prior_rel_sd: float = 0.5,
        confidence_z: float = 2.0,
        max_rise: float | None = 1.5,
        name: str = "",
    ) -> None:
        check_scope(scope, multi_agent)
        if isinstance(prior_rel_sd, bool) or not (
            isinstance(prior_rel_sd, int | float) and 0 < prior_rel_sd < np.inf
        ):
            raise ValueError(f"prior_rel_sd must be a finite number > 0, found {prior_rel_sd!r}")
        extra = [
            f"{f}={getattr(scenario, f)!r}"
            for f in ("delay_steps", "leader", "link_failure", "channel_law")
            if getattr(scenario, f, None) not in (None, 0)
        ]
        if extra:
            raise ValueError(
                "the certified adaptive k* rests on the closed-loop certificate of the undelayed, "
                f"leaderless SDE; scenario {scenario.name!r} has {', '.join(extra)}"
            )
        label = name or (
            "certified adaptive k* (local σ̂_i)"
            if scope == "local"
            else "certified adaptive k* (σ̂)"
        )
        super().__init__(
            scenario,
            multi_agent=multi_agent,
            name=label,
            confidence_z=confidence_z,
            max_rise=max_rise,
        )
        self.scope = scope
        #: The gain's ``sigma^2`` is ``sigma_tilde^2 + gain_z sqrt(V_tilde)`` (one-sided
        #: confidence: the gain rises above ``k*(sigma_bar)`` only when the data say so).
        self.gain_z = 2.0
        #: The variance floor's ``sigma^2`` is never below this fraction of ``sigma_0^2``.
        self.floor_fraction = 0.25
        net = self.network
        # The nominal sigma_bar that the paper's k* baseline uses (for sigma_range
        # scenarios the nominal sigma, not the range's top).
        self.sigma0_sq = (
            float(scenario.build_noise(net).bind(net, scenario.state_dim).sigma_bar) ** 2
        )
        self.one_sided = scenario.sigma_range is None
        self.prior_var = (float(prior_rel_sd) * self.sigma0_sq) ** 2
        self.certificate: ClosedLoopCertificate | None = None
        if scenario.sigma_range is None:
            self.certificate = ClosedLoopCertificate.for_scenario(
                scenario, per_agent=scope == "local"
            )
        n = scenario.num_agents
        self._small_gain = n / (n - 1.0)

    def _posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """``(sigma_tilde^2, V_tilde)``: per agent (B, N) or pooled (B, 1)."""
        est = self.estimator
        d_sum, dd_sum = est.sums["d"], est.sums["dd"]
        if self.scope == "local":
            point, upper = est.agent_sigma2(0.0), est.agent_sigma2(1.0)
            d_sum, dd_sum = d_sum @ est._incidence.T, dd_sum @ est._incidence.T
        else:
            point, upper = est.pooled_sigma2(0.0)[:, None], est.pooled_sigma2(1.0)[:, None]
            d_sum, dd_sum = d_sum.sum(axis=1, keepdims=True), dd_sum.sum(axis=1, keepdims=True)
        # The linearised variance of a ratio estimator is unreliable for few units;
        # floor it at the frozen-interval variance of the ratio (module docstring of
        # agents.adaptive: numerator relative variance 2, denominator 2 a^2 + a^4 with
        # a^2 = sigma^2 / D) over the effective number of units (Kish's
        # (sum d)^2 / sum d^2: the early intervals, where the state is large, dominate),
        # at sigma^2 = the estimate clipped to [sigma_0^2 / 4, 4 sigma_0^2] (a point
        # estimate far below sigma_0^2 must not make its own variance small).
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            ref = np.clip(point, self.floor_fraction * self.sigma0_sq, 4.0 * self.sigma0_sq)
            a2 = ref / self.scenario.control_interval
            units = d_sum**2 / dd_sum
            floor = ref**2 * (2.0 + 2.0 * a2 + a2**2) / units
            var = np.maximum((upper - point) ** 2, floor)
        # Undetermined estimates (no signal, or a standard error above the estimate):
        # the estimator returns its cap; they carry no information.
        known = np.isfinite(var) & (var > 0) & (upper < 1e6) & (units >= 2)
        prec = np.where(known, 1.0 / np.where(known, var, 1.0), 0.0)
        p0 = 1.0 / self.prior_var
        post = (self.sigma0_sq * p0 + np.where(known, point, 0.0) * prec) / (p0 + prec)
        return np.maximum(post, _TINY), 1.0 / (p0 + prec)

    def gains(self, ctx: StepContext) -> np.ndarray:
        self._observe(ctx)
        s2, var = self._posterior()
        # The gain's sigma^2: one posterior standard deviation above the mean (k* is
        # steeper below the optimum's sigma than above it, where gains grow).
        s2_gain = s2 + self.gain_z * np.sqrt(var)
        if self.one_sided:  # sigma_bar bounds the model's sigma: never below k*(sigma_bar)
            s2_gain = np.minimum(self.sigma0_sq, s2_gain)
        k = self._clip(self._kstar_factor / s2_gain)
        b = ctx.step.shape[0]
        if self.certificate is not None:
            k = self.certificate.project(k.reshape(b, -1))
        else:
            upper = s2 + self.confidence_z * np.sqrt(var)
            k = np.minimum(k, self._small_gain / upper)
        k = self._limit(k if self.multi_agent else k[:, 0], ctx)
        if self.certificate is not None:  # the rise limit may leave the set's lower end
            k = self.certificate.project(np.asarray(k).reshape(b, -1))
            k = k if self.multi_agent else k[:, 0]
        return k
