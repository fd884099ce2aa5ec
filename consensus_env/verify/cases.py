"""The case catalogue: every network and noise model the checks run on, by name.

A :class:`Case` is a network, a noise model and a state dimension;
:func:`catalogue` builds all of them for a mode (quick or full) and a seed,
keyed by a name that says what the case is (``"ring(6), homogeneous
sigma=0.8, independent"``).  The verification run picks cases by these
names, never by position.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from consensus_env.model.network import Network, make_network
from consensus_env.model.noise import ChannelNoise, FunctionNoise, HomogeneousNoise, MatrixNoise

__all__ = ["SIGMA", "Case", "Catalogue", "catalogue", "homogeneous_name"]

#: The homogeneous noise level of the grid.
SIGMA = 0.8


@dataclass(frozen=True)
class Case:
    """A network, a noise model and a state dimension."""

    name: str
    network: Network
    noise: Any
    state_dim: int = 1

    def x0(self, seed: int) -> np.ndarray:
        """A fixed initial state (N, n) drawn from ``seed``."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
        return rng.standard_normal((self.network.num_agents, self.state_dim))

    def delta0_sq(self, seed: int) -> float:
        x = self.x0(seed)
        return float(((x - x.mean(axis=0)) ** 2).sum())


def _hetero_sigma(network: Network, lo: float, hi: float, seed: int, symmetric: bool) -> Any:
    """Per-channel intensities ``U(lo, hi)``; with ``symmetric``, ``sigma_ji = sigma_ij``."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 3]))
    if symmetric:
        return rng.uniform(lo, hi, network.num_links)[network.channel_link]
    return rng.uniform(lo, hi, network.num_channels)


def _networks(quick: bool, seed: int) -> dict[str, Network]:
    nets = {
        "path(2)": make_network("path", num_agents=2),
        "ring(6)": make_network("ring", num_agents=6),
        "star(5)": make_network("star", num_agents=5),
        "path(8)": make_network("path", num_agents=8),
        "grid(3x3)": make_network("grid", rows=3, cols=3),
        "ring(10)": make_network("ring", num_agents=10),
    }
    if not quick:
        nets["complete(6)"] = make_network("complete", num_agents=6)
        for s in range(seed, seed + 100):  # first connected draw
            try:
                er = make_network("erdos_renyi", num_agents=14, p=0.3, seed=s)
                break
            except ValueError:
                continue
        nets["erdos_renyi(14,0.3)"] = er
        nets["random_regular(16,3)"] = make_network(
            "random_regular", num_agents=16, degree=3, seed=seed
        )
        nets["ring(24)"] = make_network("ring", num_agents=24)
        nets["path(20)"] = make_network("path", num_agents=20)
    return nets


def _sigma_matrix(n: int) -> np.ndarray:
    return np.array([[0.6, 0.35], [-0.25, 0.5]])[:n, :n]


def _wavy(rel: np.ndarray) -> np.ndarray:
    """A nonlinear intensity ``f(x) = 0.8 x cos||x||`` (growth bound 0.8)."""
    return 0.8 * rel * np.cos(np.linalg.norm(rel, axis=-1, keepdims=True))


def homogeneous_name(network: str, coupling: str = "independent", sigma: float = SIGMA) -> str:
    """Name of the homogeneous case on ``network`` (e.g. ``"ring(6)"``)."""
    return f"{network}, homogeneous sigma={sigma:g}, {coupling}"


@dataclass(frozen=True)
class Catalogue:
    """Every case of a run, by name, and the named groups the checks iterate over.

    Attributes
    ----------
    networks : dict of str to Network
        The graphs by name (``"ring(6)"``).
    cases : dict of str to Case
        Every case by its name.
    groups : dict of str to tuple of str
        Case names per job, in the order the checks run: ``"mean_square"``
        (thresholds, rates, errors, k*), ``"nonlinear"``, ``"symmetric"``
        (a.s. under Assumption 4.1), ``"independent_as"`` (a.s. under
        Assumption 2.2).
    """

    networks: dict[str, Network]
    cases: dict[str, Case] = field(default_factory=dict)
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Case:
        try:
            return self.cases[name]
        except KeyError:
            raise KeyError(f"no case named {name!r}; cases are {sorted(self.cases)}") from None

    def group(self, name: str) -> list[Case]:
        """The cases of group ``name``, in order."""
        return [self.cases[c] for c in self.groups[name]]

    def _add(self, group: str, cases: Iterable[Case]) -> None:
        names = []
        for c in cases:
            if c.name in self.cases and self.cases[c.name] is not c:
                raise ValueError(f"two different cases named {c.name!r}")
            self.cases[c.name] = c
            names.append(c.name)
        self.groups[group] = self.groups.get(group, ()) + tuple(names)


def catalogue(quick: bool, seed: int) -> Catalogue:
    """All cases of a run: quick (CI) or full grid; ``seed`` draws the random
    graphs and the heterogeneous intensities."""
    nets = _networks(quick, seed)
    cat = Catalogue(nets)
    ms = [Case(homogeneous_name(name), net, HomogeneousNoise(SIGMA)) for name, net in nets.items()]
    for name in ("path(2)", "ring(6)", "grid(3x3)") + (() if quick else ("erdos_renyi(14,0.3)",)):
        net = nets[name]
        ms.append(
            Case(
                f"{name}, heterogeneous sigma in [0.4,1.2], independent",
                net,
                ChannelNoise(_hetero_sigma(net, 0.4, 1.2, seed, False)),
            )
        )
    for name in ("path(2)", "ring(6)") + (() if quick else ("star(5)",)):
        ms.append(
            Case(
                f"{name}, matrix Sigma (n=2), independent",
                nets[name],
                MatrixNoise(_sigma_matrix(2)),
                2,
            )
        )
    cat._add("mean_square", ms)
    cat._add(
        "nonlinear",
        [
            Case(
                "ring(6), nonlinear f = 0.8 x cos||x||, independent",
                nets["ring(6)"],
                FunctionNoise(_wavy, sigma_bar=0.8),
            )
        ],
    )
    sym = [
        Case(homogeneous_name("path(2)", "symmetric"), nets["path(2)"], _sym(SIGMA)),
        Case(homogeneous_name("ring(6)", "symmetric"), nets["ring(6)"], _sym(SIGMA)),
        Case(homogeneous_name("path(2)", "symmetric", 2.5), nets["path(2)"], _sym(2.5)),
        Case(homogeneous_name("ring(6)", "symmetric", 2.5), nets["ring(6)"], _sym(2.5)),
        Case(
            "ring(6), heterogeneous symmetric sigma_ij in [0.4,1.2]",
            nets["ring(6)"],
            ChannelNoise(_hetero_sigma(nets["ring(6)"], 0.4, 1.2, seed, True), "symmetric"),
        ),
    ]
    if not quick:
        sym.append(
            Case(homogeneous_name("grid(3x3)", "symmetric"), nets["grid(3x3)"], _sym(SIGMA))
        )
    cat._add("symmetric", sym)
    ind = [cat[homogeneous_name("path(2)")], cat[homogeneous_name("ring(6)")]]
    ind += [c for c in ms if "heterogeneous" in c.name and "path(2)" in c.name]
    ind += [c for c in ms if "matrix" in c.name]
    # Sigma + Sigma^T indefinite: hat-lambda_min > 0 although (x^T M x)^2 vanishes somewhere.
    ind.append(
        Case(
            "path(2), matrix Sigma = diag(0.8, -0.8) (n=2), independent",
            nets["path(2)"],
            MatrixNoise(np.diag([0.8, -0.8])),
            2,
        )
    )
    cat._add("independent_as", ind)
    return cat


def _sym(sigma: float) -> Any:
    return HomogeneousNoise(sigma, "symmetric")
