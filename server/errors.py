"""Domain errors and the one place they become ``{"error", "detail"}`` HTTP responses."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any, Literal

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy.exc import IntegrityError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

log = logging.getLogger(__name__)


ErrorKind = Literal[
    "bad_request",
    "invalid_input",
    "unauthorized",
    "forbidden",
    "not_found",
    "method_not_allowed",
    "conflict",
    "payload_too_large",
    "internal_error",
]


class DomainError(Exception):
    """A request the service refuses; ``status_code`` and ``error`` pick the response."""

    status_code = 400
    error: ErrorKind = "bad_request"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class InvalidInput(DomainError):
    """The request is well-formed JSON but a field's value is unacceptable."""

    status_code = 422
    error: ErrorKind = "invalid_input"

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


class Unauthorized(DomainError):
    """No token, or a token that matches nobody."""

    status_code = 401
    error: ErrorKind = "unauthorized"


class Forbidden(DomainError):
    """A valid token without the right to do this."""

    status_code = 403
    error: ErrorKind = "forbidden"


class NotFound(DomainError):
    """An id that names nothing this caller may see."""

    status_code = 404
    error: ErrorKind = "not_found"


class Conflict(DomainError):
    """The request contradicts stored state (a second answer, a duplicate name)."""

    status_code = 409
    error: ErrorKind = "conflict"


class PayloadTooLarge(DomainError):
    """The request body exceeds the configured upload limit."""

    status_code = 413
    error: ErrorKind = "payload_too_large"


class ErrorBody(BaseModel):
    """The body of every error response."""

    error: ErrorKind
    detail: str


# Declared on every operation, so a client generated from the schema knows every answer.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorBody, "description": description}
    for code, description in (
        (400, "the body could not be decoded (not UTF-8, not JSON)"),
        (401, "no token, or an unknown one"),
        (403, "the token lacks the right"),
        (404, "no such object visible to the caller"),
        (409, "the request conflicts with stored state"),
        (413, "the body exceeds the upload limit"),
        (422, "a field's value is unacceptable; detail names the field"),
    )
}
_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")
# Kinds of framework errors (routing, body decoding) by status.
_HTTP_KINDS: dict[int, ErrorKind] = {
    400: "bad_request",
    404: "not_found",
    405: "method_not_allowed",
    413: "payload_too_large",
    422: "invalid_input",
}


def error_response(
    status_code: int, error: ErrorKind, detail: str, headers: Mapping[str, str] | None = None
) -> JSONResponse:
    """The one error body shape."""
    content = {"error": error, "detail": detail}
    return JSONResponse(status_code=status_code, content=content, headers=headers)


def describe_validation_errors(errors: Sequence[Any]) -> str:
    """Pydantic errors as ``field.path: message; ...`` (the request part dropped)."""
    parts = []
    for err in errors:
        loc = [str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path")]
        parts.append(f"{'.'.join(loc) or 'body'}: {err.get('msg', 'invalid')}")
    return "; ".join(parts[:5]) + (f" (and {len(parts) - 5} more)" if len(parts) > 5 else "")


def _allowed_methods(request: Request) -> str:
    """The methods some route answers on the request's path (Starlette names one route's)."""
    allowed = []
    for method in _METHODS:
        scope = {**request.scope, "method": method}
        if any(route.matches(scope)[0] is Match.FULL for route in request.app.router.routes):
            allowed.append(method)
    return ", ".join(allowed)


def register_exception_handlers(app: FastAPI) -> None:
    """Map domain, validation and HTTP errors to ``{error, detail}``; never leak a trace."""

    @app.exception_handler(DomainError)
    async def _domain(_: Request, exc: DomainError) -> JSONResponse:
        return error_response(exc.status_code, exc.error, exc.detail)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return error_response(422, "invalid_input", describe_validation_errors(exc.errors()))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        fallback: ErrorKind = "bad_request" if exc.status_code < 500 else "internal_error"
        error = _HTTP_KINDS.get(exc.status_code, fallback)
        detail = str(exc.detail)
        if exc.status_code == 400:
            detail = f"body: {detail} (send UTF-8 JSON)"
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            headers["Allow"] = _allowed_methods(request)
        return error_response(exc.status_code, error, detail, headers)

    @app.exception_handler(IntegrityError)
    async def _integrity(_: Request, exc: IntegrityError) -> JSONResponse:
        # A uniqueness race the services could not pre-check; the transaction was rolled back.
        log.info("integrity error mapped to 409: %s", exc.orig)
        return error_response(409, "conflict", "the request conflicts with stored data")

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error", exc_info=exc)
        return error_response(500, "internal_error", "unexpected server error")
