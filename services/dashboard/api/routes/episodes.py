"""One episode with its trajectory, rewards and world (``/api/episodes/{id}``)."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Depends, Path

from services.dashboard.api.deps import ctx, not_found
from services.dashboard.api.schemas import EpisodeDetail
from services.dashboard.world_view import episode_world

router = APIRouter(prefix="/api/episodes", tags=["episodes"])

WORLD_KEYS = ("planned_path", "goals", "obstacles")


@router.get("/{episode_id}", response_model=EpisodeDetail, summary="One episode: trajectory, rewards, world")
def get_episode(episode_id: Annotated[int, Path(ge=0, le=2**62)], c=Depends(ctx)):
    row = c.reader.one("SELECT * FROM episodes WHERE id=?", (episode_id,))
    if row is None:
        raise not_found("episode", episode_id)
    d = dict(row)
    d["greedy"] = bool(d["greedy"])
    d["trajectory"] = json.loads(d["trajectory"])
    d["rewards"] = json.loads(d["rewards"])
    extra = json.loads(d.pop("extra"))
    d["metrics"] = {k: v for k, v in extra.items() if k not in WORLD_KEYS}
    d["world"] = episode_world(d["scenario"], d["seed"], d["trajectory"], extra)
    return d
