"""The README's PettingZoo example runs as written (PettingZoo's battery, unmodified)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

README = Path(__file__).resolve().parents[2] / "README.md"


def readme_block(heading: str) -> str:
    """The first ```python block after the line ``heading`` of the README."""
    text = README.read_text(encoding="utf-8")
    start = text.index(f"\n{heading}\n")
    match = re.compile(r"```python\n(.*?)```", re.S).search(text, start)
    assert match is not None, f"no python block after {heading!r} in {README}"
    return match.group(1)


def test_readme_pettingzoo_block_runs_as_written(run_unmodified: Any) -> None:
    code = readme_block("### PettingZoo")
    assert "parallel_api_test(env" in code
    run_unmodified(exec, compile(code, f"{README}:PettingZoo", "exec"), {"__name__": "readme"})
