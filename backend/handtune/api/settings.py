"""Server settings, passed to :func:`handtune.api.create_app` (never import-time globals)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Literal

from .vendor import FRONTEND_ENV, REPO_FRONTEND


def _default_frontend() -> Path:
    override = os.environ.get(FRONTEND_ENV)  # another copy of frontend/ (e.g. in Docker)
    return Path(override) if override else REPO_FRONTEND


@dataclasses.dataclass(frozen=True)
class Settings:
    """
    Attributes:
        data_dir: the store's directory (database, token, session and decoder files).
        host, port: where uvicorn binds (the app itself does not bind).
        viser_port: the 3D viewer's port (the live services use it); None: no viewer.
        upload_max_bytes: largest accepted upload body.
        token: the access token; None: read ``data_dir/token`` or make one there.
        demo: on a first start (no sessions) simulate a session and train a decoder.
        job_workers: worker processes (or threads) for jobs and evaluations; 1 by default
            (a 2-core clinic server: one core for the API and the live loop, one for jobs;
            each worker holds ~120 MB of numeric libraries plus the session it works on).
        quick_workers: worker processes (or threads) of the second pool, for quick calls
            (evaluations, simulations, imports) so that they never wait behind a long job;
            1 by default (one more process of ~120 MB plus the session it works on).
        job_executor: ``"process"`` (default: numeric work never holds the server's GIL) or
            ``"thread"`` (tests).
        frontend_dir: the dashboard served at ``/`` (default ``$HANDTUNE_FRONTEND_DIR`` or
            the repository's ``frontend/``); None or without ``index.html``: not served.
        live: start the live services (viser, real-time loop) in the lifespan.
    """

    data_dir: Path = Path("sessions")
    host: str = "127.0.0.1"
    port: int = 8000
    viser_port: int | None = 8080
    upload_max_bytes: int = 1024**3
    token: str | None = None
    demo: bool = False
    job_workers: int = 1
    quick_workers: int = 1
    job_executor: Literal["process", "thread"] = "process"
    frontend_dir: Path | None = dataclasses.field(default_factory=_default_frontend)
    live: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "data_dir", Path(self.data_dir))
        if self.frontend_dir is not None:
            object.__setattr__(self, "frontend_dir", Path(self.frontend_dir))
        if self.upload_max_bytes < 1:
            raise ValueError(f"upload_max_bytes: expected >= 1, got {self.upload_max_bytes}")
        if self.job_workers < 1:
            raise ValueError(f"job_workers: expected >= 1, got {self.job_workers}")
        if self.quick_workers < 1:
            raise ValueError(f"quick_workers: expected >= 1, got {self.quick_workers}")
        if self.job_executor not in ("process", "thread"):
            raise ValueError(f"job_executor: expected 'process' or 'thread', got {self.job_executor!r}")
