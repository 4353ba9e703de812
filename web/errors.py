"""Refusals with validation problems: ``{"detail": reason, "problems": [{path, message}]}``."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse


class Refused(Exception):
    """An operator request refused with a reason and, for validation, the problems found."""

    def __init__(self, status: int, detail: str, problems: list[tuple[str, str]] | None = None) -> None:
        self.status = status
        self.detail = detail
        self.problems = problems or []
        super().__init__(detail)


def install(app: FastAPI) -> None:
    """Register the handler that renders :class:`Refused` as :class:`web.schemas.ErrorOut`."""

    @app.exception_handler(Refused)
    async def _refused(_request: Request, exc: Refused) -> JSONResponse:
        problems = [{"path": p, "message": m} for p, m in exc.problems]
        return JSONResponse({"detail": exc.detail, "problems": problems}, status_code=exc.status)
