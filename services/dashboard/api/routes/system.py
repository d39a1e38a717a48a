"""Health of the dashboard itself and the shipped scenarios' maps (``/api/health``, ``/api/scenarios``)."""

from __future__ import annotations

import time

from fastapi import APIRouter

from services.dashboard.api.deps import ContextDep, found
from services.dashboard.api.schemas import Health, ScenarioOut
from services.dashboard.db import SCHEMA_VERSION
from services.dashboard.world_view import scenario_info, shipped_scenarios

router = APIRouter(tags=["system"])


@router.get("/api/health", summary="Liveness, database counters, dropped messages")
def health(ctx: ContextDep) -> Health:
    return Health(status="ok", schema_version=SCHEMA_VERSION, uptime_s=time.time() - ctx.started,
                  connect=ctx.settings.endpoints, dropped=dict(ctx.bus.dropped), written=ctx.writer.written,
                  write_failures=ctx.writer.failed, writer_overflow=ctx.writer.overflow)


@router.get("/api/scenarios", summary="The shipped scenarios and their maps")
def scenarios() -> list[ScenarioOut]:
    return [scenario_info(n) for n in shipped_scenarios() if scenario_info(n)]


@router.get("/api/scenarios/{name}", summary="One shipped scenario's map")
def scenario(name: str) -> ScenarioOut:
    return found(scenario_info(name), "scenario", name)
