"""Evaluations and their per-run results (``/api/evaluations``), the paper's Table 3, and starting one."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi import APIRouter, Depends, HTTPException

from rlnav.metrics import mean_std
from rlnav.scenario import SCENARIO_DIR
from services.dashboard.analysis import paper_table
from services.dashboard.api.deps import bearer, ctx, not_found
from services.dashboard.api.routes.jobs import job_out
from services.dashboard.api.schemas import EvalIn, EvaluationDetail, EvaluationOut, JobOut, PaperTable
from services.dashboard.jobs import JobError
from services.dashboard.world_view import scenario_info

router = APIRouter(prefix="/api/evaluations", tags=["evaluations"])

MODELS_DIR = SCENARIO_DIR.parent / "models"


def evaluation_out(c, row) -> dict:
    runs = c.reader.all("SELECT outcome, time_s, path_area_m2 FROM eval_runs WHERE eval_id=?", (row["eval_id"],))
    reached = [r for r in runs if r["outcome"] == "reached"]
    return {**dict(row), "summary": json.loads(row["summary"]),
            "time_s": mean_std(r["time_s"] for r in reached),
            "path_area_m2": mean_std(r["path_area_m2"] for r in reached)}


@router.get("", response_model=list[EvaluationOut], summary="Evaluations, newest first")
def list_evaluations(c=Depends(ctx), scenario: str | None = None, planner: str | None = None):
    where, args = [], []
    if scenario:
        where.append("scenario=?")
        args.append(scenario)
    if planner:
        where.append("planner=?")
        args.append(planner)
    sql = "SELECT * FROM evaluations" + (f" WHERE {' AND '.join(where)}" if where else "") + " ORDER BY stamp DESC"
    return [evaluation_out(c, r) for r in c.reader.all(sql, args)]


@router.get("/paper", response_model=PaperTable, summary="The paper's Table 3 (DQN), to compare with")
def paper():
    return {"source": "Table 3 of the paper (dqn_local_planner, 5 runs per scenario)", "planner": "dqn",
            "rows": paper_table()}


@router.get("/{eval_id}", response_model=EvaluationDetail, summary="One evaluation with every run")
def get_evaluation(eval_id: str, c=Depends(ctx)):
    row = c.reader.one("SELECT * FROM evaluations WHERE eval_id=?", (eval_id,))
    if row is None:
        raise not_found("evaluation", eval_id)
    runs = []
    for r in c.reader.all("SELECT * FROM eval_runs WHERE eval_id=? ORDER BY idx", (eval_id,)):
        rec = json.loads(r["record"])
        runs.append({**{k: r[k] for k in r.keys() if k != "record"},
                     **{k: rec.get(k, []) for k in ("trajectory", "planned_path", "goals", "obstacles")}})
    return {**evaluation_out(c, row), "runs": runs, "world": scenario_info(row["scenario"])}


@router.post("", response_model=JobOut, status_code=202, dependencies=[Depends(bearer)],
             summary="Start an evaluation: spawns `rlnav eval` connected to the same router")
def start_evaluation(body: EvalIn, c=Depends(ctx)):
    params = body.model_dump()
    if body.model:
        allowed = [MODELS_DIR.resolve(), (c.settings.data_dir / "jobs").resolve()]
        p = Path(body.model)
        p = (p if p.is_absolute() else MODELS_DIR / p).resolve()
        if not p.is_file() or not any(p.is_relative_to(a) for a in allowed):
            raise HTTPException(422, detail=[{"loc": ["body", "model"], "type": "value_error",
                                              "msg": f"no model file {body.model!r} in models/ or the jobs folder"}])
        params["model"] = str(p)
    try:
        job_id = c.jobs.start("eval", params)
    except JobError as e:
        raise HTTPException(409, detail=str(e))
    return job_out(c, job_id)
