"""The SQLite schema of the store (version 1)."""

SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS sessions (
    id          TEXT PRIMARY KEY,
    created     TEXT NOT NULL,
    file        TEXT NOT NULL,          -- stored name inside session_files/
    participant TEXT,
    date        TEXT,
    info        TEXT NOT NULL           -- JSON summary (channels by kind, trials, duration, ...)
);
CREATE TABLE IF NOT EXISTS decoders (
    id         TEXT PRIMARY KEY,
    session_id TEXT REFERENCES sessions(id) ON DELETE CASCADE,
    created    TEXT NOT NULL,
    file       TEXT NOT NULL,           -- stored name inside decoder_files/
    info       TEXT NOT NULL            -- JSON: lag, selected channels, split, timings, protocol
);
CREATE INDEX IF NOT EXISTS decoders_session ON decoders(session_id);
CREATE TABLE IF NOT EXISTS param_versions (
    decoder_id TEXT NOT NULL REFERENCES decoders(id) ON DELETE CASCADE,
    version    INTEGER NOT NULL,
    created    TEXT NOT NULL,
    actor      TEXT NOT NULL,
    source     TEXT NOT NULL,
    reason     TEXT,
    dofs       TEXT NOT NULL,           -- JSON array of per-DOF objects
    PRIMARY KEY (decoder_id, version)
);
CREATE TABLE IF NOT EXISTS jobs (
    id       TEXT PRIMARY KEY,
    kind     TEXT NOT NULL,
    state    TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed')),
    progress REAL NOT NULL DEFAULT 0,
    message  TEXT NOT NULL DEFAULT '',
    result   TEXT,                      -- JSON
    subject  TEXT,                      -- the session or decoder the job works on
    request  TEXT NOT NULL DEFAULT '{}',-- JSON of the request
    owner    TEXT NOT NULL,             -- "pid:instance" of the server that runs it
    created  TEXT NOT NULL,
    updated  TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS jobs_subject ON jobs(subject);
CREATE TABLE IF NOT EXISTS audit (
    id        INTEGER PRIMARY KEY,
    time      TEXT NOT NULL,
    actor     TEXT NOT NULL,
    source    TEXT NOT NULL,
    decoder   TEXT NOT NULL,
    version   INTEGER,
    path      TEXT NOT NULL,
    old       TEXT,                     -- JSON
    new       TEXT,                     -- JSON
    reason    TEXT,
    prev_hash TEXT NOT NULL,
    hash      TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS audit_decoder ON audit(decoder, id);
CREATE TRIGGER IF NOT EXISTS audit_append_only_update BEFORE UPDATE ON audit
BEGIN SELECT RAISE(ABORT, 'audit is append-only'); END;
CREATE TRIGGER IF NOT EXISTS audit_append_only_delete BEFORE DELETE ON audit
BEGIN SELECT RAISE(ABORT, 'audit is append-only'); END;
"""
