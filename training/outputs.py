"""What a run writes: atomic files, the run's list of them, and trusted pickles.

* :func:`atomic_write_text`, :func:`atomic_write_bytes` and :func:`atomic_save`
  write to a temporary file beside the target and ``os.replace`` it into
  place (POSIX ``rename`` is atomic on one file system): a full disk or a
  crash leaves the previous file, or none, never a truncated one.
* Every file written through them inside a claimed run folder
  (:class:`training.rundir.RunFolder`, while it is held) is listed in that
  folder's ``run.json`` (``files``), with the SHA-256 of each pickle
  (``sha256``), and so is every path declared with :func:`record_output`
  before a library writes it.  ``--overwrite`` deletes by that list (rules in
  :mod:`training.run_manifest`), never a file the tool did not write.
* :func:`check_pickle_trusted` refuses to unpickle a file unless the
  ``run.json`` of the run that wrote it lists its SHA-256, or the user passed
  ``--trust-pickles``: unpickling a crafted file runs its code.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

__all__ = [
    "PICKLE_SUFFIXES",
    "UntrustedPickleError",
    "atomic_save",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_pickle_trusted",
    "list_new_outputs",
    "record_output",
    "sha256_of",
]

#: Files whose loading unpickles them (their hash goes into ``run.json``).
PICKLE_SUFFIXES = (".pkl", ".pickle")


class _Recorder(Protocol):
    root: Path

    def record(self, path: Path, *, digest: str | None = None) -> None: ...

    def record_dir(self, path: Path, patterns: tuple[str, ...] = ()) -> None: ...

    def list_new_outputs(self) -> None: ...


#: The run folders held by this process (innermost last).
_ACTIVE: list[_Recorder] = []


class UntrustedPickleError(ValueError):
    """A pickle whose origin this tool cannot vouch for (message names the file)."""


def sha256_of(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, as hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _holder(p: Path) -> _Recorder | None:
    holders = [f for f in _ACTIVE if f.root in p.parents]
    return max(holders, key=lambda f: len(f.root.parts)) if holders else None


def record_output(
    path: str | os.PathLike, *, is_dir: bool = False, patterns: tuple[str, ...] = ()
) -> None:
    """List ``path`` in the ``run.json`` of the innermost held run folder that contains it.

    Call it before a library writes ``path`` (then a killed run's list is
    complete too).  ``is_dir`` marks a folder the tool or a library fills (a
    TensorBoard log); ``patterns`` are the :mod:`fnmatch` name patterns of
    the files the library writes there under names the tool does not choose
    (``--overwrite`` deletes those, and keeps any other file: see
    :mod:`training.run_manifest`).  A file is listed as itself, with its
    SHA-256 when it is a pickle.  A run folder inside another (``compare``'s
    ``train/``) lists its own files; the outer run lists the inner folder.
    """
    p = Path(path).absolute()
    folder = _holder(p)
    if folder is None:
        return
    if is_dir:
        folder.record_dir(p, tuple(patterns))
        return
    digest = None
    if p.suffix in PICKLE_SUFFIXES and p.is_file():
        digest = sha256_of(p)
    folder.record(p, digest=digest)


def list_new_outputs() -> None:
    """At the end of a phase: list, in every held run folder, the files that
    appeared in its declared folders under the names of the tool's outputs."""
    for folder in list(_ACTIVE):
        folder.list_new_outputs()


def _tmp_for(path: Path) -> Path:
    # Same folder (same file system, so os.replace is atomic), same suffix
    # (savefig and SB3's save pick the format or add ".zip" from it).
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")


def atomic_save(path: str | os.PathLike, save: Callable[[Path], Any]) -> Path:
    """Run ``save(tmp)`` then ``os.replace(tmp, path)``; the temporary goes on failure.

    Parameters
    ----------
    path : path
        The target file.
    save : callable
        Writes the whole file to the path it is given (``model.save``,
        ``fig.savefig``, ``torch.save``...).
    """
    path = Path(path)
    tmp = _tmp_for(path)
    try:
        save(tmp)
        with open(tmp, "rb") as fh:  # on disk before the rename makes it visible
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    record_output(path)
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_save`)."""
    return atomic_save(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_save`)."""
    return atomic_write_bytes(path, text.encode(encoding))


def _marker_of(path: Path) -> tuple[Path, dict[str, Any]] | None:
    """The nearest ``run.json`` at or above ``path``'s folder (3 levels at most)."""
    here = path.parent
    for _ in range(4):
        marker = here / "run.json"
        if marker.is_file():
            try:
                data = json.loads(marker.read_text())
            except (OSError, ValueError):
                return None
            return (here, data) if isinstance(data, dict) else None
        if here.parent == here:
            break
        here = here.parent
    return None


def check_pickle_trusted(path: str | os.PathLike, *, trust: bool = False) -> None:
    """Refuse to unpickle ``path`` unless its run vouches for it or ``trust`` is set.

    A pickle is trusted when the ``run.json`` of the run folder that holds it
    (its folder or up to three above) lists its SHA-256 under ``sha256``, as
    this tool records for every pickle it writes; or when the user passed
    ``--trust-pickles`` (``trust=True``).

    Raises
    ------
    UntrustedPickleError
        (a ``ValueError``) naming the file and the two ways to proceed.
    """
    if trust:
        return
    p = Path(path)
    found = _marker_of(p.absolute())
    if found is not None:
        root, data = found
        listed = (data.get("sha256") or {}).get(p.absolute().relative_to(root).as_posix())
        if listed is not None and listed == sha256_of(p):
            return
        why = (
            "its SHA-256 differs from the one its run.json lists (it is corrupt, or was replaced)"
            if listed is not None
            else f"{root / 'run.json'} does not list it"
        )
    else:
        why = "no run.json of this tool lists it"
    raise UntrustedPickleError(
        f"refusing to unpickle {p}: {why} (unpickling a crafted file runs its code); pass "
        "--trust-pickles if you trust this file"
    )
