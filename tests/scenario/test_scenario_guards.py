"""Scenario and graph inputs that used to be accepted with a silently wrong meaning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from consensus_env.model.network import Network
from consensus_env.scenario.spec import Scenario, get_scenario, resolve_scenario


def _yaml(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "sc.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"sigma": 0.0, "sigma_range": (0.2, 0.8)}, "sigma"),
        ({"sigma": 1e-200}, "sigma"),
        ({"sigma": 1e200}, "sigma"),
        ({"divergence_threshold": 1e200}, "divergence_threshold"),
        ({"horizon": 1e308}, "horizon"),
        ({"control_interval": float("inf")}, "control_interval"),
        ({"noise": "channel", "sigma_links": [[0.5, 1, 0.3]]}, "sigma_links"),
        ({"noise": "channel", "sigma_links": [[0, 1, 2, 0.3]]}, "sigma_links"),
        ({"sigma_range": (0.2, 1e200)}, "sigma_range"),
    ],
)
def test_bad_fields_name_the_field(overrides: dict, field: str) -> None:
    with pytest.raises(ValueError, match=f"scenario field '{field}"):
        get_scenario("ring10", **overrides)


def test_graph_and_adjacency_together_are_refused() -> None:
    with pytest.raises(ValueError, match=r"'adjacency'.*graph='adjacency'"):
        Scenario.from_dict({"graph": "ring", "adjacency": [[0, 1], [1, 0]]})
    sc = Scenario.from_dict({"graph": "adjacency", "adjacency": [[0, 1], [1, 0]]})
    assert sc.build_network().num_agents == 2


def test_duplicate_keys_in_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'preset' appears twice"):
        resolve_scenario(_yaml(tmp_path, "preset: ring10\npreset: hetero_ring10\n"))
    j = tmp_path / "sc.json"
    j.write_text('{"preset": "ring10", "sigma": 0.1, "sigma": 0.9}')
    with pytest.raises(ValueError, match="'sigma' appears twice"):
        resolve_scenario(j)


@pytest.mark.parametrize("text", ["1.0e308", "1e-1", "5e2"])
def test_yaml_floats_read_as_strings_get_a_hint(tmp_path: Path, text: str) -> None:
    with pytest.raises(ValueError, match=r"YAML 1\.1 reads .* as a string"):
        resolve_scenario(_yaml(tmp_path, f"preset: ring10\nsigma: {text}\n"))
    assert resolve_scenario(_yaml(tmp_path, "preset: ring10\nsigma: 1.0e-1\n")).sigma == 0.1


def test_complex_adjacency_is_refused() -> None:
    import scipy.sparse as sp

    adj = np.array([[0, 1 + 1j], [1 - 1j, 0]])
    with pytest.raises(TypeError, match="complex"):
        Network.from_adjacency(adj)
    with pytest.raises(TypeError, match="complex"):
        Network.from_adjacency(sp.csr_matrix(adj))


def test_fixed_gain_outside_the_range_is_refused(capsys, tmp_path: Path) -> None:
    from agents.baselines import fixed_gain_policy
    from training.cli import main

    sc = get_scenario("ring10")
    with pytest.raises(ValueError, match="gain range"):
        fixed_gain_policy(sc, -5.0)
    assert main(["evaluate", "--policies", "fixed:-5", "--out", str(tmp_path / "e")]) == 2
    assert "gain range" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


# ------------------------------------------ graph boundaries: name, expected, found
@pytest.mark.parametrize(
    ("spec", "params", "error", "message"),
    [
        ("ring", {}, TypeError, r"'ring' takes parameters \['num_agents'\].*missing"),
        ("ring", {"num_agents": 5, "foo": 1}, TypeError, r"unknown \['foo'\]"),
        ("erdos_renyi", {"num_agents": 5, "p": "x"}, TypeError, r"p must be a probability.*'x'"),
        ("erdos_renyi", {"num_agents": 5, "p": None}, TypeError, r"p must be.*None"),
        (
            "erdos_renyi",
            {"num_agents": 5, "p": 0.9, "seed": "a"},
            TypeError,
            "seed must be an int",
        ),
        ("random_regular", {"num_agents": 6, "degree": 2, "seed": 1.5}, TypeError, "seed must"),
        ("grid", {"rows": 3, "cols": 3, "periodic": "yes"}, TypeError, "periodic must be True"),
        # NetworkX would silently build k - 1 ring neighbours for an odd k.
        ("watts_strogatz", {"num_agents": 10, "k": 3, "p": 0.1, "seed": 0}, ValueError, "even k"),
        (5, {}, TypeError, "spec must be a topology name.*found int 5"),
        (None, {}, TypeError, "spec must be a topology name.*NoneType"),
        ([[0, 1], [1]], {}, ValueError, "adjacency must be .*rows of different lengths"),
        ([[0, 1j], [1j, 0]], {}, TypeError, "adjacency must be real"),
        # Sizes NetworkX would take minutes and gigabytes to build (10^7 agents hung).
        ("ring", {"num_agents": 10**7}, ValueError, r"num_agents must be <= 1000000"),
        ("grid", {"rows": 2000, "cols": 2000}, ValueError, r"rows \* cols must be <="),
        ("complete", {"num_agents": 5000}, ValueError, "complete would have 1.25e"),
        ("erdos_renyi", {"num_agents": 10**5, "p": 0.5}, ValueError, "erdos_renyi would have"),
    ],
)
def test_graph_errors_name_the_argument(spec, params, error, message) -> None:
    from consensus_env.model.network import make_network

    with pytest.raises(error, match=message):
        make_network(spec, **params)


def test_networkx_graph_errors_name_the_argument() -> None:
    import networkx as nx

    with pytest.raises(ValueError, match="at least 2 agents, found a graph with 0 nodes"):
        Network.from_networkx(nx.Graph())
    g = nx.Graph([(0, 1, {"w": "x"}), (1, 2, {"w": 1.0})])
    with pytest.raises(TypeError, match=r"edge attribute 'w' must be a real number.*'x'"):
        Network.from_networkx(g, weight="w")


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"graph": "ring", "graph_params": {}}, r"'graph_params': topology 'ring'.*missing"),
        ({"graph": "ring", "graph_params": {"num_agents": "x"}}, "'graph_params num_agents'"),
        ({"graph": "grid", "graph_params": {"rows": 3}}, r"'graph_params'.*missing \['cols'\]"),
        # A random graph without a seed would differ between two builds of one scenario.
        ({"graph": "erdos_renyi", "graph_params": {"num_agents": 8, "p": 0.9}}, "'seed'"),
        ({"graph": "adjacency", "adjacency": [[0, 1], [1]]}, "'adjacency': expected a square"),
        ({"graph": "adjacency", "adjacency": [[0]]}, r"'adjacency'.*shape \(1, 1\)"),
        (
            {"noise": "channel", "sigma_links": [[0, 50, 0.5]]},
            r"'sigma_links': expected two distinct agents in 0..9",
        ),
        (
            {"noise": "channel", "sigma_links": [[0, 1, 0.5], [1, 0, 0.9]]},
            r"'sigma_links': expected each link once",
        ),
    ],
)
def test_scenario_graph_fields_fail_at_construction(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Scenario(**fields)


def test_scenario_graph_build_errors_name_the_field() -> None:
    sc = Scenario(graph="erdos_renyi", graph_params={"num_agents": 8, "p": "x", "seed": 0})
    with pytest.raises(ValueError, match=r"field 'graph_params'.*p must be a probability"):
        sc.build_network()
    sc = Scenario(graph="adjacency", adjacency=[[0, 1, 0], [0, 0, 1], [0, 1, 0]])
    with pytest.raises(ValueError, match=r"field 'adjacency'.*symmetric"):
        sc.build_network()
    sc = Scenario(noise="channel", sigma_links=[[0, 5, 0.5]])
    with pytest.raises(ValueError, match=r"'sigma_links': entry \(0, 5\) is not a link"):
        sc.build_noise()
    # A seeded random graph is the same graph at every build.
    sc = Scenario(graph="erdos_renyi", graph_params={"num_agents": 8, "p": 0.6, "seed": 4})
    assert np.array_equal(
        sc.build_network().adjacency(sparse=False), sc.build_network().adjacency(sparse=False)
    )
