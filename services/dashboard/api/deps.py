"""What every route needs: the running dashboard (its database, live state, bus and jobs), and 404s."""

from __future__ import annotations

from fastapi import HTTPException, Request
from fastapi.security import HTTPBearer

# Documents the bearer scheme in OpenAPI; the check itself is BearerMiddleware, before any body is read.
bearer = HTTPBearer(auto_error=False, description="the token printed at the dashboard's first start")


def ctx(request: Request):
    return request.app.state.ctx


def not_found(what: str, key) -> HTTPException:
    return HTTPException(status_code=404, detail=f"unknown {what} {key!r}")
