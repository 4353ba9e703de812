"""Error rendering for the REST API.

:class:`Refused` carries validation problems: ``{"detail": reason, "problems": [{path, message}]}``.
The runtime's :class:`web.runtime.NotFound` and :class:`web.runtime.Conflict` become 404 and
409 with ``{"detail": reason}`` here, once, instead of in every route.
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from web.runtime import Conflict, NotFound


class Refused(Exception):
    """An operator request refused with a reason and, for validation, the problems found."""

    def __init__(self, status: int, detail: str, problems: list[tuple[str, str]] | None = None) -> None:
        self.status = status
        self.detail = detail
        self.problems = problems or []
        super().__init__(detail)


def install(app: FastAPI) -> None:
    """Register the handlers: :class:`Refused` as :class:`web.schemas.ErrorOut`, NotFound as
    404 and Conflict as 409."""

    @app.exception_handler(NotFound)
    async def _not_found(_request: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Conflict)
    async def _conflict(_request: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(Refused)
    async def _refused(_request: Request, exc: Refused) -> JSONResponse:
        problems = [{"path": p, "message": m} for p, m in exc.problems]
        return JSONResponse({"detail": exc.detail, "problems": problems}, status_code=exc.status)
