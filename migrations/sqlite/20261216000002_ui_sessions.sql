-- Dashboard sign-in sessions in the database (src/ui/session.rs), so that every replica of a
-- server knows every signed-in browser. The browser's cookie holds a random id; only its
-- SHA-256 is stored, with the token that signed in (by id: never the token), the session's
-- CSRF token and its expiry (RFC 3339 UTC, compared as text). The store keeps at most a bounded
-- number, dropping the expired ones and then those closest to expiry at each sign-in.
CREATE TABLE ui_sessions (
    id_sha256   TEXT PRIMARY KEY NOT NULL,
    token_id    INTEGER NOT NULL REFERENCES api_tokens (id),
    csrf        TEXT NOT NULL,
    expires_at  TEXT NOT NULL
);
CREATE INDEX ui_sessions_by_expiry ON ui_sessions (expires_at);
