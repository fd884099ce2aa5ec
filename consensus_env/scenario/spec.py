"""Scenario configuration: one dataclass that drives every environment.

A :class:`Scenario` fixes the graph, the noise model, the state dimension,
the episode timing, the initial-state distribution, the gain range and its
mapping from actions, the reward settings and optional per-episode
randomisation.  The Gymnasium env, its vector twin, the PettingZoo env and
the evaluation harness all read the same object, and all of them turn their
``scenario`` argument into one with :func:`resolve_scenario` (a preset name,
a YAML/JSON file, any mapping or a Scenario; a fresh object every call).
Every unknown key and bad value is rejected with a message that says what
was expected and what was found.

Presets (:data:`PRESETS`):

``ring10``
    Ring of 10 agents, homogeneous ``sigma = 0.5``, independent channels --
    the paper's own setting (Corollary 4.1); the default.
``hetero_ring10``
    Ring of 10 where the two links of agent 0 are much noisier
    (``sigma = 1.2``) than the rest (``sigma = 0.3``): per-agent gains pay.
    Gains on ``[0.05, 8]`` with the log mapping (the quiet links tolerate
    gains far above k* at ``sigma_bar``).
``hetero_star8``
    Star of 8 agents with heterogeneous leaf links (``sigma`` from 0.2 to 1.0),
    gains as in ``hetero_ring10``.
``unknown_sigma``
    Ring of 10 with ``sigma`` redrawn each episode from ``U[0.2, 1.0]``
    (nominal 0.5; k* ranges from 1.1 to 13.9): the gain must adapt to noise
    it does not know.  Log gain mapping on ``[0.1, 16]``, ``log`` reward.
``fading_ring10``, ``link_failure_ring10``, ``delay_ring10``, ``leader_ring10``
    The paper's open problems on the ring of 10 (:mod:`consensus_env.open_problems`):
    discrete-time Bernoulli fading (reception probability 0.7, one protocol
    step per env step, gain ``k = eps p`` on ``[0, 0.6]``); links up with
    probability 0.7 per control interval (i.i.d.); a measurement delay of 4
    integrator steps (``h = 0.05``, gains on ``[0, 3]``: the delay makes
    ``k* = 2.22`` m.s. unstable, the exact limit is 1.43); agent 0 a leader
    moving at 0.2 that the others track.
``speed_vs_error``
    Ring of 10, ``sigma = 0.5``, reward weighting disagreement against the
    drift of the network average (the consensus-value error).  The exact
    optimal open-loop schedule *increases* the gain over time: the noise is
    proportional to the relative state, so the average drifts most while the
    disagreement is large, and a small early gain protects it.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from consensus_env.constants import NAMED_TOPOLOGY_MAX_AGENTS
from consensus_env.errors import UnexpectedKeywordError, unexpected_keyword_text
from consensus_env.model.network import TOPOLOGIES, Network, check_topology_params, make_network
from consensus_env.model.noise import (
    COUPLINGS,
    ChannelNoise,
    HomogeneousNoise,
    MatrixNoise,
    NoiseModel,
    log_quantizer,
)
from consensus_env.safe_yaml import load_yaml_unique
from consensus_env.scenario.checks import (
    MAX_EPISODE_STEPS,
    SCALE_LIMIT,
    choice,
    fail,
    integer,
    number,
    sigma_value,
    unique_pairs,
)
from consensus_env.scenario.open_problem_fields import check_open_problem_fields

__all__ = [
    "PRESETS",
    "SCENARIO_FIELDS",
    "SCENARIO_FILE_SUFFIXES",
    "Scenario",
    "check_fields",
    "get_scenario",
    "resolve_scenario",
]

NOISE_KINDS = ("homogeneous", "channel", "matrix", "log_quantizer")
INIT_KINDS = ("normal", "uniform", "fixed")
GAIN_MAPPINGS = ("linear", "log")
REWARD_MODES = ("ms", "log")
OBSERVATION_MODES = ("features", "measurements")
ACTION_MODES = ("scalar", "matrix", "gain", "control")
# Random families whose draws keep the number of links (so batched episodes
# with redrawn graphs keep one channel count).
RANDOM_TOPOLOGIES = ("watts_strogatz", "random_regular")


@dataclass(frozen=True)
class Scenario:
    """Configuration of a consensus-gain-tuning task.

    Parameters
    ----------
    name : str
        Label used in logs and results.
    graph : str
        Topology name from :data:`consensus_env.model.network.TOPOLOGIES`, or
        ``"adjacency"`` with ``adjacency`` given.
    graph_params : dict
        Parameters of the topology (e.g. ``{"num_agents": 10}``).
    adjacency : list of lists, optional
        Explicit 0-1 (or weighted) adjacency when ``graph == "adjacency"``.
    resample_graph : bool
        Redraw a random topology (``watts_strogatz`` or ``random_regular``,
        families with a fixed number of links) at every episode from the
        environment's RNG.
    noise : {"homogeneous", "channel", "matrix", "log_quantizer"}
        Intensity model: ``sigma x``; ``sigma_ji x`` with ``sigma`` the
        default and ``sigma_links`` overrides; ``Sigma x`` with
        ``sigma_matrix`` (n x n); the log quantiser of Remark 2.1 with
        density ``quantizer_rho``.
    sigma : float
        Homogeneous (or default per-channel) noise coefficient.
    sigma_links : list of [i, j, sigma]
        Per-link overrides (both channels of the link) for ``noise="channel"``.
    sigma_matrix : list of lists, optional
        ``Sigma`` shared by every channel for ``noise="matrix"``.
    quantizer_rho : float
        Quantiser density for ``noise="log_quantizer"``.
    coupling : {"independent", "symmetric"}
        Brownian coupling (Assumption 2.2 or 4.1).
    sigma_range : [low, high], optional
        Redraw the homogeneous ``sigma`` uniformly from this range each
        episode (the agent is not told); ``sigma`` is then the nominal value.
    state_dim : int
        ``n``.
    horizon : float
        Episode length in time units; ``horizon / control_interval`` steps.
    control_interval : float
        ``D``, the time between gain updates (one env step).
    substeps : int
        Euler-Maruyama substeps per control interval (``h = D / substeps``).
    init : {"normal", "uniform", "fixed"}
        Initial states i.i.d. ``N(0, init_scale^2)``, ``U[-init_scale,
        init_scale]``, or ``init_state``.
    init_scale : float
        Scale of the random initial states.
    init_state : list, optional
        Fixed ``(N, n)`` initial state for ``init="fixed"``.
    gain_low, gain_high : float, optional
        Gain range that actions in ``[-1, 1]`` map onto.  Defaults: 0 and
        twice the m.s. threshold ``N / ((N - 1) sigma_bar^2)`` of Theorem 3.2
        (with the largest ``sigma`` of ``sigma_range`` when set).
    gain_mapping : {"linear", "log"}
        ``k = low + (a + 1)/2 (high - low)`` or
        ``k = low (high/low)^((a + 1)/2)`` (needs ``low > 0``).
    action_mode : {"scalar", "matrix", "gain", "control"}
        Gymnasium: a scalar gain (``K = k I``) or a full matrix ``K``;
        PettingZoo: each agent's gain, or its control input directly.
    observation : {"features", "measurements"}
        Compact features or the full vector of interval-averaged measurements.
    reward : {"ms", "log"}
        ``-||delta||^2 / ||delta(0)||^2`` per step (mean-square criterion) or
        the decay ``-(log||delta_end|| - log||delta_start||)`` (a.s. criterion).
    reward_clip : float, optional
        Clip each step's reward to ``[-reward_clip, reward_clip]``.
    drift_weight : float
        Weight of ``||avg x - avg x(0)||^2 / ||delta(0)||^2`` subtracted from
        each step's reward (the consensus-value error).
    effort_weight : float
        Weight of the squared gain (control effort) subtracted per step.
    divergence_threshold : float
        A path with ``||delta|| > threshold * ||delta(0)||`` (or any
        non-finite value) is terminated as diverged.
    channel_law, link_failure, leader, delay_steps :
        The open problems of the paper (discrete-time channel factors, random
        link failures, a leader to track, measurement delay); see
        :mod:`consensus_env.scenario.open_problem_fields`.  Off by default.
    """

    name: str = "custom"
    graph: str = "ring"
    graph_params: Mapping[str, Any] = field(default_factory=lambda: {"num_agents": 10})
    adjacency: list[list[float]] | None = None
    resample_graph: bool = False
    noise: str = "homogeneous"
    sigma: float = 0.5
    sigma_links: list[list[float]] = field(default_factory=list)
    sigma_matrix: list[list[float]] | None = None
    quantizer_rho: float = 0.5
    coupling: str = "independent"
    sigma_range: tuple[float, float] | None = None
    state_dim: int = 1
    horizon: float = 5.0
    control_interval: float = 0.1
    substeps: int = 10
    init: str = "normal"
    init_scale: float = 1.0
    init_state: list[list[float]] | None = None
    gain_low: float | None = None
    gain_high: float | None = None
    gain_mapping: str = "linear"
    action_mode: str = "scalar"
    observation: str = "features"
    reward: str = "ms"
    reward_clip: float | None = None
    drift_weight: float = 0.0
    effort_weight: float = 0.0
    divergence_threshold: float = 1e6
    channel_law: dict[str, Any] | None = None
    link_failure: dict[str, Any] | None = None
    leader: dict[str, Any] | None = None
    delay_steps: int = 0

    # ------------------------------------------------------------ validate
    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            fail("name", "a string", self.name)
        if self.graph != "adjacency" and self.graph not in TOPOLOGIES:
            fail("graph", f"one of {sorted(TOPOLOGIES)} or 'adjacency'", self.graph)
        if not isinstance(self.graph_params, Mapping):
            fail("graph_params", "a mapping", self.graph_params)
        object.__setattr__(self, "graph_params", dict(self.graph_params))
        if self.graph == "adjacency" and self.adjacency is None:
            fail("adjacency", "a matrix when graph='adjacency'", None)
        self._check_graph()
        if not isinstance(self.resample_graph, bool):
            fail("resample_graph", "a bool", self.resample_graph)
        if self.resample_graph and self.graph not in RANDOM_TOPOLOGIES:
            fail("resample_graph", f"True only for graph in {RANDOM_TOPOLOGIES}", self.graph)
        if self.adjacency is not None and self.graph != "adjacency":
            fail(
                "adjacency", f"None unless graph='adjacency' (graph is {self.graph!r})", "a matrix"
            )
        choice("noise", self.noise, NOISE_KINDS)
        sigma_value("sigma", self.sigma)
        choice("coupling", self.coupling, COUPLINGS)
        integer("state_dim", self.state_dim, 1)
        if not isinstance(self.sigma_links, list | tuple):
            fail("sigma_links", "a list of [i, j, sigma]", self.sigma_links)
        for item in self.sigma_links:
            if not (isinstance(item, list | tuple) and len(item) == 3):
                fail("sigma_links", "entries [i, j, sigma]", item)
            for end in item[:2]:
                if (
                    isinstance(end, bool)
                    or not (
                        isinstance(end, int | np.integer)
                        or (isinstance(end, float) and end.is_integer())
                    )
                    or end < 0
                ):
                    fail("sigma_links", "agent indices i, j that are integers >= 0", item)
            sigma_value("sigma_links sigma", item[2])
        self._check_sigma_links()
        if self.noise == "channel" and self.resample_graph:
            fail("resample_graph", "False for per-link noise='channel'", True)
        if self.sigma_links and self.noise != "channel":
            fail("sigma_links", "empty unless noise='channel'", self.sigma_links)
        if self.noise == "matrix":
            m = np.asarray(self.sigma_matrix, dtype=float) if self.sigma_matrix else None
            if m is None or m.shape != (self.state_dim, self.state_dim):
                fail(
                    "sigma_matrix",
                    f"a {self.state_dim}x{self.state_dim} matrix for noise='matrix'",
                    self.sigma_matrix,
                )
            if not np.all(np.isfinite(m)):
                fail("sigma_matrix", "finite entries", self.sigma_matrix)
        rho = number("quantizer_rho", self.quantizer_rho)
        if not 0 < rho < 1:
            fail("quantizer_rho", "a number in (0, 1)", self.quantizer_rho)
        if self.sigma_range is not None:
            if not (isinstance(self.sigma_range, list | tuple) and len(self.sigma_range) == 2):
                fail("sigma_range", "[low, high]", self.sigma_range)
            lo = sigma_value("sigma_range[0]", self.sigma_range[0])
            hi = sigma_value("sigma_range[1]", self.sigma_range[1])
            if self.sigma == 0:
                fail("sigma", "> 0 with sigma_range (the drawn sigma scales the nominal one)", 0)
            if hi < lo:
                fail("sigma_range", "low <= high", self.sigma_range)
            if self.noise != "homogeneous":
                fail("sigma_range", "None unless noise='homogeneous'", self.sigma_range)
            object.__setattr__(self, "sigma_range", (lo, hi))
        number("horizon", self.horizon, low=0.0, strict=True)
        number("control_interval", self.control_interval, low=0.0, strict=True)
        if self.control_interval > self.horizon:
            fail("control_interval", f"<= horizon = {self.horizon}", self.control_interval)
        if self.horizon / self.control_interval > MAX_EPISODE_STEPS:
            fail(
                "horizon",
                f"at most {MAX_EPISODE_STEPS:.0e} control intervals of {self.control_interval}",
                self.horizon,
            )
        integer("substeps", self.substeps, 1)
        choice("init", self.init, INIT_KINDS)
        number("init_scale", self.init_scale, low=0.0, strict=True)
        if float(self.init_scale) > SCALE_LIMIT:
            # The squared disagreement of the start state must stay finite.
            fail("init_scale", f"a number <= {SCALE_LIMIT:g}", self.init_scale)
        if self.init == "fixed":
            s = np.asarray(self.init_state, dtype=float) if self.init_state else None
            if s is None or s.ndim != 2 or s.shape[1] != self.state_dim:
                fail("init_state", f"an (N, {self.state_dim}) list for init='fixed'", s)
            if not np.all(np.isfinite(s)):
                fail("init_state", "finite entries", self.init_state)
            if np.max(np.abs(s)) > SCALE_LIMIT:
                fail("init_state", f"entries of magnitude <= {SCALE_LIMIT:g}", "larger entries")
        for key in ("gain_low", "gain_high"):
            if getattr(self, key) is not None:
                number(key, getattr(self, key))
        choice("gain_mapping", self.gain_mapping, GAIN_MAPPINGS)
        lo, hi = self.gain_range
        if not hi > lo:
            fail("gain_high", f"> gain_low = {lo}", hi)
        if self.gain_mapping == "log" and lo <= 0:
            fail("gain_low", "> 0 for gain_mapping='log'", lo)
        choice("action_mode", self.action_mode, ACTION_MODES)
        choice("observation", self.observation, OBSERVATION_MODES)
        choice("reward", self.reward, REWARD_MODES)
        if self.reward_clip is not None:
            number("reward_clip", self.reward_clip, low=0.0, strict=True)
        number("drift_weight", self.drift_weight, low=0.0)
        number("effort_weight", self.effort_weight, low=0.0)
        number("divergence_threshold", self.divergence_threshold, low=1.0, strict=True)
        if self.divergence_threshold > SCALE_LIMIT:
            fail("divergence_threshold", f"a number <= {SCALE_LIMIT:g}", self.divergence_threshold)
        check_open_problem_fields(self)

    # ------------------------------------------------------------- loading
    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Build from a mapping; ``preset`` names a base preset to override.

        Raises
        ------
        ValueError
            Unknown keys (listed, with the valid ones) or bad values.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"a scenario must be a mapping, found {type(data).__name__}")
        data = dict(data)
        base = data.pop("preset", None)
        check_fields(data)
        if base is not None:
            return resolve_scenario(str(base), **data)
        return cls(**data)

    @classmethod
    def from_file(cls, path: str | Path) -> Scenario:
        """Load a scenario from a ``.yaml``/``.yml`` or ``.json`` file (safe loader)."""
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"scenario file not found: {p}")
        text = p.read_text()
        try:
            if p.suffix.lower() in (".yaml", ".yml"):
                data = load_yaml_unique(text, "scenario file")
            elif p.suffix.lower() == ".json":
                data = json.loads(text, object_pairs_hook=unique_pairs)
            else:
                raise ValueError(f"scenario file must end in .yaml, .yml or .json, found {p.name}")
        except (json.JSONDecodeError, ImportError) as exc:
            raise ValueError(f"cannot parse scenario file {p}: {exc}") from None
        except Exception as exc:  # yaml.YAMLError and friends
            if isinstance(exc, ValueError):
                raise
            raise ValueError(f"cannot parse scenario file {p}: {exc}") from None
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (round-trips through :meth:`from_dict`)."""
        d = dataclasses.asdict(self)
        if d["sigma_range"] is not None:
            d["sigma_range"] = list(d["sigma_range"])
        return d

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def _check_graph(self) -> None:
        """``graph_params`` names the topology's parameters, with integer sizes and
        a seed for a random topology; ``adjacency`` is a square numeric matrix."""
        if self.graph == "adjacency":
            if self.adjacency is None:
                return
            expected = "a square matrix of real numbers with N >= 2 rows"
            try:
                arr = np.asarray(self.adjacency, dtype=np.float64)
            except (TypeError, ValueError):
                fail("adjacency", expected, self.adjacency)
            if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] < 2:
                fail("adjacency", f"{expected} (shape (N, N))", f"shape {arr.shape}")
            return
        params = self.graph_params
        try:
            check_topology_params(self.graph, params)
        except TypeError as exc:
            raise ValueError(f"scenario field 'graph_params': {exc}") from None
        for key, value in params.items():
            # A huge integer (hundreds of digits) would overflow float arithmetic
            # long before a graph of it could be built.
            if isinstance(value, int | np.integer) and abs(int(value)) > 10**18:
                digits = len(str(abs(int(value))))
                fail(f"graph_params {key}", "an integer of at most 18 digits", f"{digits} digits")
        for key, low in (("num_agents", 2), ("rows", 1), ("cols", 1)):
            if key in params:
                integer(f"graph_params {key}", params[key], low)
        n_agents = self.num_agents
        if n_agents > NAMED_TOPOLOGY_MAX_AGENTS:
            fail(
                "graph_params",
                f"at most {NAMED_TOPOLOGY_MAX_AGENTS} agents for a named topology",
                f"{n_agents} agents",
            )
        takes_seed = "seed" in inspect.signature(TOPOLOGIES[self.graph]).parameters
        if takes_seed and not self.resample_graph and params.get("seed") is None:
            fail(
                "graph_params",
                f"an integer 'seed' for the random graph {self.graph!r} (or resample_graph: "
                "true); without one every build would draw another graph",
                dict(params),
            )

    def _check_sigma_links(self) -> None:
        """Each ``sigma_links`` entry names two distinct agents of the graph, once."""
        if not self.sigma_links:
            return
        n_agents = self.num_agents
        seen: dict[tuple[int, int], Any] = {}
        for item in self.sigma_links:
            i, j = int(item[0]), int(item[1])
            if i == j or i >= n_agents or j >= n_agents:
                fail("sigma_links", f"two distinct agents in 0..{n_agents - 1}", list(item))
            key = (min(i, j), max(i, j))
            if key in seen:
                fail("sigma_links", "each link once", f"{list(seen[key])} and {list(item)}")
            seen[key] = item

    # ------------------------------------------------------------- derived
    @property
    def num_agents(self) -> int:
        """``N`` (fixed even when the graph is redrawn)."""
        if self.graph == "adjacency":
            return len(self.adjacency)
        if self.graph == "grid":
            return int(self.graph_params["rows"]) * int(self.graph_params["cols"])
        return int(self.graph_params["num_agents"])

    @property
    def max_steps(self) -> int:
        """Control intervals per episode."""
        return max(1, round(self.horizon / self.control_interval))

    @property
    def dt(self) -> float:
        """Integration step ``h = control_interval / substeps``."""
        return self.control_interval / self.substeps

    @property
    def sigma_bar(self) -> float:
        """Largest noise growth rate the scenario can produce (nominal model)."""
        if self.noise == "homogeneous":
            return float(self.sigma if self.sigma_range is None else self.sigma_range[1])
        if self.noise == "channel":
            return max([float(self.sigma)] + [float(s[2]) for s in self.sigma_links])
        if self.noise == "matrix":
            return float(np.linalg.norm(np.asarray(self.sigma_matrix, dtype=float), 2))
        return (1 - self.quantizer_rho) / (1 + self.quantizer_rho)

    @property
    def gain_range(self) -> tuple[float, float]:
        """``(k_min, k_max)`` that actions ``-1`` and ``+1`` map to."""
        n_agents = self.num_agents
        sb = self.sigma_bar
        threshold = n_agents / ((n_agents - 1) * sb**2) if sb > 0 else 10.0
        lo = 0.0 if self.gain_low is None else float(self.gain_low)
        hi = 2.0 * threshold if self.gain_high is None else float(self.gain_high)
        return lo, hi

    def gain_from_action(self, action: np.ndarray) -> np.ndarray:
        """Map actions in ``[-1, 1]`` to gains (clipping out-of-range actions).

        ``linear``: ``k = k_min + (a + 1)/2 (k_max - k_min)``;
        ``log``: ``k = k_min (k_max / k_min)^((a + 1)/2)``.
        """
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        lo, hi = self.gain_range
        u = (a + 1.0) / 2.0
        if self.gain_mapping == "linear":
            return lo + u * (hi - lo)
        return lo * (hi / lo) ** u

    def action_from_gain(self, gain: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`gain_from_action` (gains clipped to the range)."""
        lo, hi = self.gain_range
        k = np.clip(np.asarray(gain, dtype=np.float64), lo, hi)
        if self.gain_mapping == "linear":
            u = (k - lo) / (hi - lo)
        else:
            u = np.log(k / lo) / np.log(hi / lo)
        return 2.0 * u - 1.0

    # -------------------------------------------------------------- builders
    def build_network(self, rng: np.random.Generator | None = None) -> Network:
        """The communication graph; random topologies are seeded from ``rng``
        when ``resample_graph`` (else from ``graph_params["seed"]``)."""
        params = dict(self.graph_params)
        if self.resample_graph:
            if rng is None:
                raise ValueError("resample_graph needs an rng to draw the graph from")
            params["seed"] = int(rng.integers(2**31 - 1))
        try:
            if self.graph == "adjacency":
                return Network.from_adjacency(self.adjacency, name=f"{self.name} adjacency")
            return make_network(self.graph, **params)
        except (TypeError, ValueError) as exc:
            field_name = "adjacency" if self.graph == "adjacency" else "graph_params"
            raise ValueError(
                f"scenario {self.name!r}: field {field_name!r}: cannot build the graph: {exc}"
            ) from None

    def build_noise(self, network: Network | None = None) -> NoiseModel:
        """The noise model at the nominal ``sigma`` (per-link models need ``network``;
        a per-episode ``sigma`` enters the integrator as ``noise_scale``)."""
        if self.noise == "homogeneous":
            return HomogeneousNoise(self.sigma, self.coupling)
        if self.noise == "log_quantizer":
            return log_quantizer(self.quantizer_rho, self.coupling)
        if self.noise == "matrix":
            return MatrixNoise(np.asarray(self.sigma_matrix, dtype=float), self.coupling)
        n_agents = self.num_agents
        sig = np.zeros((n_agents, n_agents))
        adj = (network or self.build_network()).adjacency(sparse=False) > 0
        sig[adj] = float(self.sigma)
        for i, j, s in self.sigma_links:
            i, j = int(i), int(j)
            if not (0 <= i < n_agents and 0 <= j < n_agents and adj[i, j]):
                raise ValueError(
                    f"scenario {self.name!r}: field 'sigma_links': entry ({i}, {j}) is not a "
                    "link of the graph"
                )
            sig[i, j] = sig[j, i] = float(s)
        return ChannelNoise(sig, self.coupling)

    def sample_sigma(self, rng: np.random.Generator) -> float | None:
        """This episode's homogeneous ``sigma`` (``None`` when not randomised)."""
        if self.sigma_range is None:
            return None
        lo, hi = self.sigma_range
        return float(rng.uniform(lo, hi))

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """An initial state, shape (N, n)."""
        shape = (self.num_agents, self.state_dim)
        if self.init == "normal":
            return self.init_scale * rng.standard_normal(shape)
        if self.init == "uniform":
            return rng.uniform(-self.init_scale, self.init_scale, shape)
        state = np.asarray(self.init_state, dtype=np.float64)
        if state.shape != shape:
            raise ValueError(f"init_state must have shape {shape}, found {state.shape}")
        return state.copy()


_PRESETS: dict[str, Scenario] = {
    "ring10": Scenario(name="ring10"),
    "hetero_ring10": Scenario(
        name="hetero_ring10",
        noise="channel",
        sigma=0.3,
        sigma_links=[[0, 1, 1.2], [0, 9, 1.2]],
        action_mode="gain",
        gain_low=0.05,
        gain_high=8.0,
        gain_mapping="log",
    ),
    "hetero_star8": Scenario(
        name="hetero_star8",
        graph="star",
        graph_params={"num_agents": 8},
        noise="channel",
        sigma=0.2,
        sigma_links=[[0, j, 0.2 + 0.8 * (j - 1) / 6] for j in range(1, 8)],
        action_mode="gain",
        gain_low=0.05,
        gain_high=8.0,
        gain_mapping="log",
    ),
    "unknown_sigma": Scenario(
        name="unknown_sigma",
        sigma=0.5,
        sigma_range=(0.2, 1.0),
        reward="log",
        gain_low=0.1,
        gain_high=16.0,
        gain_mapping="log",
    ),
    "speed_vs_error": Scenario(name="speed_vs_error", sigma=0.5, drift_weight=10.0),
    "fading_ring10": Scenario(
        name="fading_ring10",
        channel_law={"kind": "bernoulli", "p": 0.7},
        sigma=math.sqrt(0.7 * 0.3) / 0.7,  # sqrt(v) / mu of the law
        control_interval=1.0,
        substeps=1,
        horizon=50.0,
        gain_high=0.6,
    ),
    "link_failure_ring10": Scenario(name="link_failure_ring10", link_failure={"p": 0.7}),
    "delay_ring10": Scenario(name="delay_ring10", substeps=2, delay_steps=4, gain_high=3.0),
    "leader_ring10": Scenario(name="leader_ring10", leader={"agent": 0, "velocity": 0.2}),
}


#: Scenario file suffixes :func:`resolve_scenario` reads.
SCENARIO_FILE_SUFFIXES = (".yaml", ".yml", ".json")
#: Names of the :class:`Scenario` fields (the keys a mapping or override may use).
SCENARIO_FIELDS = frozenset(f.name for f in dataclasses.fields(Scenario))


class _PresetTable(Mapping):
    """Read-only name -> :class:`Scenario` table whose lookups are fresh copies.

    ``PRESETS["ring10"]`` is a deep copy, so changing one of its mutable
    fields in place (``graph_params``, ``sigma_links``, ...) never changes the
    preset for later callers; the table itself has no item assignment.
    """

    def __init__(self, presets: dict[str, Scenario]) -> None:
        self._presets = dict(presets)

    def __getitem__(self, name: str) -> Scenario:
        return copy.deepcopy(self._presets[name])

    def __iter__(self) -> Iterator[str]:
        return iter(self._presets)

    def __len__(self) -> int:
        return len(self._presets)

    def __repr__(self) -> str:
        return f"PRESETS({sorted(self._presets)})"


#: Named scenarios (see the module docstring); read-only, each lookup a fresh copy.
PRESETS: Mapping[str, Scenario] = _PresetTable(_PRESETS)
del _PRESETS


def check_fields(
    keys: Iterable[str], *, what: str = "scenario key(s)", extra: str = "", keyword: bool = False
) -> None:
    """Reject names that are not :class:`Scenario` fields.

    Parameters
    ----------
    keys : iterable of str
        The names to check.
    what : str
        How the caller calls them in the message (``"scenario key(s)"``,
        ``"environment argument(s)"``).
    extra : str
        Appended to the list of valid names (e.g. ``" (or render_mode)"``).
    keyword : bool
        The names are keyword arguments of a call (not keys of a file or
        mapping): the error is then an :class:`~consensus_env.errors.UnexpectedKeywordError`
        (a ``TypeError``, Python's convention, that is also a ``ValueError``)
        with Python's wording, ``"got an unexpected keyword argument 'x'"``.

    Raises
    ------
    ValueError
        Naming the unknown keys and listing the valid ones.
    UnexpectedKeywordError
        The same, where ``keyword`` is true.
    """
    unknown = sorted(set(keys) - SCENARIO_FIELDS)
    if unknown:
        valid = f"valid keys are {sorted(SCENARIO_FIELDS)}{extra}"
        if keyword:
            raise UnexpectedKeywordError(
                f"unknown {what} {unknown}: {unexpected_keyword_text(unknown)}; {valid}"
            )
        raise ValueError(f"unknown {what} {unknown}; {valid}")


def resolve_scenario(
    scenario: str | os.PathLike | Mapping[str, Any] | Scenario = "ring10", /, **overrides: Any
) -> Scenario:
    """The one way to turn a scenario argument into a :class:`Scenario`.

    Every environment, the training harness and the command line resolve
    their ``scenario`` argument here.

    Parameters
    ----------
    scenario : str, os.PathLike, Mapping or Scenario
        A preset name (:data:`PRESETS`); a path to a ``.yaml``/``.yml``/``.json``
        scenario file (:meth:`Scenario.from_file`; a string is a path when it
        ends in one of those suffixes or names an existing file); any mapping
        accepted by :meth:`Scenario.from_dict` (a ``dict``, a
        ``MappingProxyType``, ...; ``preset`` names a base preset); or a
        :class:`Scenario`.
    **overrides
        :class:`Scenario` fields that replace the resolved values.

    Returns
    -------
    Scenario
        A fresh object on every call (a deep copy where the input is a preset
        or a Scenario), so changing its mutable fields in place never reaches
        a preset or the caller's Scenario.

    Raises
    ------
    ValueError
        Unknown preset, unknown field, bad value or malformed file.
    FileNotFoundError
        A scenario file path that does not exist.
    TypeError
        ``scenario`` of another type, or an unknown keyword in ``overrides``
        (:class:`~consensus_env.errors.UnexpectedKeywordError`, also a ValueError).
    """
    check_fields(overrides, keyword=True)
    if isinstance(scenario, Scenario):
        base = scenario
    elif isinstance(scenario, Mapping):
        return copy.deepcopy(Scenario.from_dict({**scenario, **overrides}))
    elif isinstance(scenario, str | os.PathLike):
        text = os.fspath(scenario)
        if isinstance(scenario, str) and text in PRESETS:
            base = PRESETS[text]
        elif Path(text).suffix.lower() in SCENARIO_FILE_SUFFIXES or Path(text).exists():
            base = Scenario.from_file(text)
        else:
            raise ValueError(
                f"unknown scenario preset {text!r}; expected one of {sorted(PRESETS)} or a "
                "path to a .yaml/.yml/.json scenario file"
            )
    else:
        raise TypeError(
            "scenario must be a preset name, a file path, a mapping or a Scenario, found "
            f"{type(scenario).__name__}"
        )
    return copy.deepcopy(base.replace(**overrides) if overrides else base)


#: The same function as :func:`resolve_scenario` (the older name).
get_scenario = resolve_scenario
