"""An HTTP client of the REST service (what ``physeme jobs ...`` uses).

Responses are parsed into the service's own schemas, so a client and a server of the
same release agree on every field. Errors are :class:`ApiClientError` with the server's
error code and message (or why the server could not be reached).
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from types import TracebackType
from typing import Any, Self, TypeVar

import httpx
from pydantic import BaseModel, ValidationError

from physeme.api.schemas import JobPagePublic, JobPublic
from physeme.errors import PhysemeError

_M = TypeVar("_M", bound=BaseModel)


class ApiClientError(PhysemeError):
    """A request to the REST service failed.

    Attributes:
        status: The HTTP status, or None when no answer came.
        code: The server's error code (``"job_terminal"``, ...), or ``"unreachable"``.
    """

    def __init__(self, message: str, *, status: int | None = None, code: str = "error") -> None:
        super().__init__(message)
        self.status = status
        self.code = code


def new_idempotency_key() -> str:
    """A fresh random idempotency key."""
    return f"cli-{uuid.uuid4()}"


class ApiClient:
    """A client of one server with one token.

    Args:
        server: Base URL, e.g. ``http://127.0.0.1:8080``.
        token: API token (``phy_<id>_<secret>``); None for public routes only.
        timeout: Seconds per request.
        retries: Times a connection that cannot be made is retried (submissions are
            idempotent, so this is safe for every call).
        transport: A custom httpx transport (tests).
    """

    def __init__(
        self,
        server: str,
        token: str | None,
        *,
        timeout: float = 30.0,
        retries: int = 2,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.server = server.rstrip("/")
        headers = {"Accept": "application/json"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        self._http = httpx.Client(
            base_url=self.server,
            headers=headers,
            timeout=timeout,
            transport=transport if transport is not None else httpx.HTTPTransport(retries=retries),
        )

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Closes the connection pool."""
        self._http.close()

    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as error:
            raise ApiClientError(
                f"cannot reach the server at {self.server}: {error}", code="unreachable"
            ) from None
        if response.is_success:
            return response
        code, message = "http_error", response.reason_phrase or "request failed"
        try:
            body = response.json()
            code = str(body["error"]["code"])
            message = str(body["error"]["message"])
        except (ValueError, KeyError, TypeError):
            pass
        raise ApiClientError(
            f"{method} {path}: {response.status_code} {code}: {message}",
            status=response.status_code,
            code=code,
        )

    def _parse(self, model: type[_M], response: httpx.Response) -> _M:
        try:
            return model.model_validate_json(response.content)
        except ValidationError as error:
            raise ApiClientError(
                f"{response.request.method} {response.request.url.path}: the server's answer "
                f"is not a {model.__name__} ({error.error_count()} problem(s)); is it a "
                "physeme server of the same release?",
                status=response.status_code,
                code="bad_response",
            ) from None

    def submit_job(
        self, body: dict[str, Any], *, idempotency_key: str | None = None
    ) -> tuple[JobPublic, bool]:
        """Submits a job (a :class:`~physeme.api.schemas.JobCreate` as JSON).

        Returns:
            ``(job, created)``: ``created`` is False when the server replayed an earlier
            submission under the same key.
        """
        key = idempotency_key or new_idempotency_key()
        response = self._request("POST", "/v1/jobs", json=body, headers={"Idempotency-Key": key})
        return self._parse(JobPublic, response), response.status_code == 202

    def list_jobs(
        self,
        *,
        states: Sequence[str] = (),
        kind: str | None = None,
        limit: int = 50,
        cursor: int | None = None,
    ) -> JobPagePublic:
        """One page of jobs, newest first."""
        params: list[tuple[str, str | int]] = [("state", s) for s in states]
        params.append(("limit", limit))
        if kind is not None:
            params.append(("kind", kind))
        if cursor is not None:
            params.append(("cursor", cursor))
        return self._parse(JobPagePublic, self._request("GET", "/v1/jobs", params=params))

    def get_job(self, job_id: int) -> JobPublic:
        """A job and its progress."""
        return self._parse(JobPublic, self._request("GET", f"/v1/jobs/{job_id}"))

    def cancel_job(self, job_id: int) -> JobPublic:
        """Cancels a job; ApiClientError with code ``job_terminal`` if it has finished."""
        return self._parse(JobPublic, self._request("POST", f"/v1/jobs/{job_id}/cancel"))
