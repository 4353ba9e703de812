"""Operator authentication: bearer tokens in two roles, checked by FastAPI dependencies.

``viewer`` may read everything; ``operator`` may also command (missions, UAVs, edits).
Every route depends on one of :func:`require_viewer` or :func:`require_operator`, so an
unauthenticated request is refused with 401 and a viewer's command with 403.

Tokens never travel in URLs (uvicorn and any proxy log the request line): browsers, which
cannot give a websocket headers, send ``{"type": "auth", "token": ...}`` as their first
message instead (see :func:`websocket_role`). Tokens are compared as UTF-8 bytes, so a
token with non-ASCII characters is simply invalid (401), never an error.
"""

from __future__ import annotations

import asyncio
import json
import secrets
from typing import Annotated, Literal

from fastapi import Depends, HTTPException, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from web.settings import Settings

Role = Literal["viewer", "operator"]
_bearer = HTTPBearer(auto_error=False, description="Operator or viewer token")


def token_matches(given: str, expected: str) -> bool:
    """Constant-time comparison of two tokens as UTF-8 bytes (any text, ASCII or not)."""
    return secrets.compare_digest(given.encode("utf-8", "surrogateescape"), expected.encode("utf-8", "surrogateescape"))


def role_of(settings: Settings, token: str | None) -> Role | None:
    """The role a token grants, or None. Comparisons are constant-time."""
    if not token:
        return None
    if any(token_matches(token, t) for t in settings.operator_tokens):
        return "operator"
    if any(token_matches(token, t) for t in settings.viewer_tokens):
        return "viewer"
    return None


def _settings(request: Request) -> Settings:
    return request.app.state.runtime.settings


async def require_viewer(
    request: Request, creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> Role:
    """Any valid token (viewer or operator)."""
    if creds is None:
        raise HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})
    role = role_of(_settings(request), creds.credentials)
    if role is None:
        raise HTTPException(401, "invalid token", headers={"WWW-Authenticate": "Bearer"})
    return role


async def require_operator(role: Annotated[Role, Depends(require_viewer)]) -> Role:
    """An operator token."""
    if role != "operator":
        raise HTTPException(403, "this needs an operator token; yours is a viewer token")
    return role


AUTH_TIMEOUT_S = 5.0
"""How long a websocket may take to send its ``auth`` message."""


class WebsocketAuthError(Exception):
    """A websocket's credentials were missing, malformed or invalid (the message says which)."""


def websocket_header_token(ws: WebSocket) -> str | None:
    """The bearer token of a websocket's ``Authorization`` header, if any."""
    scheme, _, token = ws.headers.get("authorization", "").partition(" ")
    return token.strip() or None if scheme.lower() == "bearer" else None


async def websocket_role(ws: WebSocket, timeout: float = AUTH_TIMEOUT_S) -> Role:
    """Authenticate an accepted websocket: its bearer header, else its first message.

    The first message must be ``{"type": "auth", "token": "..."}``. A ``token`` query
    parameter is refused outright: a URL ends up in access logs.

    Raises:
        WebsocketAuthError: with the reason, when no valid token arrived.
    """
    if "token" in ws.query_params:
        raise WebsocketAuthError('tokens in URLs are refused (they get logged); send {"type": "auth", "token": ...}')
    settings: Settings = ws.app.state.runtime.settings
    token = websocket_header_token(ws)
    if token is None:
        try:
            frame = await asyncio.wait_for(ws.receive(), timeout)
        except TimeoutError:
            raise WebsocketAuthError(f"no auth message within {timeout:g} s") from None
        if frame["type"] == "websocket.disconnect":
            raise WebsocketAuthError("closed before authenticating")
        try:
            msg = json.loads(frame.get("text") or frame.get("bytes") or b"")
        except ValueError:
            raise WebsocketAuthError('the first message must be JSON {"type": "auth", "token": ...}') from None
        if not isinstance(msg, dict) or msg.get("type") != "auth" or not isinstance(msg.get("token"), str):
            raise WebsocketAuthError('the first message must be {"type": "auth", "token": "<token>"}')
        token = msg["token"]
    role = role_of(settings, token)
    if role is None:
        raise WebsocketAuthError("invalid token")
    return role


Viewer = Annotated[Role, Depends(require_viewer)]
Operator = Annotated[Role, Depends(require_operator)]
