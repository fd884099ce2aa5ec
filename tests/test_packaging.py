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


BUILD = """
import sys
from setuptools import build_meta
out = sys.argv[1]
sdist = build_meta.build_sdist(out)
wheel = build_meta.build_wheel(out)
print("BUILT", sdist, wheel)
"""


def test_sdist_and_wheel_carry_the_license_and_py_typed(tmp_path: Path) -> None:
    """PEP 639 metadata (SPDX ``MIT``, the LICENSE file) and PEP 561 ``py.typed`` markers."""
    pytest.importorskip("setuptools")
    import tarfile
    import zipfile
    from email.parser import Parser

    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("consensus_env", "agents", "training"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    dist = tmp_path / "dist"
    dist.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", BUILD, str(dist)],
        capture_output=True,
        text=True,
        cwd=src,
        check=False,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "License classifiers are deprecated" not in proc.stderr
    assert "project.license` as a TOML table is deprecated" not in proc.stderr
    built = [line for line in proc.stdout.splitlines() if line.startswith("BUILT ")]
    _, sdist_name, wheel_name = built[-1].split()

    with tarfile.open(dist / sdist_name) as tar:
        members = {m.split("/", 1)[1] for m in tar.getnames() if "/" in m}
        top = tar.getnames()[0].split("/")[0]
        pkg_info = tar.extractfile(f"{top}/PKG-INFO").read().decode()  # type: ignore[union-attr]
    assert "LICENSE" in members
    for pkg in ("consensus_env", "agents", "training"):
        assert f"{pkg}/py.typed" in members, sorted(members)[:20]
    meta = Parser().parsestr(pkg_info)
    assert meta["License-Expression"] == "MIT"
    assert meta.get_all("License-File") == ["LICENSE"]

    with zipfile.ZipFile(dist / wheel_name) as whl:
        names = set(whl.namelist())
        dist_info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))
        wheel_meta = Parser().parsestr(whl.read(f"{dist_info}/METADATA").decode())
    for pkg in ("consensus_env", "agents", "training"):
        assert f"{pkg}/py.typed" in names
    assert f"{dist_info}/licenses/LICENSE" in names
    assert wheel_meta["License-Expression"] == "MIT"
    assert "MIT License" in (ROOT / "LICENSE").read_text(encoding="utf-8")
