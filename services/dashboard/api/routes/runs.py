"""Training runs (``/api/runs``), their episodes with paging and filters, the reward curve, and exports."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Depends, Query
from fastapi.responses import Response

from services.dashboard.analysis import DEFAULT_WINDOW, episodes_csv, moving_average_np
from services.dashboard.api.deps import ctx, not_found
from services.dashboard.api.schemas import Curve, EpisodeExport, EpisodePage, EpisodeSummary, Outcome, RunOut

router = APIRouter(prefix="/api/runs", tags=["runs"])

SUMMARY_COLS = ("id, run_id, episode, robot, scenario, seed, reward, length, outcome, epsilon, loss, time_s, "
                "stamp, greedy")
MAX_EXPORT = 100_000


def run_out(c, row) -> dict:
    stats = c.reader.one(
        """SELECT COUNT(*) AS n, SUM(outcome='reached') AS reached FROM episodes WHERE run_id=?""",
        (row["run_id"],))
    last = c.reader.all(
        "SELECT reward, outcome FROM episodes WHERE run_id=? ORDER BY episode DESC LIMIT 100", (row["run_id"],))
    rewards = [r["reward"] for r in last if r["reward"] is not None]
    return {**dict(row), "config": json.loads(row["config"]), "stored_episodes": stats["n"],
            "reached": stats["reached"] or 0,
            "last_reward": last[0]["reward"] if last else None,
            "mean_reward_100": sum(rewards) / len(rewards) if rewards else None,
            "success_rate_100": sum(r["outcome"] == "reached" for r in last) / len(last) if last else None}


def summary(row) -> dict:
    d = dict(row)
    d["greedy"] = bool(d["greedy"])
    return d


@router.get("", response_model=list[RunOut], summary="Training runs, newest first")
def list_runs(c=Depends(ctx)):
    return [run_out(c, r) for r in c.reader.all("SELECT * FROM runs ORDER BY stamp DESC")]


@router.get("/{run_id}", response_model=RunOut, summary="One training run")
def get_run(run_id: str, c=Depends(ctx)):
    row = c.reader.one("SELECT * FROM runs WHERE run_id=?", (run_id,))
    if row is None:
        raise not_found("run", run_id)
    return run_out(c, row)


def _filters(run_id, outcome, episode_min, episode_max, greedy):
    where, args = ["run_id=?"], [run_id]
    if outcome:
        where.append(f"outcome IN ({','.join('?' * len(outcome))})")
        args += outcome
    if episode_min is not None:
        where.append("episode >= ?")
        args.append(episode_min)
    if episode_max is not None:
        where.append("episode <= ?")
        args.append(episode_max)
    if greedy is not None:
        where.append("greedy = ?")
        args.append(int(greedy))
    return " AND ".join(where), args


def _require_run(c, run_id):
    if c.reader.one("SELECT 1 FROM runs WHERE run_id=?", (run_id,)) is None:
        raise not_found("run", run_id)


Int = Annotated[int | None, Query(ge=0, le=2**62)]


@router.get("/{run_id}/episodes", response_model=EpisodePage, summary="A run's episodes, paged and filtered")
def list_episodes(run_id: str, c=Depends(ctx),
                  offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
                  limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                  outcome: Annotated[list[Outcome] | None, Query(description="repeatable")] = None,
                  episode_min: Int = None, episode_max: Int = None, greedy: bool | None = None,
                  order: Annotated[str, Query(pattern="^(asc|desc)$")] = "asc"):
    _require_run(c, run_id)
    where, args = _filters(run_id, outcome, episode_min, episode_max, greedy)
    total = c.reader.one(f"SELECT COUNT(*) FROM episodes WHERE {where}", args)[0]
    rows = c.reader.all(f"SELECT {SUMMARY_COLS} FROM episodes WHERE {where} ORDER BY episode "
                        f"{'DESC' if order == 'desc' else 'ASC'} LIMIT ? OFFSET ?", [*args, limit, offset])
    return {"total": total, "offset": offset, "limit": limit, "items": [summary(r) for r in rows]}


@router.get("/{run_id}/curve", response_model=Curve, summary="Reward per episode and its moving average (Fig. 5)")
def curve(run_id: str, c=Depends(ctx), window: Annotated[int, Query(ge=1, le=10_000)] = DEFAULT_WINDOW,
          greedy: bool | None = None):
    _require_run(c, run_id)
    where, args = _filters(run_id, None, None, None, greedy)
    rows = c.reader.all(f"SELECT episode, reward, outcome, greedy FROM episodes WHERE {where} ORDER BY episode",
                        args)
    rewards = [r["reward"] for r in rows]
    return {"run_id": run_id, "window": window, "episode": [r["episode"] for r in rows], "reward": rewards,
            "moving_average": moving_average_np(rewards, window), "outcome": [r["outcome"] for r in rows],
            "greedy": [bool(r["greedy"]) for r in rows]}


def _export_rows(c, run_id, outcome, episode_min, episode_max, full: bool):
    _require_run(c, run_id)
    where, args = _filters(run_id, outcome, episode_min, episode_max, None)
    cols = SUMMARY_COLS + (", trajectory, rewards" if full else "")
    rows = c.reader.all(f"SELECT {cols} FROM episodes WHERE {where} ORDER BY episode LIMIT ?", [*args, MAX_EXPORT])
    out = []
    for r in rows:
        d = summary(r)
        if full:
            d["trajectory"], d["rewards"] = json.loads(d["trajectory"]), json.loads(d["rewards"])
        out.append(d)
    return out


@router.get("/{run_id}/export.json", response_model=list[EpisodeExport],
            summary="Export a run's episodes as JSON, with trajectories and rewards")
def export_json(run_id: str, c=Depends(ctx), outcome: Annotated[list[Outcome] | None, Query()] = None,
                episode_min: Int = None, episode_max: Int = None):
    return _export_rows(c, run_id, outcome, episode_min, episode_max, full=True)


@router.get("/{run_id}/export.csv", response_model=None, response_class=Response,
            responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}},
                             "description": "one row per episode"}},
            summary="Export a run's episodes as CSV (one row per episode, no trajectories)")
def export_csv(run_id: str, c=Depends(ctx), outcome: Annotated[list[Outcome] | None, Query()] = None,
               episode_min: Int = None, episode_max: Int = None) -> Response:
    rows = _export_rows(c, run_id, outcome, episode_min, episode_max, full=False)
    return Response(episodes_csv(rows), media_type="text/csv",
                    headers={"content-disposition": f'attachment; filename="episodes.csv"'})
