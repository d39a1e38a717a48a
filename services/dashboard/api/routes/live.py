"""The live view's push channel: server-sent events with every robot's state, at most ``live_hz`` a second.

``GET /api/live`` is a stream that does not end, so it is left out of the OpenAPI document (a client
generator or a fuzzer cannot do anything useful with it); its events carry the same objects as
``GET /api/robots/{name}`` (``{"version", "robots": [RobotDetail, ...]}``).
"""

from __future__ import annotations

import asyncio
import json
import time

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from services.dashboard.api.deps import ContextDep

router = APIRouter(tags=["live"])

HEARTBEAT_S = 5.0


@router.get("/api/live", include_in_schema=False)
async def live(request: Request, ctx: ContextDep) -> StreamingResponse:
    period = 1.0 / ctx.settings.live_hz
    stopping = request.app.state.stopping

    async def events():
        sent, beat = -1, time.monotonic()
        yield "retry: 1000\n\n"
        while not stopping.is_set() and not await request.is_disconnected():
            if ctx.live.version != sent:
                snap = ctx.live.snapshot()
                sent = snap["version"]
                yield f"data: {json.dumps(snap, separators=(',', ':'))}\n\n"
                beat = time.monotonic()
            elif time.monotonic() - beat > HEARTBEAT_S:
                yield ": keep-alive\n\n"
                beat = time.monotonic()
            await asyncio.sleep(period)

    return StreamingResponse(events(), media_type="text/event-stream",
                             headers={"cache-control": "no-cache", "x-accel-buffering": "no"})
