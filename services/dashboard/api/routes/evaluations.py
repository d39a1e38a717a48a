"""Evaluations and their per-run results (``/api/evaluations``), the paper's Table 3, and starting one."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Depends, HTTPException

from rlnav.resources import MODELS_DIR
from services.dashboard import crud
from services.dashboard.analysis import paper_table
from services.dashboard.api.deps import ContextDep, DbDep, bearer, found
from services.dashboard.api.routes.jobs import start_job
from services.dashboard.api.schemas import EvalIn, EvaluationDetail, EvaluationOut, JobOut, PaperTable

router = APIRouter(prefix="/api/evaluations", tags=["evaluations"])


def model_file(name: str, jobs_dir: Path) -> str:
    """The model file ``name`` names (relative to models/), which must lie in models/ or the jobs folder
    (a trained model), else 422: no request may point a job at any other file."""
    p = Path(name)
    p = (p if p.is_absolute() else MODELS_DIR / p).resolve()
    if not p.is_file() or not any(p.is_relative_to(a.resolve()) for a in (MODELS_DIR, jobs_dir)):
        raise HTTPException(422, detail=[{"loc": ["body", "model"], "type": "value_error",
                                          "msg": f"no model file {name!r} in models/ or the jobs folder"}])
    return str(p)


@router.get("", summary="Evaluations, newest first")
def list_evaluations(db: DbDep, scenario: str | None = None, planner: str | None = None) -> list[EvaluationOut]:
    return crud.evaluations(db, scenario, planner)


@router.get("/paper", summary="The paper's Table 3 (DQN), to compare with")
def paper() -> PaperTable:
    return PaperTable(source="Table 3 of the paper (dqn_local_planner, 5 runs per scenario)", planner="dqn",
                      rows=paper_table())


@router.get("/{eval_id}", summary="One evaluation with every run")
def get_evaluation(eval_id: str, db: DbDep) -> EvaluationDetail:
    return found(crud.evaluation(db, eval_id), "evaluation", eval_id)


@router.post("", status_code=202, dependencies=[Depends(bearer)],
             summary="Start an evaluation: spawns `rlnav eval` connected to the same router")
def start_evaluation(body: EvalIn, ctx: ContextDep) -> JobOut:
    params = body.model_dump()
    if body.model:
        params["model"] = model_file(body.model, ctx.jobs.dir)
    return start_job(ctx, "eval", params)
