"""Robots and their live state (``/api/robots``); actions: send a goal, emergency stop and release."""

from __future__ import annotations

import json

from fastapi import APIRouter, Depends

from services.dashboard.api.deps import bearer, ctx, not_found
from services.dashboard.api.schemas import ActionOut, EstopIn, GoalIn, RobotDetail, RobotName, RobotOut

router = APIRouter(prefix="/api/robots", tags=["robots"])


def _stored(c, name: str) -> dict | None:
    """A robot seen before this process started: known, offline, at its last pose."""
    row = c.reader.one("SELECT * FROM robots WHERE name=?", (name,))
    if row is None:
        return None
    return {"name": name, "online": False, "last_seen": row["last_seen"],
            "pose": json.loads(row["pose"]) if row["pose"] else None, "odom": None, "goal": None,
            "estop": False, "scenario": row["scenario"], "run": None, "seed": None, "clearance": None,
            "sim_time": None, "last_outcome": None, "planner": None, "counts": {},
            "scan": None, "plan": None, "trail": [], "obstacles": []}


@router.get("", response_model=list[RobotOut], summary="Every robot seen, with its live state")
def list_robots(c=Depends(ctx)):
    live = {n: c.live.summary(n) for n in c.live.names()}
    for r in c.reader.all("SELECT name FROM robots"):
        if r["name"] not in live:
            live[r["name"]] = _stored(c, r["name"])
    return [live[n] for n in sorted(live) if live[n]]


@router.get("/{name}", response_model=RobotDetail, summary="One robot: pose, scan points, plan, trail, obstacles")
def get_robot(name: RobotName, c=Depends(ctx)):
    d = c.live.detail(name) or _stored(c, name)
    if d is None:
        raise not_found("robot", name)
    return d


@router.post("/{name}/goal", response_model=ActionOut, dependencies=[Depends(bearer)],
             summary="Send a goal (geometry_msgs/PoseStamped on rlnav/<robot>/goal)")
def send_goal(name: RobotName, body: GoalIn, c=Depends(ctx)):
    if not c.known_robot(name):
        raise not_found("robot", name)
    key, published = c.send_goal(name, body.x, body.y, body.yaw, body.frame_id)
    return {"robot": name, "key": key, "published": published}


@router.post("/{name}/estop", response_model=ActionOut, dependencies=[Depends(bearer)],
             summary="Emergency stop ({stop: true}, held until released) or release ({stop: false})")
def estop(name: RobotName, body: EstopIn, c=Depends(ctx)):
    # An unknown robot is stopped all the same: a stop must never be refused for bookkeeping.
    key, published = c.estop(name, body.stop)
    return {"robot": name, "key": key, "published": published}
