"""Scenario and graph inputs that used to be accepted with a silently wrong meaning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from consensus_env.network import Network
from consensus_env.scenarios import Scenario, get_scenario, resolve_scenario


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
