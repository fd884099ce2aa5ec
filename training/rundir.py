"""Run folders: one folder belongs to one run.

Every command that writes results (``train``, ``evaluate``, ``compare``, ``verify``,
``simulate``) claims its output folder through :func:`claim_run_folder`
*after* its arguments have been validated and *before* it writes anything.
The rules:

* A folder that does not exist, or is empty, is created and claimed: a
  marker ``run.json`` records the command (``kind``), a fresh ``run_id`` and
  the run's *identity* (the settings that make two runs the same run, e.g.
  scenario, algorithm and number of envs for ``train``).
* A non-empty folder is refused, unless

  - ``resume=True`` (``--resume``): the folder must hold a ``run.json`` of
    the same kind whose identity equals this run's; the ``run_id`` is kept
    and nothing is deleted. A mismatch is a :class:`RunFolderError` that
    lists the differing fields, and nothing in the folder changes.
  - ``overwrite=True`` (``--overwrite``): the folder must hold a
    ``run.json`` (it is a consensus-env run folder); what ``run.json``
    lists as the run's is deleted and the folder is claimed afresh
    (:func:`training.run_manifest.clear_listed`).  The rule: a listed file
    goes; inside a folder the tool made (``compare``'s ``train/``, a
    TensorBoard log, ``checkpoints/``, BenchMARL's folder) a file goes when
    a manifest lists it or it bears one of the tool's output names
    (``model.zip``, ``best_model.zip``, ``events.out.tfevents.*``, ...,
    :data:`training.run_manifest.TOOL_OUTPUTS`, or the library's patterns
    the folder was declared with), so a killed run's unlisted outputs go
    too; every other file stays (a notebook saved beside the results or
    into ``train/``), folders are removed only once empty, and the files
    kept are named on stderr (:attr:`RunFolder.kept`).  A folder without
    ``run.json`` is never touched, unless it lies inside a run folder this
    process holds (a learner's folder of ``compare``): it is that run's, and
    it is claimed with nothing deleted.
* A lock (``.lock``, ``fcntl.flock``) is held while the run writes; a second
  writer gets a :class:`RunFolderError` naming the process that holds it.
  The operating system drops the lock when the process dies, so a crashed or
  killed run never leaves a stale lock.  A refused claim leaves nothing
  behind: the lock file and any folder it created go again.
* While the folder is held, every file written through
  :mod:`training.outputs` is listed in ``run.json`` as it is written (with
  the SHA-256 of each pickle), and so is a path the tool declares before a
  library writes it (:func:`training.outputs.record_output`: TensorBoard's
  folder, SB3's evaluation log, a learning curve, BenchMARL's folder), so a
  killed run's list is complete too.  A run folder claimed inside a held one
  (``compare``'s ``train/``) is listed in the outer ``run.json`` at once, as
  a folder of the tool's.  When the run ends (:meth:`RunFolder.release`) the
  files that appeared in its declared folders under its output names are
  listed; nothing else is: a file a user saves into the folder while the run
  writes is the user's.
* Names that come from files (a scenario's or a sweep's ``name``) become one
  path component through :func:`path_component`; :func:`inside` checks that a
  path stays under its root.

What the standard library lacks: :mod:`tempfile` and :mod:`pathlib` give no
"claim a folder for one run" primitive; ``fcntl.flock`` is the lock
(advisory, released by the kernel when the holder exits).
"""

from __future__ import annotations

import json
import os
import re
import sys
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from training import outputs
from training.run_manifest import (
    LOCK_NAME,
    MARKER,
    RunFolderError,
    clear_listed,
    is_tool_output,
    read_marker,
    write_marker,
)

__all__ = [
    "LOCK_NAME",
    "MARKER",
    "RunFolder",
    "RunFolderError",
    "claim_run_folder",
    "inside",
    "json_safe",
    "path_component",
    "strict_json_dumps",
]

#: The commands that take ``--resume`` (the others are only told of ``--overwrite``).
RESUMABLE_KINDS = frozenset({"train", "sweep", "compare"})

try:  # POSIX
    import fcntl
except ImportError:  # pragma: no cover - Windows: O_EXCL fallback below
    fcntl = None  # type: ignore[assignment]


def path_component(name: Any, *, what: str = "name") -> str:
    """``name`` as one safe path component.

    Characters outside ``[A-Za-z0-9._-]`` become ``_``; leading dots are
    dropped, with leading ``_`` (so ``..`` and hidden names cannot arise); the result is at most
    100 characters.

    Raises
    ------
    TypeError
        ``name`` is not a string.
    ValueError
        Nothing usable is left (e.g. ``"/"``, ``".."``).
    """
    if not isinstance(name, str):
        raise TypeError(f"{what} must be a string, found {type(name).__name__}")
    text = re.sub(r"[^A-Za-z0-9._-]+", "_", name).lstrip("._")[:100].rstrip("_")
    if not text or set(text) <= {".", "_"}:
        raise ValueError(
            f"{what} {name!r} gives no usable folder name; expected letters, digits, '.', '_' "
            "or '-'"
        )
    return text


