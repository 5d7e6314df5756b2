"""Server settings, passed to :func:`handtune.api.create_app` (never import-time globals)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Literal

from .bodies import JSON_MAX_BYTES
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
        json_max_bytes: largest accepted body of any other request (2 MiB; decoder imports
            have their own 64 MiB), refused with 413 before it is parsed.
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
        session_idle_s: a signed-in browser is signed out after this long without the
            person doing anything on the page (docs/security.md; default 15 min).
        session_max_s: and in any case this long after signing in (default 12 h).
        login_failures_per_user, login_failures_per_address: failed sign-ins allowed per
            account name and per client address within ``login_window_s``; beyond, 429.
        login_window_s: the rate limit's sliding window (default 15 min).
        secure_cookies: the cookies' ``Secure`` flag; None (default): set it when the request
            came over https (as uvicorn reports it, e.g. from a TLS proxy's
            ``X-Forwarded-Proto``).
        import_memory_bytes: what validating or importing one upload may allocate, derived
            arrays included (2 GiB; docs/formats.md, "Memory budget"); beyond it 413.
        raw_stream_bytes: raw signal (EMG, neural voltage) an upload may stream through the
            feature filters, as declared (8 GiB); beyond it 413.
        upload_idle_s: an upload that sends nothing for this long is dropped (408) and its
            temporary file removed (30 s).
        max_uploads: uploads received or validated at once; one more is refused with 429 (4).
        max_queued_jobs: this server's jobs queued or running at once; one more is refused
            with 429 (16).
        max_quick_calls: quick calls (imports, simulations, evaluations) waiting for or in
            the quick pool at once; one more is refused with 429 (8).
        audit_key_file: the key of the audit trail's seals (HMAC-SHA256), kept outside the
            database; None: ``$HANDTUNE_AUDIT_KEY_FILE``, else ``data_dir/audit.key`` (made on
            first start, mode 0600). A clinic may keep it on other storage (docs/design.md,
            "Audit trail").
    """

    data_dir: Path = Path("sessions")
    host: str = "127.0.0.1"
    port: int = 8000
    viser_port: int | None = 8080
    upload_max_bytes: int = 1024**3
    json_max_bytes: int = JSON_MAX_BYTES
    token: str | None = None
    demo: bool = False
    job_workers: int = 1
    quick_workers: int = 1
    job_executor: Literal["process", "thread"] = "process"
    frontend_dir: Path | None = dataclasses.field(default_factory=_default_frontend)
    live: bool = True
    session_idle_s: float = 15 * 60.0
    session_max_s: float = 12 * 3600.0
    login_failures_per_user: int = 5
    login_failures_per_address: int = 20
    login_window_s: float = 15 * 60.0
    secure_cookies: bool | None = None
    import_memory_bytes: int = 2 * 1024**3
    raw_stream_bytes: int = 8 * 1024**3
    upload_idle_s: float = 30.0
    max_uploads: int = 4
    max_queued_jobs: int = 16
    max_quick_calls: int = 8
    audit_key_file: Path | None = None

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
        if self.audit_key_file is not None:
            object.__setattr__(self, "audit_key_file", Path(self.audit_key_file))
        for name in ("import_memory_bytes", "raw_stream_bytes", "max_uploads",
                     "max_queued_jobs", "max_quick_calls"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if not self.upload_idle_s > 0:
            raise ValueError(f"upload_idle_s: expected > 0, got {self.upload_idle_s}")
        for name in ("session_idle_s", "session_max_s", "login_window_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")
        for name in ("login_failures_per_user", "login_failures_per_address"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.job_executor not in ("process", "thread"):
            raise ValueError(f"job_executor: expected 'process' or 'thread', got {self.job_executor!r}")
