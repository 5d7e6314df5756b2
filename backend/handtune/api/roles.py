"""Roles on every endpoint, as FastAPI dependencies (docs/security.md, "Roles"):
``require("admin")`` on a router or route, and ``by_method()``, which lets a ``viewer`` read
(GET, HEAD, a WebSocket) and asks ``clinician`` for everything else. :func:`route_roles`
lists what each route needs, read from the dependencies themselves (docs/api.md and the
tests use it)."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from starlette.requests import HTTPConnection

from .access import Principal, principal_of
from .errors import ApiError

READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def _refuse(conn: HTTPConnection, principal: Principal | None, role: str) -> None:
    method = conn.scope.get("method", "WEBSOCKET")
    where = f"{method} {conn.url.path}"
    if principal is None:
        raise ApiError(401, f"{where}: not signed in", headers={"WWW-Authenticate": "Bearer"})
    raise ApiError(403, f"{where}: needs the role {role!r} or higher; account "
                        f"{principal.username!r} is a {principal.role}")


class Require:
    """A dependency: the request's principal when it has ``role`` or a higher one, else 403
    (401 when nobody signed in)."""

    def __init__(self, role: str):
        self.role = role

    def roles(self, method: str) -> str:
        return self.role

    async def __call__(self, conn: HTTPConnection) -> Principal:
        principal = principal_of(conn.scope)
        if principal is None or not principal.may(self.role):
            _refuse(conn, principal, self.role)
        return principal  # type: ignore[return-value]


class ByMethod(Require):
    """``read`` for GET, HEAD and WebSockets (the live stream is read-only), ``write`` for
    every other method."""

    def __init__(self, read: str = "viewer", write: str = "clinician"):
        super().__init__(write)
        self.read, self.write = read, write

    def roles(self, method: str) -> str:
        return self.read if method in READ_METHODS or method == "WEBSOCKET" else self.write

    async def __call__(self, conn: HTTPConnection) -> Principal:
        role = self.roles(conn.scope.get("method", "WEBSOCKET").upper())
        principal = principal_of(conn.scope)
        if principal is None or not principal.may(role):
            _refuse(conn, principal, role)
        return principal  # type: ignore[return-value]


def require(role: str) -> Require:
    return Require(role)


def by_method(read: str = "viewer", write: str = "clinician") -> ByMethod:
    return ByMethod(read, write)


def route_roles(app: FastAPI) -> list[dict[str, Any]]:
    """``[{"method", "path", "role"}]`` of every route; ``role`` None for an open one (the
    strictest requirement wins when a route has several)."""
    from fastapi.routing import APIRoute, APIWebSocketRoute

    order = {"viewer": 0, "clinician": 1, "admin": 2}
    out = []
    for route, context in _routes(app):
        if not isinstance(route, APIRoute | APIWebSocketRoute):
            continue
        dependant = (getattr(context, "dependant", None)
                     or getattr(getattr(context, "starlette_route", None), "dependant", None)
                     or route.dependant)
        path = getattr(context, "path", None) or route.path
        methods = (sorted(getattr(context, "methods", None) or route.methods)
                   if isinstance(route, APIRoute) else ["WEBSOCKET"])
        calls = [d.call for d in _dependants(dependant)]
        for method in methods:
            needed = [c.roles(method) for c in calls if isinstance(c, Require)]
            role = max(needed, key=order.__getitem__) if needed else None
            out.append({"method": method, "path": path, "role": role})
    return out


def _routes(app: FastAPI) -> list[tuple[Any, Any]]:
    """``(route, its effective context or None)`` of every route, routers included (FastAPI
    keeps included routers whole and merges their dependencies per route)."""
    try:
        from fastapi.routing import _iter_routes_with_context
    except ImportError:  # a FastAPI that copies included routes into app.routes
        return [(route, None) for route in app.routes]
    return list(_iter_routes_with_context(app.routes))


def _dependants(dependant: Any) -> list[Any]:
    found = []
    for sub in dependant.dependencies:
        found.append(sub)
        found.extend(_dependants(sub))
    return found
