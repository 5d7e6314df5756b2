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
-- Accounts (docs/security.md): who may sign in, with which role; API tokens and browser
-- sessions are kept as sha256 hashes only (the token or cookie itself is never stored).
CREATE TABLE IF NOT EXISTS users (
    username  TEXT PRIMARY KEY,
    role      TEXT NOT NULL CHECK (role IN ('admin', 'clinician', 'viewer')),
    password  TEXT,                     -- Argon2id PHC string; NULL: no password set yet
    disabled  INTEGER NOT NULL DEFAULT 0,
    created   TEXT NOT NULL,
    updated   TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS api_tokens (
    id        TEXT PRIMARY KEY,
    username  TEXT NOT NULL REFERENCES users(username),
    name      TEXT NOT NULL,
    hash      TEXT NOT NULL UNIQUE,     -- sha256 (hex) of the token
    created   TEXT NOT NULL,
    last_used TEXT,
    revoked   TEXT
);
CREATE INDEX IF NOT EXISTS api_tokens_user ON api_tokens(username);
CREATE TABLE IF NOT EXISTS auth_sessions (
    id         TEXT PRIMARY KEY,
    hash       TEXT NOT NULL UNIQUE,    -- sha256 (hex) of the session cookie
    username   TEXT NOT NULL REFERENCES users(username),
    token_id   TEXT,                    -- the API token a ?token= sign-in used
    address    TEXT,
    created    TEXT NOT NULL,
    last_seen  TEXT NOT NULL,
    ended      TEXT,
    end_reason TEXT
);
"""

# Columns added after version 1 shipped: (table, column, declaration). A store opened by this
# handtune gains the missing ones (``ALTER TABLE ... ADD COLUMN``; old rows keep NULL or the
# default, and the audit hash of an old row is computed exactly as before).
ADDED_COLUMNS = (
    ("audit", "user", "TEXT"),                          # the signed-in account
    ("audit", "note", "TEXT"),                          # X-Handtune-Actor, a client's note
    ("audit", "kind", "TEXT NOT NULL DEFAULT 'param'"),  # 'param' (a leaf) or 'event'
)
