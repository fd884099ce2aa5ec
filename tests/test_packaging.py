"""A non-editable install provides the import paths and data files the README uses."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

README_IMPORTS = """
import gymnasium as gym
import consensus_env as ce, agents, training
from consensus_env import theory
from consensus_env.exact import dense as moments
from consensus_env.envs.sb3 import ConsensusVecEnv
from consensus_env.envs.shared_policy import SharedPolicyVecEnv
from consensus_env.verify import run_verification
from agents.baselines import k_star_policy
from training.hyperparams import load_hyperparams
import training.cli, training.rllib_recipe
target = {target!r}
for mod in (ce, agents, training):
    assert mod.__file__.startswith(target), mod.__file__
assert "consensus_env/GainTuning-v0" in gym.registry
assert load_hyperparams("ppo", "consensus_env/GainTuning-v0", None)
assert (__import__("pathlib").Path(training.__file__).parent / "sweeps" / "tiny.yml").is_file()
print("ok")
"""


def test_pip_install_provides_the_readme_import_paths(tmp_path: Path) -> None:
    pytest.importorskip("setuptools")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("consensus_env", "agents", "training"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    target = tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "-q"]
    proc = subprocess.run(
        [*pip, "--target", str(target), str(src)],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    env = {**os.environ, "PYTHONPATH": str(target), "MPLBACKEND": "Agg"}
    run = subprocess.run(
        [sys.executable, "-c", README_IMPORTS.format(target=str(target))],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        check=False,
        timeout=300,
    )
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-3000:]
