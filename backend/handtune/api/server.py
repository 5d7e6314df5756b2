"""Running the app with uvicorn: in the foreground (``handtune serve``) or in a background
thread on a free port (tests, benchmarks)."""

from __future__ import annotations

import contextlib
import errno
import logging
import re
import socket
import threading
import time
import urllib.parse
from collections.abc import Iterator
from dataclasses import dataclass

import uvicorn
from fastapi import FastAPI

from .app import create_app
from .settings import Settings


class RedactTokens(logging.Filter):
    """Keeps ``?token=...`` out of uvicorn's logs: the access log (``uvicorn.access``) and
    ``uvicorn.error``, which logs every WebSocket handshake with its path at info. A query key
    is compared once percent-decoded (``?%74oken=`` is ``?token=`` to the server, so it is
    redacted too), case-insensitively."""

    _pattern = re.compile(r"(?:^|(?<=[?&;\s]))([^=&;\s\"'?]+)=([^&;\s\"']*)")

    @staticmethod
    def _sensitive(key: str) -> bool:
        for _ in range(3):  # %2574oken -> %74oken -> token
            decoded = urllib.parse.unquote_plus(key)
            if decoded == key:
                break
            key = decoded
        return key.strip().lower() == "token"

    def _sub(self, match: re.Match[str]) -> str:
        key = match.group(1)
        return f"{key}=<redacted>" if self._sensitive(key) else match.group(0)

    def _redact(self, value: object) -> object:
        if not isinstance(value, str) or "=" not in value:
            return value
        return self._pattern.sub(self._sub, value)

    def filter(self, record: logging.LogRecord) -> bool:
        record.msg = self._redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(self._redact(a) for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: self._redact(v) for k, v in record.args.items()}
        return True


REDACTED_LOGGERS = ("uvicorn.access", "uvicorn.error")


def redact_access_log() -> None:
    """Attach :class:`RedactTokens` to uvicorn's loggers (once each)."""
    for name in REDACTED_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def port_problem(host: str, port: int, option: str = "--port") -> str | None:
    """None when ``host:port`` can be bound (as uvicorn binds it, with SO_REUSEADDR), else
    one sentence naming the port and the ``option`` that changes it."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                why = ("is already in use (another handtune serve, or another program)"
                       if exc.errno == errno.EADDRINUSE else "needs privileges to bind")
                return (f"port {port} on {host} {why}; start with another one, e.g. "
                        f"{option} {port + 1 if port < 65535 else 8000}")
            return f"cannot listen on {host}:{port} ({exc.strerror}); choose another {option}"
    return None


def page_url(settings: Settings) -> str:
    """The dashboard address with the token, Jupyter style."""
    host = "127.0.0.1" if settings.host in ("0.0.0.0", "::", "") else settings.host
    return f"http://{host}:{settings.port}/?token={settings.token}"


@dataclass(frozen=True)
class Running:
    url: str  # http://127.0.0.1:<port>, no trailing slash
    token: str
    app: FastAPI
    server: uvicorn.Server

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}


@contextlib.contextmanager
def serve_in_thread(settings: Settings, *, startup_timeout_s: float = 30.0,
                    log_level: str = "warning") -> Iterator[Running]:
    """Start the app (lifespan included) in a thread on ``settings.host:settings.port`` (port 0:
    a free one) and stop it on exit."""
    port = settings.port or free_port(settings.host)
    settings = Settings(**{**settings.__dict__, "port": port})
    app = create_app(settings)
    config = uvicorn.Config(app, host=settings.host, port=port, log_level=log_level,
                            lifespan="on", access_log=False)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + startup_timeout_s
    while not server.started:
        if not thread.is_alive():
            raise RuntimeError("the server did not start (see its log)")
        if time.monotonic() > deadline:
            server.should_exit = True
            raise RuntimeError(f"the server did not start within {startup_timeout_s} s")
        time.sleep(0.01)
    try:
        yield Running(f"http://{settings.host}:{port}", app.state.settings.token, app, server)
    finally:
        server.should_exit = True
        thread.join(30)
