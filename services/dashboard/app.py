"""The FastAPI application: the routers, the bearer-token check in front, and the web page."""

from __future__ import annotations

import threading
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

import rlnav
from services.dashboard.api.routes import episodes, evaluations, jobs, live, robots, runs, system
from services.dashboard.auth import BearerMiddleware

STATIC = Path(__file__).resolve().parent / "static"

DESCRIPTION = """Training runs, episodes, evaluations and live robots of rlnav, kept in SQLite.

Reads are open. Every request that changes something (POST) needs `Authorization: Bearer <token>`,
the token printed at the dashboard's first start and kept in its token file (mode 600); without it
the answer is 401, before the body is read. The live view's stream is `GET /api/live`
(server-sent events, not listed here)."""


def create_app(ctx, token: str) -> FastAPI:
    app = FastAPI(title="rlnav dashboard", version=getattr(rlnav, "__version__", "0.1.0"),
                  description=DESCRIPTION)
    app.state.ctx = ctx
    app.state.stopping = threading.Event()
    for r in (runs, episodes, evaluations, jobs, robots, system, live):
        app.include_router(r.router)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC / "index.html", headers={"cache-control": "no-cache"})

    app.add_middleware(BearerMiddleware, token=token)
    return app
