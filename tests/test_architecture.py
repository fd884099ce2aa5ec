"""The layer rules of docs/architecture.md, checked on the import graph.

The graph is read with :mod:`ast` from the source of ``consensus_env``, ``agents``
and ``training`` (nothing is imported): every ``import`` and ``from ... import``
anywhere in a module counts, inside functions and under ``TYPE_CHECKING`` too.
An edge goes to the most specific module the statement names (``from a.b import
c`` is an edge to ``a.b.c`` when that is a module, else to ``a.b``).  The ``## Files``
tree of docs/architecture.md must list every module and only modules that exist.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("consensus_env", "agents", "training")

#: path -> layer (lower layers never import higher ones); the table of
#: docs/architecture.md, which test_the_documented_table_is_this_one compares.
LAYERS: dict[str, int] = {
    "consensus_env/constants.py": 0,
    "consensus_env/errors.py": 0,
    "consensus_env/safe_yaml.py": 0,
    "consensus_env/lazy.py": 0,
    "consensus_env/plotting.py": 0,
    "consensus_env/model/": 1,
    "consensus_env/sim/": 2,
    "consensus_env/exact/": 3,
    "consensus_env/theory/": 3,
    "consensus_env/open_problems/": 4,
    "consensus_env/scenario/": 5,
    "consensus_env/envs/": 6,
    "consensus_env/verify/": 7,
    "consensus_env/__init__.py": 8,
    "agents/": 9,
    "training/*.py": 10,
    "training/learners/": 11,
    "training/compare/": 12,
    "training/sweeps/": 13,
    "training/benchmark/": 14,
    "training/cli.py": 15,
    "training/__init__.py": 16,
}


def modules(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file of :data:`PACKAGES` under ``root``."""
    found = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module -> the modules of :data:`PACKAGES` it imports (itself excluded)."""
    mods = modules(root)

    def known(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets: set[str | None] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets.update(known(alias.name) for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    source = ".".join([*base, *([node.module] if node.module else [])])
                else:
                    source = node.module or ""
                for alias in node.names:
                    full = f"{source}.{alias.name}"
                    targets.add(full if full in mods else known(source))
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[v] = min(low[v], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def layer_of(path: str, layers: Mapping[str, int] = LAYERS) -> int | None:
    """The layer of a file path (relative, with ``/``): its longest matching table entry."""
    best, best_len = None, -1
    for entry, layer in layers.items():
        if entry.endswith("/"):
            hit = path.startswith(entry)
        elif entry.endswith("/*.py"):
            hit = "/" not in path[len(entry) - 4 :] and path.startswith(entry[:-4])
        else:
            hit = path == entry
        if hit and len(entry) > best_len:
            best, best_len = layer, len(entry)
    return best


def layer_violations(root: Path, layers: Mapping[str, int] = LAYERS) -> list[str]:
    """Every module without a layer, and every import from a lower layer to a higher one."""
    mods = modules(root)
    rank = {m: layer_of(p.relative_to(root).as_posix(), layers) for m, p in mods.items()}
    out = [f"{m} ({mods[m].relative_to(root)}) has no layer" for m, r in rank.items() if r is None]
    for m, targets in import_graph(root).items():
        for t in sorted(targets):
            if rank[m] is not None and rank[t] is not None and rank[t] > rank[m]:
                out.append(f"{m} (layer {rank[m]}) imports {t} (layer {rank[t]})")
    return out


def documented_layers(doc: Path) -> dict[str, int]:
    """The ``| layer | `path` | job |`` rows of the table in ``doc``."""
    rows = re.findall(r"^\|\s*(\d+)\s*\|\s*`([^`]+)`\s*\|", doc.read_text(), flags=re.M)
    return {path: int(layer) for layer, path in rows}


#: Column at which the descriptions of the Files tree of docs/architecture.md start.
DESCRIPTION_COLUMN = 28


def documented_files(text: str, root: Path) -> set[str]:
    """Every path the ``## Files`` tree of ``text`` (docs/architecture.md) lists.

    A line indented less than :data:`DESCRIPTION_COLUMN` starts an entry: its first
    word is a path relative to the folder entry above it with less indentation.
    A folder entry's description (its line and the continuation lines below it)
    may list modules too (``base.py (...)``): relative to that folder, or to its
    parent when only that file exists (``theory/__init__.py`` under ``theory/``).
    """
    block = re.search(r"^## Files\n.*?^```\n(.*?)^```", text, flags=re.M | re.S)
    if block is None:
        raise AssertionError("docs/architecture.md: no ``` block under '## Files'")
    stack: list[tuple[int, str]] = []
    listed: set[str] = set()
    folder: str | None = None
    for line in block.group(1).splitlines():
        rest = line.lstrip(" ")
        indent = len(line) - len(rest)
        if rest and indent < DESCRIPTION_COLUMN:
            name, _, rest = rest.partition(" ")
            while stack and stack[-1][0] >= indent:
                stack.pop()
            path = (stack[-1][1] if stack else "") + name
            listed.add(path)
            folder = path if name.endswith("/") else None
            if folder is not None:
                stack.append((indent, path))
        if folder is not None:
            parent = folder[: folder.rstrip("/").rfind("/") + 1]
            for token in re.findall(r"[\w/]+\.py\b", rest):
                near, far = folder + token, parent + token
                far_only = (root / far).exists() and not (root / near).exists()
                listed.add(far if far_only else near)
    return listed


def files_section_mismatches(root: Path, text: str) -> list[str]:
    """Every module of :data:`PACKAGES` (but ``__init__.py``) the Files tree does not list,
    and every ``.py`` path it lists that does not exist."""
    listed = documented_files(text, root)
    present = {p.relative_to(root).as_posix() for p in modules(root).values()}
    out = [f"{m} is not listed" for m in sorted(present - listed) if not m.endswith("__init__.py")]
    out += [
        f"{m} is listed but does not exist"
        for m in sorted(listed)
        if m.endswith(".py") and not (root / m).exists()
    ]
    return out


def test_no_import_cycle() -> None:
    assert cycles(import_graph(ROOT)) == []


def test_no_import_from_a_lower_layer_to_a_higher_one() -> None:
    assert layer_violations(ROOT) == []


def test_the_documented_table_is_this_one() -> None:
    assert documented_layers(ROOT / "docs" / "architecture.md") == LAYERS


def test_every_table_entry_names_something() -> None:
    for entry in LAYERS:
        target = ROOT / entry.removesuffix("*.py")
        assert target.exists(), entry


def test_the_files_section_lists_every_module() -> None:
    text = (ROOT / "docs" / "architecture.md").read_text()
    assert files_section_mismatches(ROOT, text) == []


# The checks themselves must be able to fail: a graph with a cycle, a back arrow,
# an unassigned module, type-checking and function-level imports.
def _tree(tmp_path: Path, files: Mapping[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


def test_a_cycle_through_type_checking_and_local_imports_is_found(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "consensus_env/envs/__init__.py": "",
            "consensus_env/envs/a.py": "def f():\n    from consensus_env.envs import b\n",
            "consensus_env/envs/b.py": (
                "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                "    from consensus_env.envs.a import f\n"
            ),
        },
    )
    assert cycles(import_graph(root)) == [["consensus_env.envs.a", "consensus_env.envs.b"]]


def test_a_back_arrow_and_an_unassigned_module_are_found(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "consensus_env/model/__init__.py": "",
            "consensus_env/model/network.py": "from consensus_env.envs.core import X\n",
            "consensus_env/envs/__init__.py": "",
            "consensus_env/envs/core.py": "from .. import model\n",
            "consensus_env/stray.py": "",
        },
    )
    found = layer_violations(root)
    assert any(
        "model.network (layer 1) imports consensus_env.envs.core (layer 6)" in v for v in found
    )
    assert any("consensus_env.stray" in v and "no layer" in v for v in found)
    assert not any("envs.core (layer 6) imports" in v for v in found)  # downward is allowed


@pytest.mark.parametrize(
    ("path", "layer"),
    [
        ("training/stats.py", 10),
        ("training/cli.py", 15),
        ("training/__init__.py", 16),
        ("training/learners/sb3.py", 11),
        ("consensus_env/__init__.py", 8),
        ("consensus_env/sim/backends/ops.py", 2),
    ],
)
def test_the_longest_entry_wins(path: str, layer: int) -> None:
    assert layer_of(path) == layer


def test_a_module_missing_from_the_files_section_is_found(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "consensus_env/sim/__init__.py": "",
            "consensus_env/sim/euler.py": "",
            "consensus_env/sim/backends/__init__.py": "",
            "consensus_env/sim/backends/ops.py": "",
            "consensus_env/theory/__init__.py": "",
            "consensus_env/theory/setting.py": "",
            "agents/base.py": "",
            "agents/robust.py": "",
        },
    )
    text = (
        "## Files\n\nthe tree\n\n```\n"
        "consensus_env/              the library\n"
        "  sim/\n"
        "    euler.py                the loop\n"
        "    backends/ops.py         the back ends\n"
        "  theory/                   every theorem (re-exported by theory/__init__.py),\n"
        "                            setting.py (the setting)\n"
        "agents/                     policies: base.py (the protocol), gone.py (stale)\n"
        "```\n"
    )
    assert files_section_mismatches(root, text) == [
        "agents/robust.py is not listed",
        "agents/gone.py is listed but does not exist",
    ]
