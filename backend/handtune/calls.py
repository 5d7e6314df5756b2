"""Calls between processes that never queue behind one another.

The server calls the live process, and the live process the acquisition process, over one
connection each. Answered one at a time, a call that waits for something outside (an LSL
stream lookup of up to 30 s, a recording's save) held up every call after it — the hand's stop
among them (issue 30: the stop answered after 29 s while the hand kept moving). Here each call
carries an id, the serving side answers each in a thread of its own, and the calling side
matches answers to callers by id, so a stop or a status call is answered in milliseconds
whatever else is in flight.

Messages: a call is ``(id, name, args, kwargs)``; an answer ``(id, "ok", value)``,
``(id, "refused", status, message)`` (a :class:`~handtune.errors.Refused`) or
``(id, "error", text)``. ``None`` ends the serving side.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable
from typing import Any

from .errors import Refused

log = logging.getLogger(__name__)


class _Pending:
    __slots__ = ("answer", "done")

    def __init__(self) -> None:
        self.done = threading.Event()
        self.answer: tuple[Any, ...] | None = None


class CallClient:
    """The calling side of a connection: :meth:`call` from any number of threads at once.

    Args:
        conn: a :mod:`multiprocessing` connection to a :func:`serve` loop.
        name: how errors name the other side (``"live process"``).
        refusal: builds the exception a ``refused`` answer raises (status, message).
        gone: the message of the exception a closed connection raises (status 503).
    """

    def __init__(self, conn: Any, *, name: str,
                 refusal: Callable[[int, str], Exception] = Refused,
                 gone: str = "it ended unexpectedly"):
        self.conn = conn
        self.name = name
        self._refusal = refusal
        self._gone = gone
        self._send_lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}
        self._pending_lock = threading.Lock()
        self._ids = itertools.count()
        self._closed = False
        self._reader = threading.Thread(target=self._read, daemon=True,
                                        name=f"handtune-calls-{name.replace(' ', '-')}")
        self._reader.start()

    @property
    def closed(self) -> bool:
        return self._closed

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """Send a call and wait for its own answer (other calls proceed meanwhile)."""
        pending = _Pending()
        ident = next(self._ids)
        with self._pending_lock:
            if self._closed:
                raise self._refusal(503, f"{self.name}: {self._gone}")
            self._pending[ident] = pending
        try:
            with self._send_lock:
                self.conn.send((ident, name, args, kwargs))
        except (EOFError, OSError, BrokenPipeError):
            self._close_all()
        pending.done.wait()
        answer = pending.answer
        if answer is None:
            raise self._refusal(503, f"{self.name}: {self._gone}")
        if answer[0] == "ok":
            return answer[1]
        if answer[0] == "refused":
            raise self._refusal(answer[1], answer[2])
        raise RuntimeError(f"{self.name}: {name}: {answer[1]}")

    def end(self) -> None:
        """Tell the serving side to end (after what it is answering), and stop reading."""
        try:
            with self._send_lock:
                self.conn.send(None)
        except (EOFError, OSError, BrokenPipeError):
            pass
        self._close_all()
        try:
            self.conn.close()
        except OSError:
            pass

    def _read(self) -> None:
        while True:
            try:
                message = self.conn.recv()
            except (EOFError, OSError, TypeError):  # TypeError: the connection was closed here
                break
            except Exception:  # an answer that cannot be unpickled: never leave callers waiting
                log.exception("%s: an unreadable answer; the connection is given up", self.name)
                break
            ident, *answer = message
            with self._pending_lock:
                pending = self._pending.pop(ident, None)
            if pending is not None:
                pending.answer = tuple(answer)
                pending.done.set()
        self._close_all()

    def _close_all(self) -> None:
        """The other side is gone: every waiting caller gets the ``gone`` refusal."""
        with self._pending_lock:
            self._closed = True
            pending, self._pending = list(self._pending.values()), {}
        for p in pending:
            p.done.set()


def serve(conn: Any, handler: Callable[..., Any], *, name: str) -> None:
    """Answer the calls arriving on ``conn`` until it closes or sends ``None``: each call
    ``handler(name, *args, **kwargs)`` in a thread of its own. Returns when the connection
    ends; calls still running then answer into a closed connection (ignored)."""
    send_lock = threading.Lock()

    def send(message: tuple[Any, ...]) -> None:
        with send_lock:
            try:
                conn.send(message)
            except (EOFError, OSError, BrokenPipeError):
                pass  # the caller is gone; it sees the closed connection itself

    def answer(ident: int, call: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
        try:
            send((ident, "ok", handler(call, *args, **kwargs)))
        except Refused as exc:
            send((ident, "refused", exc.status, str(exc)))
        except Exception as exc:  # the server answers 500 with it
            log.exception("%s: call %s failed", name, call)
            send((ident, "error", f"{type(exc).__name__}: {exc}"))

    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        threading.Thread(target=answer, args=message, daemon=True,
                         name=f"handtune-call-{message[1]}").start()
