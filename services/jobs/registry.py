"""Registered exemplar libraries: what a job names (``library: NAME``) and what the workers then load.

``posetrellis library register PATH --name NAME`` records a library's path, content hash and counts;
a job stores the path and hash, and the worker refuses the library when its content hash is no longer
the one the job was configured with (:func:`services.jobs.runners._library`). The server's default
(``POSETRELLIS_LIBRARY``) is a registered name or a library folder, registered under its folder's name
on first use.
"""

from __future__ import annotations

import os
from pathlib import Path

from sqlalchemy.orm import Session

from services.persistence import repositories as repo
from services.persistence.models import Library
from services.pipeline.config import LibraryRef


class NoLibrary(LookupError):
    """No library of that name is registered (or none is configured as the default); the message says which."""


def register(session: Session, path: str | os.PathLike[str], name: str) -> Library:
    """Register the library folder at ``path`` under ``name`` (replacing what the name pointed at).

    Raises
    ------
    FileNotFoundError, FormatError
        If there is no library at ``path``.
    ValueError
        If the name is empty or too long.
    """
    from services.hypotheses import load_library

    lib = load_library(path)
    return repo.register_library(
        session,
        name,
        str(Path(path).resolve()),
        lib.content_hash,
        lib.params.preset,
        int(lib.n_poses),
        int(lib.n_exemplars),
    )


def default_name(default: str | None) -> str | None:
    """The name under which the server's default library (``POSETRELLIS_LIBRARY``) is registered."""
    if default is None or not default.strip():
        return None
    p = Path(default)
    return p.name.removesuffix(".ptlib") if (os.sep in default or p.suffix == ".ptlib") else default


def resolve(session: Session, name: str | None, default: str | None) -> Library:
    """The registered library ``name``, or the server's default when ``name`` is None.

    Raises
    ------
    NoLibrary
        If there is no such library, or no default is configured.
    """
    if name is not None:
        lib = repo.library_named(session, name)
        if lib is None:
            known = ", ".join(r.name for r in repo.list_libraries(session)) or "none"
            raise NoLibrary(
                f"no library named {name!r} (registered: {known}); register one with "
                "'posetrellis library register PATH --name NAME'"
            )
        return lib
    wanted = default_name(default)
    if wanted is None or default is None:
        raise NoLibrary(
            "the job names no library and the server has no default (POSETRELLIS_LIBRARY); name a registered "
            "library, or ask for config 'track-only' to run without one (no joints)"
        )
    lib = repo.library_named(session, wanted)
    if lib is None and wanted != default:
        lib = register(session, default, wanted)
    if lib is None:
        raise NoLibrary(
            f"the server's default library {wanted!r} (POSETRELLIS_LIBRARY) is not registered; register it with "
            "'posetrellis library register PATH --name NAME'"
        )
    return lib


def ref(lib: Library) -> LibraryRef:
    """What a job stores of a registered library: its path and the content hash the worker checks."""
    return LibraryRef(lib.path, lib.content_hash)
