"""One episode with its trajectory, rewards and world (``/api/episodes/{id}``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from services.dashboard import crud
from services.dashboard.api.deps import DbDep, found
from services.dashboard.api.schemas import EpisodeDetail

router = APIRouter(prefix="/api/episodes", tags=["episodes"])


@router.get("/{episode_id}", summary="One episode: trajectory, rewards, world")
def get_episode(episode_id: Annotated[int, Path(ge=0, le=2**62)], db: DbDep) -> EpisodeDetail:
    return found(crud.episode(db, episode_id), "episode", episode_id)
