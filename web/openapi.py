"""The OpenAPI document, made to match what the server really returns.

FastAPI's generated document falls short in three ways, each fixed once here instead of in
every route:

* its 422 responses name ``HTTPValidationError``, while the server renders every refusal
  (validation included, see :mod:`web.errors`) as :class:`web.schemas.ErrorOut`;
* it omits codes the framework itself returns: 400 (a body that is not JSON) on operations
  with a body, 401 on every token-checked operation, 422 on those with parameters;
* error responses declared as ``{404: {}}`` have no body schema.

:func:`install` replaces ``app.openapi`` with a cached, corrected document.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from web.schemas import ErrorOut

_ERROR_REF = {"$ref": "#/components/schemas/ErrorOut"}
_DESCRIPTIONS = {
    "400": "The body is not valid JSON",
    "401": "Missing or invalid token",
    "403": "Needs an operator token",
    "404": "Not found",
    "409": "Not allowed in the current state",
    "422": "Refused: the reason, and the problems found",
}
_PUBLIC = {("/api/health", "get")}
"""Operations that need no token (no 401)."""


def _fix_operation(path: str, method: str, op: dict[str, Any]) -> None:
    responses: dict[str, Any] = op.setdefault("responses", {})
    needed = set()
    if (path, method) not in _PUBLIC:
        needed.add("401")
    if "requestBody" in op:
        needed |= {"400", "422"}
    if op.get("parameters"):
        needed.add("422")
    for code in needed:
        responses.setdefault(code, {})
    for code, resp in responses.items():
        if not code.startswith("4"):
            continue
        resp["description"] = resp.get("description") or _DESCRIPTIONS.get(code, "Refused")
        if resp.get("description") == "Validation Error":
            resp["description"] = _DESCRIPTIONS["422"]
        resp["content"] = {"application/json": {"schema": _ERROR_REF}}


def corrected_openapi(app: FastAPI) -> dict[str, Any]:
    """The app's OpenAPI document with every error response as it is really sent."""
    doc = get_openapi(
        title=app.title, version=app.version, description=app.description, routes=app.routes, tags=app.openapi_tags
    )
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    for name, schema in ErrorOut.model_json_schema(ref_template="#/components/schemas/{model}")["$defs"].items():
        schemas.setdefault(name, schema)
    error_schema = ErrorOut.model_json_schema(ref_template="#/components/schemas/{model}")
    error_schema.pop("$defs", None)
    schemas["ErrorOut"] = error_schema
    for path, item in doc.get("paths", {}).items():
        for method, op in item.items():
            if isinstance(op, dict) and "responses" in op:
                _fix_operation(path, method, op)
    for unused in ("HTTPValidationError", "ValidationError"):
        schemas.pop(unused, None)
    return doc


def install(app: FastAPI) -> None:
    """Serve the corrected document at ``/openapi.json`` (built once, on first request)."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = corrected_openapi(app)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
