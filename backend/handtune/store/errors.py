"""The store's errors; the API maps them to HTTP answers (404, 409, 412)."""

from __future__ import annotations


class StoreError(Exception):
    """Base of the store's errors."""


class NotFound(StoreError, LookupError):
    def __init__(self, kind: str, ident: str):
        super().__init__(f"{kind} {ident!r} not found")
        self.kind, self.ident = kind, ident


class Busy(StoreError):
    """A job still works on what the caller wants to delete."""


class StaleVersion(StoreError):
    """The caller's parameter version is not the current one."""

    def __init__(self, decoder: str, expected: int, current: int):
        super().__init__(
            f"params of decoder {decoder!r}: version {expected} is stale, current is {current}"
        )
        self.expected, self.current = expected, current
