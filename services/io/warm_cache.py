"""A folder of arrays that processes share: what each would otherwise make again on its start-up.

The workers keep their voxel lookups and empty-scene estimates here (``$POSETRELLIS_HOME/cache``,
:func:`services.preprocess.pipeline.use_store`): a pool that starts for a sequence whose rig, or a sequence
itself, was seen before loads them in milliseconds instead of making them in seconds, and processes that
start together make each one once (the first takes the entry's lock, the others wait for it and load).

An entry is named by a digest of its key (which covers every input: the rig, the parameters, the sampled
images) and of the code that makes it (:func:`code_salt`: the source of the packages named, and the versions
of numpy, OpenCV and numba), so an entry made by other inputs or other code is never found. Entries are
written to a temporary name and renamed; an unreadable one counts as missing and is made again. Each kind
keeps its ``keep`` most recently used entries.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib.metadata
import importlib.util
import os
import tempfile
import zipfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

Arrays = dict[str, NDArray[np.generic]]

KEEP = 8
"""Entries kept per kind (a voxel lookup of the default grid is about 25 MB)."""


def code_salt(packages: Sequence[str]) -> str:
    """A digest of the ``.py`` files of the ``packages`` (imported modules' names, found without importing
    them) and of the versions of numpy, opencv and numba: a change to any of them changes every entry's name.

    Raises
    ------
    ValueError
        If a package cannot be found.
    """
    h = hashlib.blake2b(digest_size=20)
    for dist in ("numpy", "opencv-python-headless", "opencv-python", "numba"):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            h.update(f"{dist} {importlib.metadata.version(dist)}\n".encode())
    for name in packages:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            raise ValueError(f"no package {name!r} to take the code salt of")
        for folder in spec.submodule_search_locations:
            for path in sorted(Path(folder).rglob("*.py")):
                h.update(f"{name} {path.relative_to(folder).as_posix()}\n".encode())
                h.update(path.read_bytes())
    return h.hexdigest()


class ArrayCache:
    """Named arrays in ``folder``, one ``.npz`` file per entry (see the module docstring).

    Parameters
    ----------
    folder : path
        Created on the first write.
    salt : str
        Part of every entry's name (:func:`code_salt`).
    keep : int
        Entries kept per kind, the most recently used.
    """

    def __init__(self, folder: str | os.PathLike[str], salt: str = "", keep: int = KEEP) -> None:
        if keep < 1:
            raise ValueError(f"keep must be at least 1, got {keep}")
        self.folder = Path(folder)
        self.salt = salt
        self.keep = keep

    def path(self, kind: str, key: str) -> Path:
        """The file of an entry."""
        if not kind.replace("_", "").isalnum():
            raise ValueError(f"kind must be letters, digits and '_', got {kind!r}")
        name = hashlib.blake2b(f"{self.salt}\n{kind}\n{key}".encode(), digest_size=20).hexdigest()
        return self.folder / kind / f"{name}.npz"

    def load(self, kind: str, key: str) -> Arrays | None:
        """The entry's arrays, or None when there is none (or it cannot be read)."""
        path = self.path(kind, key)
        try:
            with path.open("rb") as fh, np.load(fh, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError):
            return None
        with contextlib.suppress(OSError):
            os.utime(path)  # recently used: pruned last
        return arrays

    def save(self, kind: str, key: str, arrays: Arrays) -> None:
        """Keep ``arrays`` under the entry (atomically), then prune the kind to its ``keep`` newest entries."""
        path = self.path(kind, key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".npz.tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **arrays)  # type: ignore[arg-type]  # not compressed: loading is the point
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
        self._prune(path.parent)

    def get_or_make(self, kind: str, key: str, make: Callable[[], Arrays]) -> Arrays:
        """The entry's arrays; else ``make()``'s, kept. Processes asking for the same entry at once make it
        once: the others wait for the maker (a lock file beside the entry) and load what it kept."""
        found = self.load(kind, key)
        if found is not None:
            return found
        with self._locked(self.path(kind, key)):
            found = self.load(kind, key)  # made by another process while this one waited
            if found is not None:
                return found
            arrays = make()
            with contextlib.suppress(OSError):  # a full or read-only disk: the next process makes them again
                self.save(kind, key, arrays)
            return arrays

    @contextlib.contextmanager
    def _locked(self, path: Path) -> Iterator[None]:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fh = open(path.with_suffix(".lock"), "a")  # noqa: SIM115 (held for the block)
        except OSError:
            yield  # no lock where the folder cannot be written: each process makes its own
            return
        with fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    def _prune(self, folder: Path) -> None:
        entries = []
        for p in folder.glob("*.npz"):
            with contextlib.suppress(OSError):
                entries.append((p.stat().st_mtime, p))
        for _, p in sorted(entries, reverse=True)[self.keep :]:
            for stale in (p, p.with_suffix(".lock")):
                with contextlib.suppress(OSError):
                    stale.unlink()
