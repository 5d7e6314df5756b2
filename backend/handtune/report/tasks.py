"""Finished hand-matching tasks kept for the record: a task lives in the live service's memory
while it runs; once it is done its answer gains the paper's statistics
(:func:`handtune.evaluate.taskstats.task_statistics`) and is stored as a finished job of kind
``task`` (subject: the decoder), so the fitting report and the CSV export still find it after
a restart."""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

from ..evaluate.taskstats import task_statistics

KIND = "task"
_lock = threading.Lock()


def with_statistics(task: Mapping[str, Any]) -> dict[str, Any]:
    """The task's answer with ``result["statistics"]`` when it is done (computed once)."""
    out = dict(task)
    result = out.get("result")
    if out.get("state") == "done" and isinstance(result, Mapping) and "statistics" not in result:
        out["result"] = {**result, "statistics": task_statistics(result)}
    return out


def stored_task(store: Any, task_id: str) -> dict[str, Any] | None:
    """The stored copy of a finished task (its answer, as :func:`record_task` kept it)."""
    for job in store.list_jobs(kind=KIND, state="done", limit=1000):
        if (job.get("request") or {}).get("task") == task_id:
            return job["result"]
    return None


def record_task(store: Any, task: Mapping[str, Any]) -> dict[str, Any]:
    """Keep a finished task (once) and return its answer with statistics. Tasks not done are
    returned as they are."""
    task = with_statistics(task)
    if task.get("state") != "done" or not isinstance(task.get("decoder"), str):
        return task
    with _lock:
        if stored_task(store, str(task["id"])) is None:
            job = store.create_job(KIND, task["decoder"], {"task": task["id"],
                                                             "clock": task.get("clock")})
            store.finish_job(job["id"], task)
    return task


def tasks_of(store: Any, decoder_id: str, limit: int = 50) -> list[dict[str, Any]]:
    """The decoder's finished tasks, oldest first."""
    jobs = store.list_jobs(subject=decoder_id, kind=KIND, state="done", limit=limit)
    return [job["result"] for job in reversed(jobs) if isinstance(job.get("result"), dict)]
