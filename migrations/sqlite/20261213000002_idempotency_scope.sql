-- Idempotency keys scoped to the caller (issue 8): a key belongs to the token that sent it and
-- the device it was sent for, so two stations may use the same key without seeing each other's
-- results.
--
-- The old column `sessions.idempotency_key` carries a table constraint UNIQUE (serial,
-- idempotency_key) that SQLite cannot drop without rebuilding `sessions` (with every raw
-- upload). Keys move to a new column with the scoped unique index instead; the old column is
-- left NULL from here on and is no longer read or written.
ALTER TABLE sessions ADD COLUMN scoped_idempotency_key TEXT;
UPDATE sessions SET scoped_idempotency_key = idempotency_key, idempotency_key = NULL
WHERE idempotency_key IS NOT NULL;
CREATE UNIQUE INDEX sessions_by_caller_key
ON sessions (uploaded_by, serial, scoped_idempotency_key);
