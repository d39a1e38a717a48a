"""What the routes depend on, typed: the running dashboard, its database, the bearer scheme, and 404s."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPBearer

from services.dashboard.context import Context
from services.dashboard.db import Reader

# Documents the bearer scheme in OpenAPI; the check itself is BearerMiddleware, before any body is read.
bearer = HTTPBearer(auto_error=False, description="the token printed at the dashboard's first start")


def get_context(request: Request) -> Context:
    return request.app.state.ctx


ContextDep = Annotated[Context, Depends(get_context)]


def get_db(ctx: ContextDep) -> Reader:
    return ctx.reader


DbDep = Annotated[Reader, Depends(get_db)]


def not_found(what: str, key) -> HTTPException:
    return HTTPException(status_code=404, detail=f"unknown {what} {key!r}")


def found(value, what: str, key):
    """``value``, or a 404 for ``key`` when there is none."""
    if value is None:
        raise not_found(what, key)
    return value
