"""The scenario schema: one dataclass that drives every environment, and its resolver.

A :class:`Scenario` fixes the graph, the noise model, the state dimension,
the episode timing, the initial-state distribution, the gain range and its
mapping from actions, the reward settings and optional per-episode
randomisation.  The Gymnasium env, its vector twin, the PettingZoo env and
the evaluation harness all read the same object, and all of them turn their
``scenario`` argument into one with :func:`resolve_scenario` (a preset name,
a YAML/JSON file, any mapping or a Scenario; a fresh object every call).
Every unknown key and bad value is rejected with a message that says what
was expected and what was found.

The fields are flat (the keys of a scenario file and the attributes every
caller reads); :data:`~consensus_env.scenario.validation.FIELD_GROUPS` groups
them (graph, noise, episode, task, open problem), the groups are validated one
at a time (:mod:`consensus_env.scenario.validation`), and
:attr:`Scenario.noise_spec` is the noise group as one object.  The builders are
:mod:`consensus_env.scenario.builders`, the files :mod:`consensus_env.scenario.io`,
the named scenarios (:data:`PRESETS`) :mod:`consensus_env.scenario.presets`.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from consensus_env.errors import UnexpectedKeywordError, unexpected_keyword_text
from consensus_env.model.gains import GAIN_MAPPINGS as GAIN_MAPPINGS
from consensus_env.model.gains import action_to_gain, gain_to_action
from consensus_env.model.network import Network
from consensus_env.model.noise import NOISE_KINDS as _NOISE_KIND_TABLE
from consensus_env.model.noise import NoiseModel, NoiseSpec
from consensus_env.scenario import builders, validation
from consensus_env.scenario.checks import fail
from consensus_env.scenario.io import SCENARIO_FILE_SUFFIXES, read_scenario_file
from consensus_env.scenario.open_problem_fields import check_open_problem_fields
from consensus_env.scenario.presets import PRESET_FIELDS, PresetTable
from consensus_env.scenario.validation import ACTION_MODES as ACTION_MODES
from consensus_env.scenario.validation import INIT_KINDS as INIT_KINDS
from consensus_env.scenario.validation import OBSERVATION_MODES as OBSERVATION_MODES
from consensus_env.scenario.validation import RANDOM_TOPOLOGIES as RANDOM_TOPOLOGIES
from consensus_env.scenario.validation import REWARD_MODES as REWARD_MODES

__all__ = [
    "PRESETS",
    "SCENARIO_FIELDS",
    "SCENARIO_FILE_SUFFIXES",
    "Scenario",
    "check_fields",
    "get_scenario",
    "resolve_scenario",
]

#: The registered noise kinds (:data:`consensus_env.model.noise.NOISE_KINDS`) at import.
NOISE_KINDS = tuple(_NOISE_KIND_TABLE)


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
        A registered noise kind (:data:`consensus_env.model.noise.NOISE_KINDS`),
        the intensity model: ``sigma x``; ``sigma_ji x`` with ``sigma`` the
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
        """Validate the fields group by group (:mod:`consensus_env.scenario.validation`)."""
        if not isinstance(self.name, str):
            fail("name", "a string", self.name)
        object.__setattr__(self, "graph_params", validation.graph_params(self))
        validation.check_graph(self)
        sigma_range = validation.check_noise(self)
        if sigma_range is not None:
            object.__setattr__(self, "sigma_range", sigma_range)
        validation.check_episode(self)
        validation.check_task(self)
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
        """Load a scenario from a ``.yaml``/``.yml`` or ``.json`` file (safe loader,
        :func:`~consensus_env.scenario.io.read_scenario_file`)."""
        return cls.from_dict(read_scenario_file(path))

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (round-trips through :meth:`from_dict`)."""
        d = dataclasses.asdict(self)
        if d["sigma_range"] is not None:
            d["sigma_range"] = list(d["sigma_range"])
        return d

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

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
    def noise_spec(self) -> NoiseSpec:
        """The noise group of fields as one :class:`~consensus_env.model.noise.NoiseSpec`."""
        return NoiseSpec(
            kind=self.noise,
            sigma=self.sigma,
            coupling=self.coupling,
            sigma_links=self.sigma_links,
            sigma_matrix=self.sigma_matrix,
            quantizer_rho=self.quantizer_rho,
            sigma_range=self.sigma_range,
        )

    @property
    def sigma_bar(self) -> float:
        """Largest noise growth rate the scenario can produce (nominal model; the
        largest ``sigma`` of ``sigma_range`` when set), from its noise kind."""
        return _NOISE_KIND_TABLE[self.noise].sigma_bar(self)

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
        ``log``: ``k = k_min (k_max / k_min)^((a + 1)/2)``
        (:func:`~consensus_env.model.gains.action_to_gain`; the envs' name for it is
        :func:`consensus_env.envs.action_gain.gain_from_action`).
        """
        return action_to_gain(action, *self.gain_range, self.gain_mapping)

    def action_from_gain(self, gain: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`gain_from_action` (gains clipped to the range)."""
        return gain_to_action(gain, *self.gain_range, self.gain_mapping)

    # -------------------------------------------------------------- builders
    def build_network(self, rng: np.random.Generator | None = None) -> Network:
        """The communication graph (:func:`~consensus_env.scenario.builders.build_network`)."""
        return builders.build_network(self, rng)

    def build_noise(self, network: Network | None = None) -> NoiseModel:
        """The noise model at the nominal ``sigma``
        (:func:`~consensus_env.scenario.builders.build_noise`)."""
        return builders.build_noise(self, network)

    def sample_sigma(self, rng: np.random.Generator) -> float | None:
        """This episode's homogeneous ``sigma`` (``None`` when not randomised)."""
        return builders.sample_sigma(self, rng)

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """An initial state, shape (N, n)."""
        return builders.sample_initial_state(self, rng)


#: Names of the :class:`Scenario` fields (the keys a mapping or override may use).
SCENARIO_FIELDS = frozenset(f.name for f in dataclasses.fields(Scenario))

#: Named scenarios (:mod:`consensus_env.scenario.presets`); read-only, each lookup a fresh copy.
PRESETS: Mapping[str, Scenario] = PresetTable(
    {name: Scenario(**fields) for name, fields in PRESET_FIELDS.items()}
)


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
