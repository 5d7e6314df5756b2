"""One BLAS thread for the decoder's and the optimiser's small problems (docs/design.md,
"Algorithms" and "Optimisation").

Their matrix products are small (48 channels, 6 DOFs, gain steps of 6 x 48): a BLAS thread
pool gains nothing on them, and when other processes keep the cores busy its threads spin
and wait for each other (measured on 2 cores, both kept busy: the Kalman fit + decode of the
standard session took 170-700 ms with BLAS's 2 threads, 80-125 ms with one). Only a product
over a large (T, C) block, the selection's Gram matrix, gains from more threads, and only on
idle cores (720 channels x 6582 samples: 84 ms on one thread, 53 ms on two; with both
cores busy 147 and 157 ms), so :data:`LARGE_PROBLEM` leaves BLAS alone above a size.

:func:`blas_threads` (a context manager) and :func:`one_blas_thread` (a decorator) wrap the
entry points, ``Decoder.fit`` and ``decode``, the optimiser, the frontier and the protocols;
never a live tick or one objective evaluation. BLAS has one thread pool per process, so the
limit is process-wide and counted: nested and concurrent entries share it, the first one in
sets it, the last one out restores the thread counts the first found. Entering costs
~30 us (the BLAS libraries are looked up once, and again only after modules were imported),
a nested entry ~3 us.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import threadpoolctl
from threadpoolctl import ThreadpoolController

LARGE_PROBLEM = 2**24  # elements of a (T, C) block from which BLAS keeps all its threads

F = TypeVar("F", bound=Callable[..., Any])

_lock = threading.Lock()
_depth = 0  # entries inside the limit, all threads together
_limiter: Any = None  # threadpoolctl's limiter of the first entry; restores on the last exit
_controller: ThreadpoolController | None = None
_modules_seen = -1  # len(sys.modules) when _controller looked the libraries up


def _after_fork() -> None:
    """A forked child starts outside any limit (its parent's threads are not in it)."""
    global _lock, _depth, _limiter
    _lock, _depth, _limiter = threading.Lock(), 0, None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)


def _blas() -> ThreadpoolController:
    """The BLAS libraries loaded (looked up again when modules were imported since)."""
    global _controller, _modules_seen
    if _controller is None or len(sys.modules) != _modules_seen:
        _modules_seen = len(sys.modules)
        _controller = ThreadpoolController().select(user_api="blas")
    return _controller


def _release_control() -> None:
    """Let this thread set OpenBLAS's thread count: threadpoolctl (3.8 on) lets only one
    Python thread, the first to set it, change that process-wide count and silently ignores
    the others; here the first entry and the last exit set it, in whichever threads they run
    (under the lock, so never at once)."""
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
            _depth = max(_depth - 1, 0)  # (a block entered before a fork ends at 0)
            if _depth == 0 and _limiter is not None:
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
