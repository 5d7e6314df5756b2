"""handtune.store.jobs: job rows, their states and recovery after a crash or a shutdown."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from handtune.store import JobRepository, NotFound, Store


def test_job_lifecycle_and_listing(tmp_path):
    store = Store(tmp_path / "data")
    job = store.create_job("train", "ses-1", {"channels": 8})
    assert (job["state"], job["progress"], job["request"], job["result"]) == (
        "queued", 0, {"channels": 8}, None)
    store.update_job(job["id"], state="running", progress=1.7, message="fitting")
    row = store.get_job(job["id"])
    assert (row["state"], row["progress"], row["message"]) == ("running", 1.0, "fitting")
    with pytest.raises(ValueError, match="state"):
        store.update_job(job["id"], state="sleeping")
    store.finish_job(job["id"], {"decoder": "dec-1"})
    store.update_job(job["id"], state="failed", message="late")  # a finished job stays
    row = store.get_job(job["id"])
    assert (row["state"], row["progress"], row["result"]) == ("done", 1, {"decoder": "dec-1"})
    other = store.create_job("optimize", "dec-1")
    store.fail_job(other["id"], "no luck")
    assert store.get_job(other["id"])["message"] == "no luck"
    assert [j["id"] for j in store.list_jobs()] == [other["id"], job["id"]]  # newest first
    assert [j["id"] for j in store.list_jobs(subject="ses-1")] == [job["id"]]
    assert [j["id"] for j in store.list_jobs(kind="optimize", state="failed")] == [other["id"]]
    assert len(store.list_jobs(limit=1)) == 1
    with pytest.raises(NotFound):
        store.get_job("job-nope")
    store.close()


def test_only_jobs_of_servers_that_are_gone_count_as_interrupted(tmp_path):
    # Store(data_dir) calls this on open (tests/test_store.py has the whole restart).
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    store = Store(tmp_path / "data")
    owners = {"live": f"{os.getppid()}:other", "gone": f"{gone.stdout.strip()}:other",
              "malformed": "nobody", "this process": store.owner}
    jobs = {name: JobRepository(store.db, owner).create("train", None)
            for name, owner in owners.items()}
    finished = JobRepository(store.db, owners["gone"]).create("train", None)
    store.finish_job(finished["id"], None)
    assert store.jobs.fail_interrupted() == 3
    states = {name: store.get_job(job["id"])["state"] for name, job in jobs.items()}
    assert states == {"live": "queued", "gone": "failed", "malformed": "failed",
                      "this process": "failed"}
    assert store.get_job(jobs["gone"]["id"])["message"] == "interrupted by a restart"
    assert store.get_job(finished["id"])["state"] == "done"
    store.close()


def test_close_fails_own_unfinished_jobs_only(tmp_path):
    data = tmp_path / "data"
    first, second = Store(data), Store(data)
    mine = first.create_job("train", None)
    theirs = second.create_job("train", None)
    finished = first.create_job("train", None)
    first.finish_job(finished["id"], None)
    assert first.jobs.count_unfinished() == 2
    first.close()
    row = second.get_job(mine["id"])
    assert row["state"] == "failed" and row["message"] == "interrupted by a shutdown"
    assert second.get_job(theirs["id"])["state"] == "queued"
    assert second.get_job(finished["id"])["state"] == "done"
    second.close()