def inside(root: Path, path: Path, *, what: str = "output") -> Path:
    """``path`` resolved, after checking it lies under ``root``.

    Raises
    ------
    ValueError
        ``path`` escapes ``root`` (``..`` components, absolute paths, links).
    """
    r, p = Path(root).resolve(), Path(path).resolve()
    if p != r and r not in p.parents:
        raise ValueError(f"{what} {path} would be written outside {root}")
    return p


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str, sort_keys=True))


class RunFolder:
    """A claimed run folder; release it with :meth:`release` (or ``with``).

    Leaving a ``with`` block by an exception before anything but the marker
    was written (a late validation error) undoes the claim: the marker goes,
    and so does the folder if the claim created it, so a corrected rerun is
    not refused.
    """

    def __init__(
        self,
        path: Path,
        run_id: str,
        resumed: bool,
        lock_fd: int | None,
        created: Path | None = None,
        marker: dict[str, Any] | None = None,
    ) -> None:
        self.path = path
        #: ``path`` made absolute at the claim (a later ``chdir`` does not move it).
        self.root = path.absolute()
        self.run_id = run_id
        self.resumed = resumed
        self._fd = lock_fd
        self._created = created
        self._marker = dict(marker or {"run_id": run_id})
        self._marker.setdefault("files", [])
        self._marker.setdefault("sha256", {})
        self._marker.setdefault("dirs", {})
        #: The files kept by ``--overwrite`` (not the tool's), relative to the folder.
        self.kept: list[str] = []
        self._dir_before: dict[str, set[Path]] = {}
        self._before = {e.name for e in path.iterdir()} if lock_fd is not None else set()
        if lock_fd is not None:
            outputs._ACTIVE.append(self)

    @property
    def files(self) -> list[str]:
        """The entries (paths relative to the folder) this run and its earlier parts wrote."""
        return list(self._marker["files"])

    def record(self, path: Path, *, digest: str | None = None) -> None:
        """List ``path`` (inside the folder) in ``run.json``, with a pickle's SHA-256."""
        rel = Path(path).absolute().relative_to(self.root).as_posix()
        files, hashes = self._marker["files"], self._marker["sha256"]
        if rel in files and hashes.get(rel) == digest:
            return
        if rel not in files:
            files.append(rel)
        if digest is not None:
            hashes[rel] = digest
        else:
            hashes.pop(rel, None)
        write_marker(self.path, self._marker)

    def record_dir(self, path: Path, patterns: tuple[str, ...] | list[str] = ()) -> None:
        """List the folder ``path`` as one the tool fills (``dirs``: the name
        ``patterns`` of the files a library writes into it; see
        :mod:`training.run_manifest`)."""
        p = Path(path).absolute()
        rel = p.relative_to(self.root).as_posix()
        dirs = self._marker["dirs"]
        merged = sorted({*dirs.get(rel, []), *patterns})
        if rel in self._marker["files"] and dirs.get(rel) == merged:
            return
        if rel not in self._marker["files"]:
            self._marker["files"].append(rel)
        dirs[rel] = merged
        self._dir_before.setdefault(rel, set(_files_under(p)))
        write_marker(self.path, self._marker)

    def list_new_outputs(self) -> None:
        """List the files that appeared in the folders of ``dirs`` since they were
        declared and that are named as the tool's or the library's outputs
        (never a file of another name: a user's); a run folder inside lists its own."""
        for rel, patterns in list(self._marker["dirs"].items()):
            folder = self.root / rel
            if not folder.is_dir() or (folder / MARKER).is_file():
                continue
            before = self._dir_before.get(rel, set())
            for f in sorted(set(_files_under(folder)) - before):
                if is_tool_output(f.name, patterns) and not f.name.startswith("."):
                    digest = None
                    if f.suffix in outputs.PICKLE_SUFFIXES:
                        digest = outputs.sha256_of(f)
                    self.record(f, digest=digest)

    def _undo_claim(self) -> None:
        if self.resumed:
            return
        names = {e.name for e in self.path.iterdir()} - self._before
        wrote = any((self.root / rel).exists() for rel in self._marker["files"])
        if wrote or not names <= {MARKER, LOCK_NAME}:
            return
        (self.path / MARKER).unlink(missing_ok=True)
        if self._created is not None:
            (self.path / LOCK_NAME).unlink(missing_ok=True)
            _remove_created(self.path, self._created)

    def release(self) -> None:
        """List what the run's libraries added, then drop the lock (the lock file
        stays; it is not content).

        Files that appeared in the folders the run declared (``dirs``) under
        the names of the tool's outputs are listed now (:meth:`list_new_outputs`);
        nothing else is: a file a user saved into the folder meanwhile is not
        the run's.
        """
        if self in outputs._ACTIVE:
            outputs._ACTIVE.remove(self)
            try:
                self.list_new_outputs()
            except OSError:  # a vanished folder or a full disk: keep what is listed
                pass
        if self._fd is not None:
            if fcntl is not None:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
            if fcntl is None:  # pragma: no cover - O_EXCL fallback
                (self.path / LOCK_NAME).unlink(missing_ok=True)

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            if exc_type is not None:
                self._undo_claim()
        finally:
            self.release()


