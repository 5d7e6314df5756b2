"""The store: one :class:`~.db.Database` (the data directory and its SQLite connection) shared
by six repositories (docs/design.md, "Store").

- ``sessions`` (:class:`SessionRepository`): session files and their summaries;
- ``decoders`` (:class:`DecoderRepository`): fitted decoder files and their rows;
- ``parameters`` (:class:`ParameterRepository`): parameter versions and change listeners;
- ``audit_log`` (:class:`AuditLog`): the hash-chained log of parameter changes;
- ``jobs`` (:class:`JobRepository`): background jobs and their results;
- ``users`` (:class:`UserRepository`): accounts, API tokens, browser sessions
  (docs/security.md).

An operation that spans repositories is one transaction: the repository that owns it opens
it and passes its connection to the others' ``c``-taking methods (adding a decoder inserts
its parameter version 1 and finishes its training job; deleting a session checks for busy
jobs, then deletes it and its decoders).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from typing import Any

from ..decoder.step import provided_inputs
from ..params import ParamSet
from .audit import AuditLog
from .datadir import open_database
from .decoders import DecoderRepository
from .jobs import JobRepository
from .parameters import ParameterRepository
from .seals import Seals
from .sessions import SessionRepository
from .users import UserRepository

log = logging.getLogger(__name__)


class Store:
    """Everything the server keeps, in ``data_dir``; the one object the app and the CLI make.

    Thread-safe: one connection behind a lock; every write is one immediate transaction.
    Refused before anything is made (:mod:`.datadir`): an audit key without its database
    (:class:`~.datadir.StoreLost`), a sealed database without its key
    (:class:`~.datadir.KeyLost`) and, with ``create=False``, a directory without a store
    (:class:`~.datadir.NoStore`).
    Opening recovers from a crash: jobs of servers that are gone are marked failed (their
    number is ``interrupted``) and files without a row are removed.

    The flat methods (``add_session``, ``params``, ``create_job``, ...) are the repositories'
    own bound methods under the names callers have always used.
    """

    def __init__(self, data_dir: str | os.PathLike[str], *, session_cache: int = 2,
                 audit_key_file: str | os.PathLike[str] | None = None, create: bool = True):
        # A key without its database, or a sealed database without its key, refuses
        # (.datadir); without ``create`` so does a directory that holds no store.
        self.db = db = open_database(data_dir, audit_key_file, create=create)
        self.data_dir, self.tmp_dir = db.data_dir, db.tmp_dir
        self.session_dir, self.decoder_dir = db.session_dir, db.decoder_dir
        self.owner = f"{os.getpid()}:{db.instance}"
        # Keyed seals over the audit trail; the key file lives outside the database
        # (docs/design.md, "Audit trail").
        self.seals = Seals(db, audit_key_file)
        self.audit_log = AuditLog(db, self.seals)
        self.jobs = JobRepository(db, self.owner)
        self.parameters = ParameterRepository(db, self.audit_log)
        self.decoders = DecoderRepository(db, self.parameters, self.jobs)
        self.sessions = SessionRepository(db, self.decoders, self.jobs, cache=session_cache,
                                          audit=self.audit_log)
        self.users = UserRepository(db, self.audit_log)

        # Called as listener(decoder_id, params) after every committed parameter change.
        self.param_listeners = self.parameters.listeners
        self.busy_checks = self.jobs.busy_checks
        self.tmp_path = db.tmp_path

        self.add_session = self.sessions.add
        self.list_sessions = self.sessions.all
        self.get_session = self.sessions.get
        self.session_path = self.sessions.path
        self.load_session = self.sessions.load
        self.session_arrays = self.sessions.arrays
        self.delete_session = self.sessions.delete
        self.update_session = self.sessions.update

        self.add_decoder = self.decoders.add
        self.list_decoders = self.decoders.all
        self.get_decoder = self.decoders.get
        self.decoder_path = self.decoders.path
        self.decoder_model = self.decoders.model
        self.delete_decoder = self.decoders.delete

        self.params = self.parameters.get
        self.history = self.parameters.history

        self.audit = self.audit_log.rows
        self.verify_audit = self.audit_log.verify

        self.create_job = self.jobs.create
        self.update_job = self.jobs.update
        self.finish_job = self.jobs.finish
        self.fail_job = self.jobs.fail
        self.get_job = self.jobs.get
        self.list_jobs = self.jobs.all

        self.audit_status = self.seals.check  # the full report (GET /api/audit/status)
        self.acknowledge_audit = self.seals.acknowledge
        self.audit_head = self.seals.head

        self.interrupted = self.jobs.fail_interrupted()
        db.sweep_orphans(
            {self.session_dir: self.sessions.files(), self.decoder_dir: self.decoders.files()}
        )
        # Verified at every start: a broken trail is logged and locks parameter changes.
        state = self.seals.verify()
        if state["ok"]:
            log.info("audit trail verified: %d seals, %d audit rows, %d parameter versions, "
                     "%d decoders (%d problem(s) acknowledged)", state["seals"],
                     state["audit_rows"], state["versions"], state["decoders"],
                     state["acknowledged"])
        else:
            log.error("audit trail FAILED verification, parameter changes are locked until an "
                      "admin acknowledges (POST /api/audit/acknowledge): %s",
                      "; ".join(p["what"] for p in state["problems"][:10]))

    def update_params(self, decoder_id: str, change: Callable[[ParamSet], ParamSet],
                      **kw: Any) -> tuple[ParamSet, list[tuple[str, Any, Any]]]:
        """:meth:`ParameterRepository.update`, refusing a set that switches on a stage the
        decoder cannot run (the movement gate of a decoder file older than it): what the
        decoder provides is read before the write transaction (its model is cached)."""
        provided = provided_inputs(self.decoder_model(decoder_id))
        return self.parameters.update(decoder_id, change, provided=provided, **kw)

    def counts(self) -> dict[str, int]:
        """Numbers of sessions, decoders and unfinished jobs."""
        return {
            "sessions": self.sessions.count(),
            "decoders": self.decoders.count(),
            "jobs_running": self.jobs.count_unfinished(),
        }

    def close(self) -> None:
        """Mark this server's unfinished jobs failed and close the database."""
        self.jobs.fail_own()
        self.db.close()
