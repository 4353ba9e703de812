"""Operator authentication: bearer tokens in two roles, checked by FastAPI dependencies.

``viewer`` may read everything; ``operator`` may also command (missions, UAVs, edits).
Every route depends on one of :func:`require_viewer` or :func:`require_operator`, so an
unauthenticated request is refused with 401 and a viewer's command with 403. Websockets
(which browsers cannot give headers) may pass ``?token=``.
"""

from __future__ import annotations

import secrets
from typing import Annotated, Literal

from fastapi import Depends, HTTPException, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from web.settings import Settings

Role = Literal["viewer", "operator"]
_bearer = HTTPBearer(auto_error=False, description="Operator or viewer token")


def role_of(settings: Settings, token: str | None) -> Role | None:
    """The role a token grants, or None. Comparisons are constant-time."""
    if not token:
        return None
    if any(secrets.compare_digest(token, t) for t in settings.operator_tokens):
        return "operator"
    if any(secrets.compare_digest(token, t) for t in settings.viewer_tokens):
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


def websocket_role(ws: WebSocket) -> Role | None:
    """Role of a websocket from its ``Authorization`` header or ``token`` query parameter."""
    settings: Settings = ws.app.state.runtime.settings
    header = ws.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token:
        token = ws.query_params.get("token", "")
    return role_of(settings, token.strip() or None)


Viewer = Annotated[Role, Depends(require_viewer)]
Operator = Annotated[Role, Depends(require_operator)]
