"""The one exception of the application layer: a request that cannot be served as asked.

Framework-free (the live package and the services raise it); the API answers it with its
``status`` and ``{"error", "detail"}``, the CLI prints it."""

from __future__ import annotations


class Refused(RuntimeError):
    """A request refused with the HTTP status that says why (409 conflict, 422 invalid, ...)."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


class LiveError(Refused):
    """A live request — the loop, the task, the signal monitor or a recording — that cannot be
    served now (``status`` is the HTTP status to answer)."""
