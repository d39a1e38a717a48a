"""The bearer token that every changing request needs, and the middleware that checks it first.

The token is made at first start (``secrets.token_urlsafe``), kept in a file only its owner may read
(0600, written atomically) and printed once, when it is made; or it is given: $RLNAV_DASHBOARD_TOKEN, or
a file made beforehand (``--token-file``, $RLNAV_DASHBOARD_TOKEN_FILE: a Compose secret). The check is an ASGI middleware in front
of the whole app, so a request without a valid token gets 401 before its body is read or parsed.
"""

from __future__ import annotations

import hmac
import json
import os
import secrets
import stat
from pathlib import Path

from rlnav.runtime import atomic_write

SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}
MIN_TOKEN_CHARS = 16


def load_or_create_token(path: Path) -> tuple[str, bool]:
    """(token, created). A token file readable by others is refused: its token may have leaked."""
    path = Path(path)
    if path.exists():
        mode = stat.S_IMODE(path.stat().st_mode)
        if mode & 0o077:
            raise PermissionError(f"{path}: token file has mode {mode:o}; it must be 600 (chmod 600 {path})")
        token = path.read_text().strip()
        if len(token) < MIN_TOKEN_CHARS:
            raise ValueError(f"{path}: token file holds no usable token (delete it to make a new one)")
        return token, False
    token = secrets.token_urlsafe(32)
    old = os.umask(0o077)
    try:
        atomic_write(path, token + "\n", mode=0o600)
    finally:
        os.umask(old)
    os.chmod(path, 0o600)
    return token, True


def load_token(given: str | None, path: Path, path_given: bool) -> tuple[str, bool, str]:
    """(token, created, where it is): the given one (from the environment) if any, else the file's."""
    if given is None:
        token, created = load_or_create_token(path)
        return token, created, str(path)
    if path_given:
        raise ValueError("both $RLNAV_DASHBOARD_TOKEN and a token file are given: give one")
    if len(given.strip()) < MIN_TOKEN_CHARS:
        raise ValueError(f"$RLNAV_DASHBOARD_TOKEN holds no usable token (at least {MIN_TOKEN_CHARS} characters)")
    return given.strip(), False, "$RLNAV_DASHBOARD_TOKEN"


def token_ok(header: str | None, token: str) -> bool:
    if not header:
        return False
    scheme, _, value = header.partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(value.strip().encode(), token.encode())


class BearerMiddleware:
    """401 for any non-GET/HEAD/OPTIONS HTTP request without ``Authorization: Bearer <token>``."""

    def __init__(self, app, token: str):
        self.app = app
        self.token = token

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] not in SAFE_METHODS:
            headers = dict(scope.get("headers") or [])
            auth = headers.get(b"authorization", b"").decode("latin-1")
            if not token_ok(auth, self.token):
                body = json.dumps({"detail": "missing or invalid bearer token"}).encode()
                await send({"type": "http.response.start", "status": 401,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"www-authenticate", b"Bearer"),
                                        (b"content-length", str(len(body)).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)
