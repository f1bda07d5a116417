-- The PostgreSQL schema of migrations/sqlite/20261216000002_ui_sessions.sql: dashboard sign-in
-- sessions shared by every replica (only the SHA-256 of the cookie's id is stored, the token by
-- its id, never the token itself).
CREATE TABLE ui_sessions (
    id_sha256   TEXT COLLATE "C" PRIMARY KEY,
    token_id    BIGINT NOT NULL REFERENCES api_tokens (id),
    csrf        TEXT NOT NULL,
    expires_at  TEXT COLLATE "C" NOT NULL
);
CREATE INDEX ui_sessions_by_expiry ON ui_sessions (expires_at);
