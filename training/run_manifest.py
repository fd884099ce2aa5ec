"""A run folder's manifest (``run.json``) and what ``--overwrite`` deletes by it.

The manifest lists, relative to the run folder,

* ``files``: every file the run wrote, and every folder it made (a folder
  the tool fills, such as a TensorBoard log, or a run folder claimed
  inside this one, such as ``compare``'s ``train/``);
* ``dirs``: for each such folder, the name patterns (:mod:`fnmatch`) of the
  files a library writes into it under names the tool does not choose
  (BenchMARL's experiment files, Ray Tune's trial files);
* ``sha256``: the hash of each pickle.

:func:`clear_listed` deletes by that list, and nothing else:

1. a listed file is deleted;
2. in a listed folder, a file is deleted when a manifest lists it (the
   folder's own ``run.json`` when it is a run folder, deleted by the same
   rule), when its name is one of the tool's output names
   (:data:`TOOL_OUTPUTS`: ``model.zip``, ``best_model.zip``, checkpoints,
   ``evaluations.npz``, TensorBoard's ``events.out.tfevents.*``, SB3's
   ``*.monitor.csv``, temporary files...), or when it matches the folder's
   ``dirs`` patterns.  A run killed before it listed a file still loses it
   on ``--overwrite``; a stale ``best_model.zip`` is never evaluated as the
   new run's;
3. any other file is kept (a notebook saved into ``train/``), and so is
   every folder that still holds one; a run folder that keeps a user's file
   keeps its ``run.json`` with an empty list, so the tool can claim it again;
4. folders emptied by 1-3 are removed.

At the top of the run folder only rule 1 applies (and temporary files of
the tool, named ``.<name>.tmp-<pid>...``, go): a file the tool did not list
there is the user's.  What is kept is returned, so the caller can say so.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Any

__all__ = [
    "LOCK_NAME",
    "MARKER",
    "RAY_TUNE_FILES",
    "TOOL_OUTPUTS",
    "RunFolderError",
    "clear_listed",
    "is_tool_output",
    "read_marker",
    "write_marker",
]

#: The marker file of a run folder.
MARKER = "run.json"
#: The lock file (never counted as content).
LOCK_NAME = ".lock"
#: Temporary files of the tool's atomic writes (left by a killed run).
TEMP_PATTERNS = (".*.tmp-*", ".*.tmp")
#: The names of the files the tool and the libraries it drives write inside the
#: tool's own folders (SB3, its callbacks and checkpoints, TensorBoard, the
#: learners' curves and weights, sweep trial records).
TOOL_OUTPUTS = (
    "model.zip",
    "best_model.zip",
    "best_model.json",
    "best_tail_model.zip",
    "vecnormalize.pkl",
    "best_model_vecnormalize.pkl",
    "best_tail_model_vecnormalize.pkl",
    "replay_buffer.pkl",
    "state.pkl",
    "done",
    "config.json",
    "policy.json",
    "policy.pt",
    "mappo.pt",
    "best_mappo.pt",
    "train_returns.csv",
    "evaluations.npz",
    "learning_curve.csv",
    "monitor.csv",
    "*.monitor.csv",
    "events.out.tfevents.*",
    "ppo_scaled.yml",
    "metrics.json",
    "traceback.txt",
    *TEMP_PATTERNS,
)


#: The files Ray Tune writes into an experiment folder and its trials' folders.
RAY_TUNE_FILES = (
    "*.json",
    "*.pkl",
    "*.csv",
    "events.out.tfevents.*",
    "error.txt",
    ".validate_storage_marker",
)


class RunFolderError(ValueError):
    """A run folder cannot be used as asked (message names the argument)."""


def is_tool_output(name: str, patterns: tuple[str, ...] | list[str] = ()) -> bool:
    """Whether a file called ``name`` is one of :data:`TOOL_OUTPUTS` or matches ``patterns``."""
    return any(fnmatchcase(name, p) for p in (*TOOL_OUTPUTS, *patterns))


def read_marker(path: Path, arg: str) -> dict[str, Any] | None:
    """``path``'s ``run.json`` (None if there is none).

    Raises
    ------
    RunFolderError
        The file is unreadable or is no marker of this tool.
    """
    marker = path / MARKER
    if not marker.is_file():
        return None
    try:
        data = json.loads(marker.read_text())
    except (OSError, ValueError) as exc:
        raise RunFolderError(f"{arg}: {marker} is unreadable: {exc}") from None
    if not isinstance(data, dict) or "run_id" not in data:
        raise RunFolderError(f"{arg}: {marker} is not a run marker of consensus-env")
    return data


def write_marker(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``path``'s ``run.json`` atomically (temporary file, then rename)."""
    tmp = path / f".{MARKER}.tmp"
    tmp.write_text(json.dumps(dict(data), indent=2))
    os.replace(tmp, path / MARKER)


