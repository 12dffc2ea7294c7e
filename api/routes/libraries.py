"""``/v1/libraries``: the registered exemplar libraries a job can name (``posetrellis library register``)."""

from __future__ import annotations

from fastapi import APIRouter

from api.deps import CurrentUser, SessionDep, SettingsDep
from api.models import LibraryList, LibraryOut
from services.jobs import registry
from services.persistence import repositories as repo

router = APIRouter(prefix="/libraries", tags=["libraries"])


@router.get("", response_model=LibraryList)
def list_libraries(session: SessionDep, user: CurrentUser, settings: SettingsDep) -> LibraryList:
    """Registered libraries by name; ``default`` marks the one jobs get when they name none."""
    default = registry.default_name(settings.library)
    return LibraryList(
        items=[
            LibraryOut(
                name=lib.name,
                preset=lib.preset,
                content_hash=lib.content_hash,
                poses=lib.poses,
                exemplars=lib.exemplars,
                default=lib.name == default,
                created_at=lib.created_at,
            )
            for lib in repo.list_libraries(session)
        ]
    )
