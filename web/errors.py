"""Error rendering for the REST API.

:class:`Refused` carries validation problems: ``{"detail": reason, "problems": [{path, message}]}``.
The runtime's :class:`web.runtime.NotFound` and :class:`web.runtime.Conflict` become 404 and
409 with ``{"detail": reason}`` here, once, instead of in every route.

Framework refusals take the same shape, so the OpenAPI document (:mod:`web.openapi`) can
declare one error schema: FastAPI's request validation errors become 422 with one problem
per invalid field, and a method a path does not support is a 405 whose ``Allow`` header
lists every method of that path (Starlette names only the first matching route's), also
when a path parameter of another method's route happened to match (e.g. ``POST
/api/missions/{id}/events`` is a 405, not a 422 about ``action``).
"""

from __future__ import annotations

import re
from typing import Any
from urllib.parse import unquote

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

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

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = list(exc.errors())
        if errors and all(e.get("loc", ("",))[0] == "path" for e in errors):
            # The path fits this method's route only by its template (its parameters are
            # invalid) while other methods serve it: the method is what is wrong.
            allowed = allowed_methods(request)
            if allowed and request.method not in allowed:
                return _method_not_allowed(allowed)
        problems = [{"path": _loc(e.get("loc", ())), "message": str(e.get("msg", "invalid"))} for e in errors]
        summary = "; ".join(f"{p['path']}: {p['message']}" for p in problems[:3]) or "invalid request"
        return JSONResponse({"detail": f"invalid request: {summary}", "problems": problems}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 405:
            return _method_not_allowed(allowed_methods(request))
        headers = getattr(exc, "headers", None)
        if exc.status_code < 200 or exc.status_code in (204, 304):
            return Response(status_code=exc.status_code, headers=headers)  # no body allowed
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=headers)

    @app.exception_handler(Refused)
    async def _refused(_request: Request, exc: Refused) -> JSONResponse:
        problems = [{"path": p, "message": m} for p, m in exc.problems]
        return JSONResponse({"detail": exc.detail, "problems": problems}, status_code=exc.status)


def _loc(loc: tuple[object, ...] | list[object]) -> str:
    return ".".join(str(part) for part in loc) or "request"


_METHODS = ("GET", "POST", "PUT", "PATCH", "DELETE")


def allowed_methods(request: Request) -> list[str]:
    """Every method some route serves at this request's path (HEAD comes with GET).

    A route matches by its path template; one whose path parameters the OpenAPI document
    restricts (an ``enum``, from a ``Literal``) counts only when the values fit, so
    ``/api/missions/{id}/events`` does not advertise the POST of ``/{id}/{action}``.
    """
    methods: set[str] = set()
    for method in _METHODS:
        scope = {**request.scope, "type": "http", "method": method}
        routed = any(route.matches(scope)[0] == Match.FULL for route in request.app.router.routes)
        if routed and _documented_fit(request, method) is not False:
            methods.add(method)
    if "GET" in methods:
        methods.add("HEAD")
    return sorted(methods)


def _documented_fit(request: Request, method: str) -> bool | None:
    """Whether a documented ``method`` operation serves this path (None: none documented).

    A path that is itself documented (``/api/uavs/land-all``) is that resource only, not
    also an instance of a template (``/api/uavs/{uav_id}``).
    """
    paths: dict[str, Any] = request.app.openapi().get("paths", {})
    path = request.url.path
    if path in paths:
        return method.lower() in paths[path]
    found = None
    for template, item in paths.items():
        op = item.get(method.lower())
        m = re.match(_template_regex(template), path) if op is not None else None
        if m is None:
            continue
        found = False
        names = re.findall(r"{([^}/]+)}", template)
        enums = {p["name"]: p.get("schema", {}).get("enum") for p in op.get("parameters", []) if p.get("in") == "path"}
        if all(enums.get(n) is None or unquote(v) in enums[n] for n, v in zip(names, m.groups(), strict=True)):
            return True
    return found


def _template_regex(template: str) -> str:
    return "^" + re.sub(r"\\{[^}/]+\\}", "([^/]+)", re.escape(template)) + "$"


def _method_not_allowed(allowed: list[str]) -> JSONResponse:
    listed = ", ".join(allowed)
    return JSONResponse(
        {"detail": f"method not allowed here; this path supports: {listed or 'nothing'}"},
        status_code=405,
        headers={"Allow": listed},
    )
