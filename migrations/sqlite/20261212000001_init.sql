-- Devices, the sessions uploaded for them, the coefficient-set versions fitted from those
-- sessions, which version each device gets, and an audit trail.

CREATE TABLE devices (
    serial      TEXT PRIMARY KEY NOT NULL,
    model       TEXT,
    revision    TEXT,
    first_seen  TEXT NOT NULL
);

CREATE TABLE sessions (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    serial           TEXT NOT NULL REFERENCES devices (serial),
    station          TEXT,
    operator         TEXT,
    uploaded_at      TEXT NOT NULL,
    content_type     TEXT NOT NULL,
    -- The upload exactly as received, gzip-compressed by the server unless the client sent gzip
    -- (then `client_gzip` = 1 and `raw` is the client's bytes untouched).
    raw              BLOB NOT NULL,
    client_gzip      INTEGER NOT NULL,
    sha256           TEXT NOT NULL,
    size_bytes       INTEGER NOT NULL,
    row_count        INTEGER NOT NULL,
    steps_json       TEXT NOT NULL,
    settings_json    TEXT NOT NULL,
    idempotency_key  TEXT,
    UNIQUE (serial, sha256),
    UNIQUE (serial, idempotency_key)
);

CREATE TABLE coefficient_sets (
    serial             TEXT NOT NULL REFERENCES devices (serial),
    version            INTEGER NOT NULL CHECK (version >= 1),
    session_id         INTEGER NOT NULL REFERENCES sessions (id),
    created_at         TEXT NOT NULL,
    created_by         TEXT NOT NULL,
    coefficients_json  TEXT NOT NULL,
    algorithm_version  TEXT NOT NULL,
    rms_raw_x REAL NOT NULL, rms_raw_y REAL NOT NULL, rms_raw_z REAL NOT NULL,
    rms_stage1_x REAL NOT NULL, rms_stage1_y REAL NOT NULL, rms_stage1_z REAL NOT NULL,
    rms_stage2_x REAL NOT NULL, rms_stage2_y REAL NOT NULL, rms_stage2_z REAL NOT NULL,
    reduction_x REAL NOT NULL, reduction_y REAL NOT NULL, reduction_z REAL NOT NULL,
    PRIMARY KEY (serial, version)
);

-- Versions are immutable once written.
CREATE TRIGGER coefficient_sets_immutable BEFORE UPDATE ON coefficient_sets
BEGIN
    SELECT RAISE(ABORT, 'coefficient sets are immutable');
END;

-- Which version a device gets: a separate, audited choice.
CREATE TABLE active_versions (
    serial        TEXT PRIMARY KEY NOT NULL REFERENCES devices (serial),
    version       INTEGER NOT NULL,
    activated_at  TEXT NOT NULL,
    activated_by  TEXT NOT NULL,
    -- Increases with every change of any device's active version; orders cache updates.
    generation    INTEGER NOT NULL,
    FOREIGN KEY (serial, version) REFERENCES coefficient_sets (serial, version)
);

CREATE TABLE audit_events (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    at          TEXT NOT NULL,
    actor       TEXT NOT NULL,
    action      TEXT NOT NULL CHECK (action IN ('upload', 'fit', 'activate')),
    serial      TEXT NOT NULL,
    session_id  INTEGER,
    version     INTEGER
);

CREATE INDEX sessions_by_serial ON sessions (serial, id);
CREATE INDEX coefficient_sets_by_created ON coefficient_sets (created_at);
CREATE INDEX audit_by_serial ON audit_events (serial, id);
