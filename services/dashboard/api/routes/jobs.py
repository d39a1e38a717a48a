"""Training runs and evaluations started from here (``/api/jobs``), starting and stopping training."""

from __future__ import annotations

import json
from collections import deque

from fastapi import APIRouter, Depends, HTTPException

from services.dashboard.api.deps import bearer, ctx, not_found
from services.dashboard.api.schemas import JobOut, TrainIn
from services.dashboard.jobs import JobError

router = APIRouter(tags=["jobs"])

LOG_TAIL_LINES = 20


def _tail(path: str) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 8192))
            lines = deque(f.read().decode("utf-8", "replace").splitlines(), maxlen=LOG_TAIL_LINES)
        return "\n".join(lines)
    except OSError:
        return ""


def job_out(c, job_id: str) -> dict:
    row = c.reader.one("SELECT * FROM jobs WHERE job_id=?", (job_id,))
    if row is None:
        raise not_found("job", job_id)
    d = dict(row)
    d["argv"], d["params"] = json.loads(d["argv"]), json.loads(d["params"])
    d["log_tail"] = _tail(d.pop("log_path"))
    return d


@router.get("/api/jobs", response_model=list[JobOut], summary="Jobs started from the dashboard, newest first")
def list_jobs(c=Depends(ctx)):
    return [job_out(c, r["job_id"]) for r in c.reader.all("SELECT job_id FROM jobs ORDER BY started DESC")]


@router.get("/api/jobs/{job_id}", response_model=JobOut, summary="One job")
def get_job(job_id: str, c=Depends(ctx)):
    return job_out(c, job_id)


@router.post("/api/jobs/{job_id}/stop", response_model=JobOut, dependencies=[Depends(bearer)],
             summary="Stop a job (SIGTERM, SIGKILL after 10 s)")
def stop_job(job_id: str, c=Depends(ctx)):
    job_out(c, job_id)  # 404 first
    try:
        c.jobs.stop(job_id)
    except JobError as e:
        raise HTTPException(409, detail=str(e))
    return job_out(c, job_id)


@router.post("/api/training", response_model=JobOut, status_code=202, dependencies=[Depends(bearer)],
             summary="Start a training run: spawns `rlnav train` connected to the same router")
def start_training(body: TrainIn, c=Depends(ctx)):
    try:
        job_id = c.jobs.start("train", body.model_dump())
    except JobError as e:
        raise HTTPException(409, detail=str(e))
    return job_out(c, job_id)


@router.post("/api/training/{job_id}/stop", response_model=JobOut, dependencies=[Depends(bearer)],
             summary="Stop a training run started here")
def stop_training(job_id: str, c=Depends(ctx)):
    return stop_job(job_id, c)
