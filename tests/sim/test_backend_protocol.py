"""The back ends behind one protocol: every registered class implements ``Ops`` and
declares its capabilities, ``backend=`` is resolved in one place, and no code
outside ``consensus_env/sim/backends`` tests a back end by its name."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path
from typing import get_type_hints

import numpy as np
import pytest

from consensus_env.model.network import make_network
from consensus_env.model.noise import HomogeneousNoise
from consensus_env.sim.backends.protocol import Ops
from consensus_env.sim.backends.registry import BACKENDS, backend_class, resolve_backend
from consensus_env.sim.dynamics import ConsensusSDE

ROOT = Path(__file__).resolve().parents[2]
NEEDS = {"torch": "torch", "numba": "numba"}
#: The declared capabilities (class attributes) of the protocol.
CAPABILITIES = {
    k: v
    for k, v in get_type_hints(Ops, include_extras=True).items()
    if str(v).startswith("typing.ClassVar")
}


def _available(name: str) -> bool:
    return name not in NEEDS or importlib.util.find_spec(NEEDS[name]) is not None


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_every_backend_implements_the_protocol_and_declares_its_capabilities(name) -> None:
    cls = BACKENDS[name]
    assert cls.name == name
    assert len(CAPABILITIES) >= 10
    for cap in CAPABILITIES:
        assert hasattr(cls, cap), f"{cls.__name__} does not declare {cap}"
    assert isinstance(cls.noise_kinds, frozenset) and cls.noise_kinds <= {
        "scalar",
        "matrix",
        "function",
    }
    if not _available(name):
        pytest.skip(f"{NEEDS[name]} is not installed")
    ops = resolve_backend(name)
    assert isinstance(ops, Ops)
    sde = ConsensusSDE(make_network("ring", num_agents=4), HomogeneousNoise(0.2), backend=name)
    assert sde.ops.name == sde.backend == name
    assert backend_class(name) is cls


def test_resolver_names_the_accepted_backends() -> None:
    for bad in ("jax", None, 3, "NUMPY"):
        with pytest.raises(ValueError, match=r"backend must be one of .*numpy.*torch.*numba"):
            resolve_backend(bad)


@pytest.mark.skipif(not _available("numba"), reason="numba is not installed")
def test_numba_generators_are_the_numpy_ones() -> None:
    net, noise = make_network("ring", num_agents=4), HomogeneousNoise(0.2)
    a = ConsensusSDE(net, noise, backend="numba").generators(5, 2)
    b = ConsensusSDE(net, noise, backend="numpy").generators(5, 2)
    assert all(isinstance(g, np.random.Generator) for g in a)
    for ga, gb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ga.standard_normal(6), gb.standard_normal(6))


def _name_tests(path: Path) -> list[str]:
    """``x.backend == "numba"``-like comparisons (a backend name against a name or an
    attribute called ``backend``, ``name`` or ``*_backend``) in one file."""
    names = set(BACKENDS)
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, ast.Compare):
            continue
        sides = [node.left, *node.comparators]
        consts = {s.value for s in sides if isinstance(s, ast.Constant)}
        consts |= {
            e.value
            for s in sides
            if isinstance(s, ast.Tuple | ast.List | ast.Set)
            for e in s.elts
            if isinstance(e, ast.Constant)
        }
        subjects = [
            s.attr if isinstance(s, ast.Attribute) else s.id
            for s in sides
            if isinstance(s, ast.Attribute | ast.Name)
        ]
        if consts & names and any(
            s in ("backend", "name") or s.endswith("backend") for s in subjects
        ):
            where = path.relative_to(ROOT) if ROOT in path.parents else path
            found.append(f"{where}:{node.lineno}")
    return found


def test_no_backend_is_tested_by_name_outside_the_backends() -> None:
    backends = ROOT / "consensus_env" / "sim" / "backends"
    files = [
        p
        for top in ("consensus_env", "agents", "training")
        for p in sorted((ROOT / top).rglob("*.py"))
        if backends not in p.parents
    ]
    assert len(files) > 50
    found = [hit for p in files for hit in _name_tests(p)]
    assert not found, f"test a declared capability of sde.ops instead: {found}"


def test_the_name_test_finder_finds_one(tmp_path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "def f(sde, backend, ops):\n"
        '    a = sde.backend != "numba" or backend in ("torch",)\n'
        '    return a or ops.compiled_interval_kernel or ops.name == "scalar"\n'
    )
    assert len(_name_tests(probe)) == 2
