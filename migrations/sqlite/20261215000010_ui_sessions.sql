-- Dashboard sign-in sessions (src/ui/session.rs), in the database so that every server on it
-- knows them: a browser signed in through one replica is signed in on all.
-- The cookie's id is kept only as its SHA-256, so reading this table gives no usable cookie;
-- the token is named by its SHA-256 too, as api_tokens keeps it, and is looked up (revoked or
-- not) on every page. Times are RFC 3339 UTC text, compared bytewise.
CREATE TABLE ui_sessions (
    id_sha256     TEXT PRIMARY KEY NOT NULL,
    token_sha256  TEXT NOT NULL REFERENCES api_tokens (token_sha256),
    csrf          TEXT NOT NULL,
    created_at    TEXT NOT NULL,
    expires_at    TEXT NOT NULL
);
CREATE INDEX ui_sessions_by_expiry ON ui_sessions (expires_at);