def _files_under(folder: Path) -> list[Path]:
    """The files (and links) under ``folder``, not following links."""
    found = []
    for here, _, names in os.walk(folder):
        found.extend(Path(here, n).absolute() for n in names)
    return found


def _lock(path: Path, arg: str) -> int:
    lock = path / LOCK_NAME
    if fcntl is None:  # pragma: no cover - Windows
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_RDWR)
        except FileExistsError:
            raise RunFolderError(
                f"{arg}: {path} is locked by another run ({lock} exists)"
            ) from None
    else:
        fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise RunFolderError(
                f"{arg}: {path} is in use by another run (pid {holder}); wait for it to "
                "finish or choose another folder"
            ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, str(os.getpid()).encode(), 0)
    return fd


def _differences(saved: Mapping[str, Any], now: Mapping[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(saved) | set(now)):
        a, b = saved.get(k), now.get(k)
        if a == b:
            continue
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out.extend(_differences(a, b, f"{prefix}{k}."))
        else:
            out.append(f"{prefix}{k}: folder has {a!r}, this run has {b!r}")
    return out


def claim_run_folder(
    path: str | Path,
    *,
    kind: str,
    identity: Mapping[str, Any],
    resume: bool = False,
    overwrite: bool = False,
    arg: str = "--out",
    resumable: bool | None = None,
) -> RunFolder:
    """Claim ``path`` for one run; see the module docstring.

    Parameters
    ----------
    path : path
        The run folder.
    kind : str
        The command (``"train"``, ``"compare"``, ...); a folder of another
        kind is never resumed.
    identity : mapping
        JSON-able settings that must match on ``resume``.
    resume, overwrite : bool
        Continue the run in ``path`` / replace it (mutually exclusive).
    arg : str
        The argument named in error messages.
    resumable : bool, optional
        Whether the command has ``--resume``; default: ``kind`` is one of
        :data:`RESUMABLE_KINDS`.  A refusal names only the options the
        command has.

    Returns
    -------
    RunFolder
        Holding the lock; ``resumed`` says whether an earlier run continues.
        A folder claimed inside another held run folder is listed in that
        run's ``run.json`` at once (its own ``run.json`` lists its files).

    Raises
    ------
    RunFolderError
        (a ``ValueError``) the folder is not a folder, holds another run or
        is locked.
    FileNotFoundError
        ``resume`` finds no run to continue.
    """
    if resume and overwrite:
        raise RunFolderError("--resume and --overwrite exclude each other")
    path = Path(path)
    ident = _jsonable(dict(identity))
    _check_claimable(path, arg, resume)
    created = None
    for candidate in (path, *path.parents):
        if candidate.exists():
            break
        created = candidate
    lock_existed = (path / LOCK_NAME).exists()
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd = _lock(path, arg)
    except PermissionError as exc:
        _leave_nothing(path, created, lock_existed, None)
        raise RunFolderError(f"{arg}: cannot write to {path}: {exc.strerror}") from None
    except BaseException:
        _leave_nothing(path, created, True, None)
        raise
    try:
        folder = _claim_locked(path, kind, ident, resume, overwrite, arg, resumable, fd, created)
    except BaseException:
        _leave_nothing(path, created, lock_existed, fd)
        raise
    outputs.record_output(path, is_dir=True)  # in the run folder around it, if any
    return folder


def _check_claimable(path: Path, arg: str, resume: bool) -> None:
    """Refuse a path that is no folder, under a non-folder, or (``resume``) holds no run."""
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"{arg}: {path} exists and is not a folder")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise RunFolderError(f"{arg}: {parent} (a parent of {path}) is not a folder")
    if resume and (not path.is_dir() or read_marker(path, arg) is None):
        raise FileNotFoundError(
            f"--resume: {path} holds no run to continue (no {MARKER}, no complete checkpoint); "
            "start it without --resume"
        )


