-- Access control (bearer tokens with roles) and acceptance limits per device model.

-- API tokens: only the SHA-256 of the token is stored. A revoked token keeps its row.
CREATE TABLE api_tokens (
    id             INTEGER PRIMARY KEY AUTOINCREMENT,
    name           TEXT NOT NULL UNIQUE,
    role           TEXT NOT NULL CHECK (role IN ('station', 'device', 'qa', 'admin')),
    serial_prefix  TEXT,
    token_sha256   TEXT NOT NULL UNIQUE,
    created_at     TEXT NOT NULL,
    revoked_at     TEXT
);

-- The token that uploaded a session (NULL for sessions from before access control).
ALTER TABLE sessions ADD COLUMN uploaded_by INTEGER REFERENCES api_tokens (id);

-- Acceptance limits per device model, as JSON (see calib::acceptance::Limits).
CREATE TABLE model_limits (
    model        TEXT PRIMARY KEY NOT NULL,
    limits_json  TEXT NOT NULL,
    updated_at   TEXT NOT NULL,
    updated_by   TEXT NOT NULL
);

-- A version outside its model's limits is stored as rejected, with the reasons (JSON array of
-- strings); NULL = accepted.
ALTER TABLE coefficient_sets ADD COLUMN rejected_reasons TEXT;

-- A rejected version can never be the active one, whatever the code above does.
CREATE TRIGGER active_versions_not_rejected_insert BEFORE INSERT ON active_versions
WHEN (SELECT rejected_reasons FROM coefficient_sets
      WHERE serial = NEW.serial AND version = NEW.version) IS NOT NULL
BEGIN
    SELECT RAISE(ABORT, 'a rejected version cannot be activated');
END;

CREATE TRIGGER active_versions_not_rejected_update BEFORE UPDATE ON active_versions
WHEN (SELECT rejected_reasons FROM coefficient_sets
      WHERE serial = NEW.serial AND version = NEW.version) IS NOT NULL
BEGIN
    SELECT RAISE(ABORT, 'a rejected version cannot be activated');
END;
