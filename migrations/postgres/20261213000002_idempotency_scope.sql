-- The PostgreSQL schema of migrations/sqlite/20261213000002_idempotency_scope.sql: idempotency
-- keys scoped to the caller (issue 8). A key belongs to the token that sent it and the device it
-- was sent for, so two stations may use the same key without seeing each other's results.
--
-- SQLite had to move the keys to a new column (it cannot drop a table constraint without
-- rebuilding `sessions`); PostgreSQL renames the column to the same new name, so both schemas
-- read and write `scoped_idempotency_key`, and replaces the constraint in place.
ALTER TABLE sessions RENAME COLUMN idempotency_key TO scoped_idempotency_key;
ALTER TABLE sessions DROP CONSTRAINT sessions_serial_idempotency_key_key;
CREATE UNIQUE INDEX sessions_by_caller_key
ON sessions (uploaded_by, serial, scoped_idempotency_key);
