-- The PostgreSQL schema of migrations/sqlite/20261213000001_judged_model.sql: each version
-- records the model whose acceptance limits judged it, and changing a device's model is an
-- audited admin action (issue 8).

-- The model whose acceptance limits the version was judged by (NULL: the device had no model, so
-- no limits applied). QA counts each version under this model, not the device's current one.
ALTER TABLE coefficient_sets ADD COLUMN judged_model TEXT COLLATE "C";

-- Versions written before this migration did not record it: the device's model is the best
-- record there is. The immutability trigger is lifted for this one backfill only (the migration
-- runs in one transaction: no other write sees it lifted).
ALTER TABLE coefficient_sets DISABLE TRIGGER coefficient_sets_immutable;
UPDATE coefficient_sets c SET judged_model = d.model FROM devices d WHERE d.serial = c.serial;
ALTER TABLE coefficient_sets ENABLE TRIGGER coefficient_sets_immutable;

-- The audit trail gains the action `model` (an admin set a device's model) and a `detail`
-- column (for `model`: the old and the new model). PostgreSQL alters the CHECK constraint in
-- place; rows and ids (the generations of active versions) stay as they are.
ALTER TABLE audit_events
    DROP CONSTRAINT audit_events_action_check,
    ADD CONSTRAINT audit_events_action_check
        CHECK (action IN ('upload', 'fit', 'activate', 'model')),
    ADD COLUMN detail TEXT;
