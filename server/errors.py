"""Domain errors and the one place they become ``{"error", "detail"}`` HTTP responses."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger(__name__)


class DomainError(Exception):
    """A request the service refuses; ``status_code`` and ``error`` pick the response."""

    status_code = 400
    error = "bad_request"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class InvalidInput(DomainError):
    """The request is well-formed JSON but a field's value is unacceptable."""

    status_code = 422
    error = "invalid_input"

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


class Unauthorized(DomainError):
    """No token, or a token that matches nobody."""

    status_code = 401
    error = "unauthorized"


class Forbidden(DomainError):
    """A valid token without the right to do this."""

    status_code = 403
    error = "forbidden"


class NotFound(DomainError):
    """An id that names nothing this caller may see."""

    status_code = 404
    error = "not_found"


class Conflict(DomainError):
    """The request contradicts stored state (a second answer, a duplicate name)."""

    status_code = 409
    error = "conflict"


class PayloadTooLarge(DomainError):
    """The request body exceeds the configured upload limit."""

    status_code = 413
    error = "payload_too_large"


def error_response(status_code: int, error: str, detail: str) -> JSONResponse:
    """The one error body shape."""
    return JSONResponse(status_code=status_code, content={"error": error, "detail": detail})


def describe_validation_errors(errors: Sequence[Any]) -> str:
    """Pydantic errors as ``field.path: message; ...`` (the request part dropped)."""
    parts = []
    for err in errors:
        loc = [str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path")]
        parts.append(f"{'.'.join(loc) or 'body'}: {err.get('msg', 'invalid')}")
    return "; ".join(parts[:5]) + (f" (and {len(parts) - 5} more)" if len(parts) > 5 else "")


def register_exception_handlers(app: FastAPI) -> None:
    """Map domain, validation and HTTP errors to ``{error, detail}``; never leak a trace."""

    @app.exception_handler(DomainError)
    async def _domain(_: Request, exc: DomainError) -> JSONResponse:
        return error_response(exc.status_code, exc.error, exc.detail)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return error_response(422, "invalid_input", describe_validation_errors(exc.errors()))

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        error = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return error_response(exc.status_code, error, str(exc.detail))

    @app.exception_handler(IntegrityError)
    async def _integrity(_: Request, exc: IntegrityError) -> JSONResponse:
        # A uniqueness race the services could not pre-check; the transaction was rolled back.
        log.info("integrity error mapped to 409: %s", exc.orig)
        return error_response(409, "conflict", "the request conflicts with stored data")

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error", exc_info=exc)
        return error_response(500, "internal_error", "unexpected server error")
