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
from services.dashboard.context import Context

STATIC = Path(__file__).resolve().parent / "static"

DESCRIPTION = """Training runs, episodes, evaluations and live robots of rlnav, kept in SQLite.

Reads are open. Every request that changes something (POST) needs `Authorization: Bearer <token>`,
the token printed at the dashboard's first start and kept in its token file (mode 600); without it
the answer is 401, before the body is read. The live view's stream is `GET /api/live`
(server-sent events, not listed here)."""


def create_app(ctx: Context, token: str) -> FastAPI:
    # No Swagger UI or ReDoc pages: they load their scripts from a CDN. The document is at /openapi.json.
    app = FastAPI(title="rlnav dashboard", version=getattr(rlnav, "__version__", "0.1.0"),
                  description=DESCRIPTION, docs_url=None, redoc_url=None)
    app.state.ctx = ctx
    app.state.stopping = threading.Event()
    for r in (runs, episodes, evaluations, jobs, robots, system, live):
        app.include_router(r.router)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC / "index.html", headers={"cache-control": "no-cache"})

    app.add_middleware(BearerMiddleware, token=token)
    app.openapi = lambda: _openapi(app)
    return app


ERROR_SCHEMA = {"type": "object", "properties": {"detail": {"type": "string"}}, "required": ["detail"]}


def _error(description: str) -> dict:
    return {"description": description, "content": {"application/json": {"schema": ERROR_SCHEMA}}}


def _openapi(app: FastAPI) -> dict:
    """FastAPI's document plus the error answers every route can give, so clients (and schemathesis)
    know them: 400 from the HTTP server for a malformed request line or header, 401 for a changing
    request without the token, 404 for an unknown id in the path, 409 for a job that cannot start/stop."""
    if app.openapi_schema:
        return app.openapi_schema
    from fastapi.openapi.utils import get_openapi
    doc = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            res = op.setdefault("responses", {})
            res.setdefault("400", {"description": "malformed HTTP request (refused by the server)"})
            if method != "get":
                res.setdefault("401", _error("missing or invalid bearer token (checked before the body)"))
            if "{" in path:
                res.setdefault("404", _error("unknown id"))
            if path.startswith(("/api/training", "/api/jobs", "/api/evaluations")) and method == "post":
                res.setdefault("409", _error("too many jobs running, or the job is not running"))
    app.openapi_schema = doc
    return doc
