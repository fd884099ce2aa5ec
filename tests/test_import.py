"""A light core: ``import consensus_env`` loads no RL stack (checked with -X importtime)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Packages the core must not load (the RL stack, plotting, Ray).
HEAVY = ("pettingzoo", "stable_baselines3", "sb3_contrib", "torch", "matplotlib", "ray")


def _imported(code: str) -> set[str]:
    """Top-level names of every module ``python -X importtime -c code`` imported."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        check=False,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = set()
    for line in proc.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            name = line.rsplit("|", 1)[1].strip()
            if name != "imported package":
                names.add(name.split(".")[0])
    assert "consensus_env" in names or "consensus_env" in code
    return names


@pytest.mark.parametrize(
    "code",
    [
        "import consensus_env",
        "import consensus_env.theory, consensus_env.exact.dense, consensus_env.sim.lyapunov",
        "import consensus_env.scenario.spec, consensus_env.envs.episode_batch",
    ],
)
def test_core_imports_no_rl_stack(code: str) -> None:
    names = _imported(code)
    assert "numpy" in names and "consensus_env" in names
    loaded = sorted(set(HEAVY) & names)
    assert not loaded, f"{code!r} imported {loaded}"


def test_import_registers_gymnasium_ids_and_lazy_parallel_env() -> None:
    code = (
        "import sys, gymnasium as gym, consensus_env\n"
        "assert 'consensus_env/GainTuning-v0' in gym.registry\n"
        "assert 'pettingzoo' not in sys.modules\n"
        "env = consensus_env.parallel_env(scenario='ring10')\n"
        "assert 'pettingzoo' in sys.modules and 'parallel_env' in dir(consensus_env)\n"
    )
    names = _imported(code)
    assert "pettingzoo" in names  # loaded only once an env is made


def test_the_default_env_loads_no_optimiser() -> None:
    """``gym.make`` + ``reset`` of the default env leaves ``scipy.optimize`` unloaded
    (it alone is about 0.4 s of a cold start); the solvers import it on first use."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    code = (
        "import sys, gymnasium as gym, consensus_env\n"
        "e = gym.make('consensus_env/GainTuning-v0'); e.reset(seed=0)\n"
        "e.step(e.action_space.sample())\n"
        "assert 'scipy.optimize' not in sys.modules, 'scipy.optimize was imported'\n"
    )
    cmd = [sys.executable, "-c", code]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


def _run(code: str) -> None:
    """Run ``code`` in a fresh interpreter on this checkout; fail with its stderr."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-c", code]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_import_loads_no_scipy_networkx_numba_nor_env_module() -> None:
    """``import consensus_env`` registers the ids by entry-point strings: no env module,
    and none of scipy, NetworkX or numba (each a quarter of a second or more)."""
    _run(
        "import sys, gymnasium as gym, consensus_env\n"
        "assert 'consensus_env/GainTuning-v0' in gym.registry\n"
        "heavy = ('scipy', 'networkx', 'numba', 'consensus_env.envs.gain_tuning',\n"
        "         'consensus_env.envs.episode_batch', 'consensus_env.envs.agent_batch')\n"
        "loaded = [m for m in heavy if m in sys.modules]\n"
        "assert not loaded, loaded\n"
        "from consensus_env.envs import GainTuningEnv, EpisodeBatch\n"
        "assert 'consensus_env.envs.gain_tuning' in sys.modules\n"
    )


def test_the_default_env_loads_no_sparse_scipy_networkx_nor_open_problem_models() -> None:
    """The default ``gym.make`` + reset + step runs without ``scipy.sparse`` (its
    ring of 10 is built from its links and integrated on dense operators), NetworkX
    and the open-problem models; on ``backend="numpy"`` without numba and
    ``scipy.linalg`` too."""
    step = "e.reset(seed=0); e.step(e.action_space.sample())\n"
    lazy = (
        "'scipy.sparse', 'networkx', 'consensus_env.open_problems.delay', "
        "'consensus_env.open_problems.operators', 'consensus_env.model.adjacency'"
    )
    _run(
        "import sys, gymnasium as gym, consensus_env\n"
        "e = gym.make('consensus_env/GainTuning-v0')\n" + step + f"lazy = ({lazy})\n"
        "loaded = [m for m in lazy if m in sys.modules]\n"
        "assert not loaded, loaded\n"
        "e = gym.make('consensus_env/GainTuning-v0', backend='numpy')\n" + step
    )
    _run(
        "import sys, gymnasium as gym, consensus_env\n"
        "e = gym.make('consensus_env/GainTuning-v0', backend='numpy')\n"
        + step
        + "lazy = ("
        + lazy
        + ", 'scipy.linalg', 'numba')\n"
        "loaded = [m for m in lazy if m in sys.modules]\n"
        "assert not loaded, loaded\n"
    )


def test_the_numpy_built_topologies_are_networkx_graphs_bit_for_bit() -> None:
    """ring, path, star and complete are built from their links without NetworkX or
    scipy: the same channels, links, Laplacian and spectrum as NetworkX's graph,
    and dense operators equal to the sparse ones byte for byte."""
    _run(
        "import sys\n"
        "import numpy as np\n"
        "from consensus_env.model.network import Network, make_network\n"
        "cases = [('ring', 3), ('ring', 10), ('path', 2), ('path', 7), ('star', 2),\n"
        "         ('star', 8), ('complete', 2), ('complete', 6)]\n"
        "nets = {c: make_network(c[0], num_agents=c[1]) for c in cases}\n"
        "dense = {c: (n.laplacian(sparse=False), n.adjacency(sparse=False), n.spectrum())\n"
        "         for c, n in nets.items()}\n"
        "loaded = [m for m in ('networkx', 'scipy') if m in sys.modules]\n"
        "assert not loaded, loaded\n"
        "import networkx as nx\n"
        "build = {'ring': nx.cycle_graph, 'path': nx.path_graph, 'complete': nx.complete_graph,\n"
        "         'star': lambda n: nx.star_graph(n - 1)}\n"
        "fields = ('receivers', 'senders', 'weights', 'links', 'channel_link',\n"
        "          'channel_offsets')\n"
        "for (name, n), net in nets.items():\n"
        "    graph = build[name](n)\n"
        "    graph.name = net.name\n"
        "    ref = Network.from_networkx(graph)\n"
        "    for f in fields:\n"
        "        a, b = getattr(net, f), getattr(ref, f)\n"
        "        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), (name, n, f)\n"
        "    assert net.name == ref.name == f'{name}(num_agents={n})'\n"
        "    assert net.is_connected and ref.is_connected\n"
        "    lap, adj, spec = dense[(name, n)]\n"
        "    assert lap.tobytes() == ref.laplacian(sparse=True).toarray().tobytes()\n"
        "    assert adj.tobytes() == ref.adjacency(sparse=True).toarray().tobytes()\n"
        "    want = ref.spectrum()\n"
        "    assert spec.eigenvalues.tobytes() == want.eigenvalues.tobytes()\n"
        "    assert spec.phi.tobytes() == want.phi.tobytes()\n"
        "make_network('grid', rows=2, cols=3)\n"
    )
