-- Dashboard sessions are capped per token (src/service/signin.rs): a sign-in evicts only its own
-- token's sessions closest to expiry, found by this index.
CREATE INDEX ui_sessions_by_token ON ui_sessions (token_id, expires_at);
