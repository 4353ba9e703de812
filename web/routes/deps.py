"""Injected dependencies shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Query, Request

from web.runtime import Runtime


async def get_runtime(request: Request) -> Runtime:
    """The app's :class:`Runtime` (one per app, created by :func:`web.app.create_app`)."""
    return request.app.state.runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]

SQLITE_MAX_INT = 2**63 - 1
"""Largest integer the store's SQLite columns hold; larger query values are refused (422)."""

Since = Annotated[
    int, Query(ge=0, le=SQLITE_MAX_INT, description="return events with a sequence number above this one")
]

ERRORS = {
    401: {"description": "Missing or invalid token"},
    403: {"description": "Needs an operator token"},
}
