"""Robots and their live state (``/api/robots``); actions: send a goal, emergency stop and release."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from services.dashboard import crud
from services.dashboard.api.deps import ContextDep, bearer, found, not_found
from services.dashboard.api.schemas import ActionOut, EstopIn, GoalIn, RobotDetail, RobotName, RobotOut

router = APIRouter(prefix="/api/robots", tags=["robots"])


@router.get("", summary="Every robot seen, with its live state")
def list_robots(ctx: ContextDep) -> list[RobotOut]:
    live = {n: ctx.live.summary(n) for n in ctx.live.names()}
    for name in crud.robot_names(ctx.reader):
        if name not in live:
            live[name] = crud.stored_robot(ctx.reader, name)
    return [live[n] for n in sorted(live) if live[n]]


@router.get("/{name}", summary="One robot: pose, scan points, plan, trail, obstacles")
def get_robot(name: RobotName, ctx: ContextDep) -> RobotDetail:
    return found(ctx.live.detail(name) or crud.stored_robot(ctx.reader, name), "robot", name)


@router.post("/{name}/goal", dependencies=[Depends(bearer)],
             summary="Send a goal (geometry_msgs/PoseStamped on rlnav/<robot>/goal)")
def send_goal(name: RobotName, body: GoalIn, ctx: ContextDep) -> ActionOut:
    if not ctx.known_robot(name):
        raise not_found("robot", name)
    key, published = ctx.send_goal(name, body.x, body.y, body.yaw, body.frame_id)
    return ActionOut(robot=name, key=key, published=published)


@router.post("/{name}/estop", dependencies=[Depends(bearer)],
             summary="Emergency stop ({stop: true}, held until released) or release ({stop: false})")
def estop(name: RobotName, body: EstopIn, ctx: ContextDep) -> ActionOut:
    # An unknown robot is stopped all the same: a stop must never be refused for bookkeeping.
    key, published = ctx.estop(name, body.stop)
    return ActionOut(robot=name, key=key, published=published)
