-- Acceptance limits a station cannot choose (issue 8): each version records the model whose
-- limits judged it, and changing a device's model is an audited admin action.

-- The model whose acceptance limits the version was judged by (NULL: the device had no model, so
-- no limits applied). QA counts each version under this model, not the device's current one.
ALTER TABLE coefficient_sets ADD COLUMN judged_model TEXT;

-- Versions written before this migration did not record it: the device's model is the best
-- record there is. The immutability trigger is lifted for this one backfill only.
DROP TRIGGER coefficient_sets_immutable;
UPDATE coefficient_sets
SET judged_model = (SELECT d.model FROM devices d WHERE d.serial = coefficient_sets.serial);
CREATE TRIGGER coefficient_sets_immutable BEFORE UPDATE ON coefficient_sets
BEGIN
    SELECT RAISE(ABORT, 'coefficient sets are immutable');
END;

-- The audit trail gains the action `model` (an admin set a device's model) and a `detail`
-- column (for `model`: the old and the new model). SQLite cannot alter a CHECK constraint, so
-- the table is rebuilt with its rows and ids (the ids are the generations of active versions).
CREATE TABLE audit_events_new (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    at          TEXT NOT NULL,
    actor       TEXT NOT NULL,
    action      TEXT NOT NULL CHECK (action IN ('upload', 'fit', 'activate', 'model')),
    serial      TEXT NOT NULL,
    session_id  INTEGER,
    version     INTEGER,
    detail      TEXT
);
INSERT INTO audit_events_new (id, at, actor, action, serial, session_id, version)
SELECT id, at, actor, action, serial, session_id, version FROM audit_events;
DROP TABLE audit_events;
ALTER TABLE audit_events_new RENAME TO audit_events;
CREATE INDEX audit_by_serial ON audit_events (serial, id);
