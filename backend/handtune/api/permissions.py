"""What an account may not do, for the page (issue 27): ``GET /api/auth/me`` answers
``refused``, ``{"METHOD /path": role}`` for every route the account's role is too low for
(path parameters written ``{}``, e.g. ``"DELETE /api/sessions/{}": "clinician"``). The page
shows each control that calls such a route read-only with the reason, or not at all, instead
of offering it and answering 403: one role table, :func:`handtune.api.roles.route_roles`, read
from the routes' own dependencies."""

from __future__ import annotations

import re
from typing import Any

from .access import RANK
from .roles import route_roles

_PARAM = re.compile(r"\{[^}]*\}")


def _needed(app: Any) -> dict[str, str]:
    """``{"METHOD /path/{}": role}`` of every route that needs a role (computed once)."""
    table = getattr(app.state, "route_needs", None)
    if table is None:
        table = {}
        for row in route_roles(app):
            if row["role"] is not None and row["method"] not in ("HEAD", "OPTIONS"):
                table[f"{row['method']} {_PARAM.sub('{}', row['path'])}"] = row["role"]
        app.state.route_needs = table
    return table


def refused(app: Any, role: str) -> dict[str, str]:
    """The routes ``role`` may not call, each with the role it needs."""
    rank = RANK.get(role, -1)
    return {key: needs for key, needs in sorted(_needed(app).items()) if RANK[needs] > rank}
