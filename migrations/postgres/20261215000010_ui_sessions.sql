-- The PostgreSQL schema of migrations/sqlite/20261215000010_ui_sessions.sql: dashboard sign-in
-- sessions shared by every replica, the cookie's id kept only as its SHA-256.
CREATE TABLE ui_sessions (
    id_sha256     TEXT COLLATE "C" PRIMARY KEY,
    token_sha256  TEXT NOT NULL REFERENCES api_tokens (token_sha256),
    csrf          TEXT NOT NULL,
    created_at    TEXT COLLATE "C" NOT NULL,
    expires_at    TEXT COLLATE "C" NOT NULL
);
CREATE INDEX ui_sessions_by_expiry ON ui_sessions (expires_at);
