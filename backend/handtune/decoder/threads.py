"""One BLAS thread for the decoder's and the optimiser's small problems (docs/design.md).

Their matrix products are small (48 channels, 6 DOFs, a few thousand samples): a BLAS thread
pool gains nothing on them, and when other processes keep the cores busy its threads spin and
wait for each other (measured on 2 cores with both busy: Kalman fit + decode of the standard
session 80 ms -> 700 ms). Only a product over a large (T, C) block (the selection's Gram
matrix of many samples by many channels) is worth more threads, and only on idle cores.

:func:`blas_threads` (a context manager) and :func:`one_blas_thread` (a decorator) wrap the
entry points: ``Decoder.fit`` and ``decode``, the optimiser, the frontier, the protocols,
never a live tick or one objective evaluation. The limit is process-wide (BLAS has one pool)
and counted: nested and concurrent entries share it, the last one out restores the thread
counts found by the first one in. Entering costs ~20 us (the BLAS libraries are looked up
once, again only after new modules were imported), a nested entry less than 1 us.
"""

from __future__ import annotations

import contextlib
import functools
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import threadpoolctl
from threadpoolctl import ThreadpoolController

LARGE_PROBLEM = 2**24  # elements of a (T, C) block from which BLAS keeps all its threads

F = TypeVar("F", bound=Callable[..., Any])

_lock = threading.Lock()
_depth = 0
_limiter: Any = None  # threadpoolctl's limiter of the outermost entry; restores on exit
_controller: ThreadpoolController | None = None
_modules_seen = -1  # len(sys.modules) when _controller looked the libraries up


def _blas() -> ThreadpoolController:
    """The BLAS libraries loaded (looked up again when modules were imported since)."""
    global _controller, _modules_seen
    if _controller is None or len(sys.modules) != _modules_seen:
        _modules_seen = len(sys.modules)
        _controller = ThreadpoolController().select(user_api="blas")
    return _controller


def _release_control() -> None:
    """Let this thread set OpenBLAS's thread count: threadpoolctl (3.8 on) lets only one
    Python thread, the first to set it, change that process-wide count, and ignores the others
    silently; here the outermost entry and the last exit, in whichever threads they run, do
    (under the lock, so they never fight each other)."""
    clear = getattr(getattr(threadpoolctl, "OpenBLASController", None),
                    "clear_controlling_thread", None)
    if clear is not None:
        clear(force=True)


@contextlib.contextmanager
def blas_threads(size: int = 0) -> Iterator[None]:
    """One BLAS thread inside the block, unless ``size`` (elements of the largest matrix the
    block multiplies) is at least :data:`LARGE_PROBLEM`: then the block changes nothing
    (inside an enclosing limit it stays at one thread)."""
    if size >= LARGE_PROBLEM:
        yield
        return
    global _depth, _limiter
    with _lock:
        if _depth == 0:
            _release_control()
            _limiter = _blas().limit(limits=1)
            _release_control()
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                limiter, _limiter = _limiter, None
                _release_control()
                limiter.restore_original_limits()
                _release_control()


def one_blas_thread(func: F) -> F:
    """Run ``func`` inside :func:`blas_threads` (an entry point whose problems are small)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with blas_threads():
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
