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
