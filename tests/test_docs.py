"""Every code block of README.md and docs/*.md runs as written, in order.

The blocks of one page run in one fresh folder, one after another, as a user
pastes them: Python blocks share one namespace (in this process), shell
blocks run in ``bash`` with ``CONSENSUS_ENV_SMOKE=1`` set, which caps every
``consensus-env`` command's budget, steps and episodes (``training.cli``), so
the text stays what a user types.  The set-up command ``pip install ...`` of
a block is the one thing not repeated: the suite runs in the environment it
installs, and a test below checks that the packages those lines name import.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^(<!-- test: slow -->\n)?```(\w*)\n(.*?)^```", re.S | re.M)
PIP = re.compile(r"^pip install (-e )?(\S+)\s*(&&\s*)?")


def blocks(page: Path, *, slow: bool | None = None) -> list[tuple[str, str]]:
    """The ``(language, text)`` of each fenced block of ``page``, in order.

    A block right after the line ``<!-- test: slow -->`` (minutes of work, and
    nothing later depends on it) belongs to the ``slow`` tier: ``slow=False``
    leaves it out, ``slow=True`` keeps only such blocks, ``None`` keeps all.
    """
    found = FENCE.finditer(page.read_text())
    return [(m.group(2), m.group(3)) for m in found if slow is None or bool(m.group(1)) == slow]


def shell_commands(text: str) -> list[str]:
    """The commands of a shell block (continuations joined, comments kept)."""
    return [c.strip() for c in text.replace("\\\n", " ").splitlines() if c.strip()]


def without_install(cmd: str) -> str:
    """``cmd`` without a leading ``pip install <spec> &&`` (the suite's own set-up)."""
    return PIP.sub("", cmd, count=1).strip()


def test_every_page_has_blocks_and_the_parser_finds_them() -> None:
    langs = [lang for lang, _ in blocks(ROOT / "README.md")]
    assert langs.count("bash") >= 4 and langs.count("python") >= 4, langs
    assert without_install("pip install -e . && consensus-env compare") == "consensus-env compare"
    assert without_install('pip install -e ".[ray]"') == ""


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_code_blocks_run_as_written(page: Path, tmp_path: Path, monkeypatch) -> None:
    run_blocks(page, blocks(page, slow=False), tmp_path, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_slow_code_blocks_run_as_written(page: Path, tmp_path: Path, monkeypatch) -> None:
    run_blocks(page, blocks(page, slow=True), tmp_path, monkeypatch)


def run_blocks(page: Path, found: list[tuple[str, str]], tmp_path: Path, monkeypatch) -> None:
    """Run ``found`` (blocks of ``page``) in order in ``tmp_path`` (module docstring)."""
    monkeypatch.chdir(tmp_path)
    # Paths in the text are relative to a checkout (training/hyperparams/...).
    for name in ("training",):
        (tmp_path / name).symlink_to(ROOT / name)
    env = {**os.environ, "CONSENSUS_ENV_SMOKE": "1", "MPLBACKEND": "Agg"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    namespace: dict = {"__name__": "__doc__"}
    main = ROOT / "README.md"
    before = {p.name for p in ROOT.iterdir()}
    for i, (lang, text) in enumerate(found):
        if lang == "python":
            exec(compile(text, f"{page.name}[block {i}]", "exec"), namespace)
        elif lang == "bash":
            for cmd in shell_commands(text):
                if page == main and cmd.startswith("pip install") and "pytest" in cmd:
                    continue  # the test command itself: this suite is its run
                cmd = without_install(cmd)
                if not cmd:
                    continue
                t0 = time.perf_counter()
                res = subprocess.run(
                    ["bash", "-c", cmd],
                    env=env,
                    capture_output=True,
                    text=True,
                    timeout=600,
                    stdin=subprocess.DEVNULL,
                )
                assert res.returncode == 0, f"{page.name}: {cmd}\n{res.stdout}\n{res.stderr}"
                print(f"{time.perf_counter() - t0:6.1f} s  {cmd}")
        elif lang:
            pytest.fail(f"{page.name}: block {i} in {lang!r}; the test runs python and bash")
    written = {p.name for p in ROOT.iterdir()} - before
    assert not written, f"commands of {page.name} wrote into the checkout: {written}"


def test_the_extras_that_the_pages_install_are_importable() -> None:
    import importlib.util

    modules = {
        "zoo": "rl_zoo3",
        "contrib": "sb3_contrib",
        "marl": "torchrl",
        "search": "cmaes",
        "ray": "ray",
        "numba": "numba",
    }
    for page in PAGES:
        for _, text in blocks(page):
            for extra in re.findall(r"\.\[([\w,]+)\]", text):
                for name in extra.split(","):
                    if name in modules:
                        spec = importlib.util.find_spec(modules[name])
                        assert spec is not None, f"{page.name}: extra {name!r} not installed"
    assert sys.version_info >= (3, 11)
