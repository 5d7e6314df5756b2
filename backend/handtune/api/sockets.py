"""The shape every WebSocket route shares: send while the client stays, stop when it leaves."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable

from fastapi import WebSocket


async def until_disconnect(websocket: WebSocket) -> None:
    """Return when the client closes (messages it sends are read and dropped)."""
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return


async def run_until_first_done(*jobs: Awaitable[None]) -> None:
    """Run the jobs together until one ends (or fails); then cancel and await the others."""
    tasks = [asyncio.ensure_future(job) for job in jobs]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
