"""Training runs and evaluations started from here (``/api/jobs``), starting and stopping training."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException

from services.dashboard import crud
from services.dashboard.api.deps import ContextDep, DbDep, bearer, found
from services.dashboard.api.schemas import JobOut, TrainIn
from services.dashboard.context import Context
from services.dashboard.jobs import JobError

router = APIRouter(tags=["jobs"])


def start_job(ctx: Context, kind: str, params: dict) -> JobOut:
    """Start a job, or 409 when too many are running."""
    try:
        return crud.job(ctx.reader, ctx.jobs.start(kind, params))
    except JobError as e:
        raise HTTPException(409, detail=str(e))


@router.get("/api/jobs", summary="Jobs started from the dashboard, newest first")
def list_jobs(db: DbDep) -> list[JobOut]:
    return crud.jobs(db)


@router.get("/api/jobs/{job_id}", summary="One job")
def get_job(job_id: str, db: DbDep) -> JobOut:
    return found(crud.job(db, job_id), "job", job_id)


@router.post("/api/jobs/{job_id}/stop", dependencies=[Depends(bearer)],
             summary="Stop a job (SIGTERM, SIGKILL after 10 s)")
def stop_job(job_id: str, ctx: ContextDep) -> JobOut:
    found(crud.job_row(ctx.reader, job_id), "job", job_id)
    try:
        ctx.jobs.stop(job_id)
    except JobError as e:
        raise HTTPException(409, detail=str(e))
    return crud.job(ctx.reader, job_id)


@router.post("/api/training", status_code=202, dependencies=[Depends(bearer)],
             summary="Start a training run: spawns `rlnav train` connected to the same router")
def start_training(body: TrainIn, ctx: ContextDep) -> JobOut:
    return start_job(ctx, "train", body.model_dump())


@router.post("/api/training/{job_id}/stop", dependencies=[Depends(bearer)],
             summary="Stop a training run started here")
def stop_training(job_id: str, ctx: ContextDep) -> JobOut:
    return stop_job(job_id, ctx)
