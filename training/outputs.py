"""What a run writes: atomic files, the run's list of them, and trusted pickles.

* :func:`atomic_write_text`, :func:`atomic_write_bytes` and :func:`atomic_save`
  write to a temporary file beside the target and ``os.replace`` it into
  place (POSIX ``rename`` is atomic on one file system): a full disk or a
  crash leaves the previous file, or none, never a truncated one.
* Every file written through them inside a claimed run folder
  (:class:`training.rundir.RunFolder`, while it is held) is listed in that
  folder's ``run.json`` (``files``), with the SHA-256 of each pickle
  (``sha256``).  ``--overwrite`` deletes exactly those entries, never a file
  the tool did not write.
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
    "record_output",
    "sha256_of",
]

#: Files whose loading unpickles them (their hash goes into ``run.json``).
PICKLE_SUFFIXES = (".pkl", ".pickle")


class _Recorder(Protocol):
    root: Path

    def record(self, path: Path, *, digest: str | None = None) -> None: ...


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


def record_output(path: str | os.PathLike, *, is_dir: bool = False) -> None:
    """List ``path`` in the ``run.json`` of the innermost held run folder that contains it.

    ``is_dir`` marks a folder the tool fills wholesale (a TensorBoard log); a
    file is listed as itself, with its SHA-256 when it is a pickle.  A run
    folder inside another (``compare``'s ``train/``) lists its own files; the
    outer run lists the inner folder as a whole when it ends.
    """
    p = Path(path).absolute()
    holders = [f for f in _ACTIVE if f.root in p.parents]
    if not holders:
        return
    folder = max(holders, key=lambda f: len(f.root.parts))
    digest = None
    if not is_dir and p.suffix in PICKLE_SUFFIXES and p.is_file():
        digest = sha256_of(p)
    folder.record(p, digest=digest)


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