def _listed(path: Path, marker: Mapping[str, Any], arg: str) -> tuple[list[str], dict]:
    """The manifest's ``files`` and ``dirs``, checked to stay inside ``path``."""
    files = marker.get("files") or []
    dirs = marker.get("dirs") or {}
    ok = isinstance(files, list) and all(isinstance(x, str) for x in files)
    ok = ok and isinstance(dirs, dict)
    ok = ok and all(
        isinstance(v, list) and all(isinstance(p, str) for p in v) for v in dirs.values()
    )
    if not ok:
        raise RunFolderError(f"{arg}: {path / MARKER} has a malformed 'files' or 'dirs' list")
    root = path.resolve()
    for rel in [*files, *dirs]:
        target = path / rel
        if target.is_symlink():
            continue
        resolved = target.resolve()
        if resolved == root or root not in resolved.parents:
            raise RunFolderError(
                f"{arg}: {path / MARKER} lists {rel!r}, outside {path}; nothing was deleted"
            )
    return files, dirs


def clear_listed(path: Path, marker: Mapping[str, Any], arg: str) -> list[Path]:
    """Delete what ``marker`` lists as the run's in ``path`` (module docstring).

    Returns
    -------
    list of Path
        The files left in the folders the run made (the user's), sorted.

    Raises
    ------
    RunFolderError
        The manifest is malformed or lists a path outside ``path`` (then
        nothing is deleted).
    """
    _check_tree(path, marker, arg)
    return _clear(path, marker, arg)


def _inner_marker(folder: Path, arg: str) -> dict[str, Any] | None:
    """The ``run.json`` of a run folder inside (None: none, or not one of this tool's)."""
    try:
        return read_marker(folder, arg) if folder.is_dir() and not folder.is_symlink() else None
    except RunFolderError:
        return None  # its files are judged by name only


def _check_tree(path: Path, marker: Mapping[str, Any], arg: str) -> None:
    """Refuse before deleting anything when a manifest, or one of a run folder inside,
    is malformed or lists a path outside its folder."""
    files, dirs = _listed(path, marker, arg)
    for rel in {*files, *dirs}:
        inner = _inner_marker(path / rel, arg)
        if inner is not None:
            _check_tree(path / rel, inner, arg)


def _clear(path: Path, marker: Mapping[str, Any], arg: str) -> list[Path]:
    files, dirs = _listed(path, marker, arg)
    folders: list[tuple[Path, list[str]]] = []
    for rel in files:
        target = path / rel
        if target.is_dir() and not target.is_symlink():
            folders.append((target, list(dirs.get(rel, []))))
        elif target.exists() or target.is_symlink():
            target.unlink()
    folders += [(path / r, list(p)) for r, p in dirs.items() if r not in files]
    kept: list[Path] = []
    for folder, patterns in folders:
        if folder.is_dir() and not folder.is_symlink():
            kept += _clear_tool_folder(folder, patterns, arg)
    for entry in path.iterdir():
        if entry.is_file() and any(fnmatchcase(entry.name, p) for p in TEMP_PATTERNS):
            entry.unlink()  # a temporary file of a killed atomic write
    _remove_empty_parents(path, [path / rel for rel in [*files, *dirs]])
    return sorted(set(kept))


def _clear_tool_folder(folder: Path, patterns: list[str], arg: str) -> list[Path]:
    """Rules 2-4 of the module docstring in one folder the run made; the files kept."""
    inner = _inner_marker(folder, arg)
    kept = _clear(folder, inner, arg) if inner is not None else []
    for here, subdirs, names in os.walk(folder, topdown=False):
        base = Path(here)
        for name in names:
            if name in (MARKER, LOCK_NAME) and base == folder and inner is not None:
                continue
            if is_tool_output(name, patterns) and name != LOCK_NAME:
                (base / name).unlink()
        for sub in subdirs:
            try:
                (base / sub).rmdir()  # only if empty
            except OSError:
                pass
    left = [
        p
        for p in folder.rglob("*")
        if not p.is_dir() and not (p.parent == folder and p.name in (MARKER, LOCK_NAME))
    ]
    if inner is not None:
        if left:
            emptied = {**inner, "files": [], "dirs": {}, "sha256": {}}
            write_marker(folder, emptied)  # still the tool's run folder, listing nothing
        else:
            (folder / MARKER).unlink(missing_ok=True)
            (folder / LOCK_NAME).unlink(missing_ok=True)
    try:
        folder.rmdir()
    except OSError:
        pass
    return sorted(set(kept) | set(left))


def _remove_empty_parents(root: Path, targets: list[Path]) -> None:
    """Remove the folders between ``root`` and each of ``targets`` that are empty now."""
    top = root.resolve()
    parents = {p for t in targets for p in t.parents if top in p.resolve().parents}
    for parent in sorted(parents, key=lambda p: len(p.parts), reverse=True):
        try:
            parent.rmdir()  # only if empty
        except OSError:
            pass
