"""Injected dependencies shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from web.runtime import Runtime


async def get_runtime(request: Request) -> Runtime:
    """The app's :class:`Runtime` (one per app, created by :func:`web.app.create_app`)."""
    return request.app.state.runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]

ERRORS = {
    401: {"description": "Missing or invalid token"},
    403: {"description": "Needs an operator token"},
}
