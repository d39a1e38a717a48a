"""Health of the dashboard itself and the shipped scenarios' maps (``/api/health``, ``/api/scenarios``)."""

from __future__ import annotations

import time

from fastapi import APIRouter, Depends

from services.dashboard.api.deps import ctx, not_found
from services.dashboard.api.schemas import Health, ScenarioOut
from services.dashboard.db import SCHEMA_VERSION
from services.dashboard.world_view import scenario_info, shipped_scenarios

router = APIRouter(tags=["system"])


@router.get("/api/health", response_model=Health, summary="Liveness, database counters, dropped messages")
def health(c=Depends(ctx)):
    return {"status": "ok", "schema_version": SCHEMA_VERSION, "uptime_s": time.time() - c.started,
            "connect": c.settings.endpoints, "dropped": dict(c.bus.dropped), "written": c.writer.written,
            "write_failures": c.writer.failed, "writer_overflow": c.writer.overflow}


@router.get("/api/scenarios", response_model=list[ScenarioOut], summary="The shipped scenarios and their maps")
def scenarios():
    return [scenario_info(n) for n in shipped_scenarios() if scenario_info(n)]


@router.get("/api/scenarios/{name}", response_model=ScenarioOut, summary="One shipped scenario's map")
def scenario(name: str):
    info = scenario_info(name)
    if info is None:
        raise not_found("scenario", name)
    return info