def _claim_locked(
    path: Path,
    kind: str,
    ident: dict[str, Any],
    resume: bool,
    overwrite: bool,
    arg: str,
    resumable: bool | None,
    fd: int,
    created: Path | None,
) -> RunFolder:
    """The claim once the lock is held: resume, refuse, or clear and mark the folder."""
    content = [e for e in path.iterdir() if e.name != LOCK_NAME]
    marker = read_marker(path, arg) if content else None
    if marker is not None and marker.get("kind") != kind:
        raise RunFolderError(
            f"{arg}: {path} holds a {marker.get('kind')!r} run, not a {kind!r} run; "
            "choose another folder"
        )
    if resume:
        assert marker is not None  # checked before the lock; re-read now
        diff = _differences(marker.get("identity", {}), ident)
        if diff:
            raise RunFolderError(
                f"--resume: {path} holds another run ({'; '.join(diff)}); resume with the "
                "same settings or choose another --out"
            )
        return RunFolder(path, str(marker["run_id"]), True, fd, marker=marker)
    if content:
        if not overwrite:
            hint = (
                "pass --resume to continue it, --overwrite to replace it"
                if (kind in RESUMABLE_KINDS if resumable is None else resumable)
                else "pass --overwrite to replace it"
            )
            raise RunFolderError(
                f"{arg}: {path} is not empty"
                + (" (it holds an earlier run)" if marker else "")
                + f"; {hint}, or choose another folder"
            )
        if marker is None and not _inside_held_run(path):
            raise RunFolderError(
                f"--overwrite: {path} is not a consensus-env run folder (no {MARKER}); "
                "it is left alone, choose another folder"
            )
        if marker is not None:  # else: a folder of the held run around it, nothing listed
            clear_listed(path, marker, arg)
    run_id = uuid.uuid4().hex[:12]
    new = {"kind": kind, "run_id": run_id, "identity": ident, "files": [], "sha256": {}}
    new["dirs"] = {}
    write_marker(path, new)
    folder = RunFolder(path, run_id, False, fd, created, marker=new)
    if content:
        _report_kept(folder, path, arg)
    return folder


def _inside_held_run(path: Path) -> bool:
    """Whether ``path`` lies inside a run folder this process holds (a learner's
    folder of ``compare``, which its ``--overwrite`` cleared and may have left a
    user's file in)."""
    p = path.absolute()
    return any(f.root in p.parents for f in outputs._ACTIVE)


def _report_kept(folder: RunFolder, path: Path, arg: str) -> None:
    """Tell the user which files ``--overwrite`` left (not the tool's) in ``path``."""
    root = path.absolute()
    kept = sorted(
        p.relative_to(root).as_posix()
        for p in _files_under(path)
        if p.name not in (MARKER, LOCK_NAME)
    )
    folder.kept = kept
    if kept:
        shown = ", ".join(kept[:10]) + (f" and {len(kept) - 10} more" if len(kept) > 10 else "")
        print(
            f"{arg}: --overwrite kept {len(kept)} file(s) in {path} that the earlier run did "
            f"not write: {shown}",
            file=sys.stderr,
        )


def _leave_nothing(path: Path, created: Path | None, lock_existed: bool, fd: int | None) -> None:
    """Undo a refused claim: drop the lock, and the lock file and folders it created."""
    if fd is not None:
        if not lock_existed:
            (path / LOCK_NAME).unlink(missing_ok=True)  # still ours: we hold the lock
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
    if created is not None:
        _remove_created(path, created)


def _remove_created(path: Path, created: Path) -> None:
    """Remove ``path`` and its parents up to ``created`` (the first folder the claim
    made), each only while it is empty."""
    top, here = created.absolute(), path.absolute()
    while True:
        try:
            here.rmdir()
        except OSError:
            break
        if here == top:
            break
        here = here.parent


def json_safe(value: Any) -> Any:
    """``value`` with non-finite floats made strict JSON.

    ``NaN`` becomes ``null``; ``+inf`` / ``-inf`` become the strings
    ``"inf"`` / ``"-inf"`` (Python's ``json`` would write the bare tokens
    ``NaN`` and ``Infinity``, which strict readers reject).  NumPy scalars
    and arrays become Python numbers and lists.
    """
    import math

    import numpy as np

    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def strict_json_dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps(json_safe(obj))``: never a bare ``NaN`` or ``Infinity``."""
    kwargs.pop("default", None)
    return json.dumps(json_safe(obj), allow_nan=False, default=_default, **kwargs)


def _default(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.generic | np.ndarray):
        return json_safe(value)
    return str(value)
