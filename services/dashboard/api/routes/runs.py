"""Training runs (``/api/runs``), their episodes with paging and filters, the reward curve, and exports."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import Response

from rlnav.protocol import OutcomeName
from services.dashboard import crud
from services.dashboard.analysis import DEFAULT_WINDOW, episodes_csv
from services.dashboard.api.deps import DbDep, found, not_found
from services.dashboard.api.schemas import Curve, EpisodeExport, EpisodePage, RunOut
from services.dashboard.db import Reader

router = APIRouter(prefix="/api/runs", tags=["runs"])

Int = Annotated[int | None, Query(ge=0, le=2**62)]
Outcomes = Annotated[list[OutcomeName] | None, Query()]


def _require_run(db: Reader, run_id: str) -> None:
    if not crud.run_exists(db, run_id):
        raise not_found("run", run_id)


@router.get("", summary="Training runs, newest first")
def list_runs(db: DbDep) -> list[RunOut]:
    return crud.runs(db)


@router.get("/{run_id}", summary="One training run")
def get_run(run_id: str, db: DbDep) -> RunOut:
    return found(crud.run(db, run_id), "run", run_id)


@router.get("/{run_id}/episodes", summary="A run's episodes, paged and filtered")
def list_episodes(run_id: str, db: DbDep,
                  offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
                  limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                  outcome: Annotated[list[OutcomeName] | None, Query(description="repeatable")] = None,
                  episode_min: Int = None, episode_max: Int = None, greedy: bool | None = None,
                  order: Annotated[str, Query(pattern="^(asc|desc)$")] = "asc") -> EpisodePage:
    _require_run(db, run_id)
    return crud.episode_page(db, run_id, offset, limit, order, outcome, episode_min, episode_max, greedy)


@router.get("/{run_id}/curve", summary="Reward per episode and its moving average (Fig. 5)")
def curve(run_id: str, db: DbDep, window: Annotated[int, Query(ge=1, le=10_000)] = DEFAULT_WINDOW,
          greedy: bool | None = None) -> Curve:
    _require_run(db, run_id)
    return crud.curve(db, run_id, window, greedy)


@router.get("/{run_id}/export.json", summary="Export a run's episodes as JSON, with trajectories and rewards")
def export_json(run_id: str, db: DbDep, outcome: Outcomes = None, episode_min: Int = None,
                episode_max: Int = None) -> list[EpisodeExport]:
    _require_run(db, run_id)
    return crud.export(db, run_id, outcome, episode_min, episode_max, full=True)


@router.get("/{run_id}/export.csv", response_model=None, response_class=Response,
            responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}},
                             "description": "one row per episode"}},
            summary="Export a run's episodes as CSV (one row per episode, no trajectories)")
def export_csv(run_id: str, db: DbDep, outcome: Outcomes = None, episode_min: Int = None,
               episode_max: Int = None) -> Response:
    _require_run(db, run_id)
    rows = crud.export(db, run_id, outcome, episode_min, episode_max, full=False)
    return Response(episodes_csv(rows), media_type="text/csv",
                    headers={"content-disposition": 'attachment; filename="episodes.csv"'})
