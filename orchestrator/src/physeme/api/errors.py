"""HTTP errors of the REST service and the one JSON shape every error has.

Every error response, whatever produced it (a router, validation, routing, the body-size
limit, an unexpected exception), has the body::

    {"error": {"code": "job_terminal", "message": "job 7 is already completed ...",
               "details": null}}

``code`` is a stable machine-readable word; ``message`` is for people; ``details``
lists the offending fields of a 422. Routers turn domain errors (store, jobs) into
:class:`ApiError`; nothing below the routers knows about HTTP.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from physeme.errors import PhysemeError

logger = logging.getLogger(__name__)

#: Error codes of the plain HTTP errors raised by routing and by Starlette itself.
_STATUS_CODES: Mapping[int, str] = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    409: "conflict",
    413: "payload_too_large",
    415: "unsupported_media_type",
    422: "invalid_request",
    503: "unavailable",
}


class ApiError(Exception):
    """An error response: HTTP status, stable code, message for people.

    Args:
        status: The HTTP status code.
        code: A stable word for programs, e.g. ``"idempotency_conflict"``.
        message: What went wrong and what to do, for people.
        headers: Extra response headers (e.g. ``WWW-Authenticate``).
    """

    def __init__(
        self, status: int, code: str, message: str, headers: Mapping[str, str] | None = None
    ) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.headers = dict(headers or {})


class PathOutsideRootsError(PhysemeError):
    """A file path in a request does not resolve inside the configured data roots."""


def error_body(code: str, message: str, details: Sequence[Any] | None = None) -> dict[str, Any]:
    """The JSON body of an error response."""
    return {"error": {"code": code, "message": message, "details": details}}


def error_response(
    status: int,
    code: str,
    message: str,
    *,
    details: Sequence[Any] | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """A JSON error response in the service's one error shape."""
    return JSONResponse(
        error_body(code, message, details), status_code=status, headers=dict(headers or {})
    )


def _location(loc: Sequence[Any]) -> list[str | int]:
    return [part if isinstance(part, int) else str(part) for part in loc]


def _validation_details(error: RequestValidationError) -> list[dict[str, Any]]:
    return [
        {"loc": _location(item.get("loc", ())), "message": str(item.get("msg", "invalid"))}
        for item in error.errors()
    ]


def _validation_message(details: Sequence[Mapping[str, Any]]) -> str:
    if not details:
        return "invalid request"
    parts = [
        f"{'.'.join(str(p) for p in d['loc']) or 'request'}: {d['message']}" for d in details[:3]
    ]
    more = f" (and {len(details) - 3} more)" if len(details) > 3 else ""
    return "; ".join(parts) + more


async def _api_error(_request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, ApiError)
    return error_response(error.status, error.code, error.message, headers=error.headers)


async def _http_error(_request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, StarletteHTTPException)
    code = _STATUS_CODES.get(error.status_code, "http_error")
    message = str(error.detail) if error.detail else code.replace("_", " ")
    return error_response(error.status_code, code, message, headers=error.headers)


async def _validation_error(_request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, RequestValidationError)
    details = _validation_details(error)
    return error_response(422, "invalid_request", _validation_message(details), details=details)


async def _database_unavailable(_request: Request, error: Exception) -> JSONResponse:
    logger.warning("database unavailable: %s", error)
    return error_response(
        503, "database_unavailable", "the database is unavailable; try again later"
    )


async def _unexpected(_request: Request, error: Exception) -> JSONResponse:
    logger.exception("unexpected error", exc_info=error)
    return error_response(500, "internal_error", "internal server error (logged on the server)")


def install_error_handlers(app: FastAPI) -> None:
    """Makes every error of ``app`` answer in the one JSON error shape."""
    app.add_exception_handler(ApiError, _api_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(OperationalError, _database_unavailable)
    app.add_exception_handler(Exception, _unexpected)
