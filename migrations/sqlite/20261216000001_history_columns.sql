-- The QA history, the fleet page and the station control charts (issue 11) answered from
-- indexes: each version carries the station of its session and the per-axis scale factor and
-- bias of its coefficient set in columns, so a query by station needs no join with the sessions
-- (whose rows hold the raw uploads) and a control chart no read of each coefficient set.
--
-- The store fills the new columns when it writes a version (src/store/sqlite.rs,
-- insert_version_in, from the same JSON it stores); the rows written before are backfilled here.
-- A scale factor or bias that the stored JSON does not hold as a number stays NULL (the control
-- chart then reads that version's coefficient set, which names the corrupt row).

ALTER TABLE coefficient_sets ADD COLUMN station TEXT;
ALTER TABLE coefficient_sets ADD COLUMN scale_factor_x REAL;
ALTER TABLE coefficient_sets ADD COLUMN scale_factor_y REAL;
ALTER TABLE coefficient_sets ADD COLUMN scale_factor_z REAL;
ALTER TABLE coefficient_sets ADD COLUMN bias_x REAL;
ALTER TABLE coefficient_sets ADD COLUMN bias_y REAL;
ALTER TABLE coefficient_sets ADD COLUMN bias_z REAL;

-- The immutability trigger is lifted for this one backfill only (the migration runs in one
-- transaction: no other write sees it lifted).
DROP TRIGGER coefficient_sets_immutable;
UPDATE coefficient_sets SET
    station = (SELECT s.station FROM sessions s WHERE s.id = coefficient_sets.session_id),
    scale_factor_x = CASE WHEN json_valid(coefficients_json)
        AND json_type(coefficients_json, '$.metrics.axes.x.scale_factor') IN ('integer', 'real')
        THEN json_extract(coefficients_json, '$.metrics.axes.x.scale_factor') END,
    scale_factor_y = CASE WHEN json_valid(coefficients_json)
        AND json_type(coefficients_json, '$.metrics.axes.y.scale_factor') IN ('integer', 'real')
        THEN json_extract(coefficients_json, '$.metrics.axes.y.scale_factor') END,
    scale_factor_z = CASE WHEN json_valid(coefficients_json)
        AND json_type(coefficients_json, '$.metrics.axes.z.scale_factor') IN ('integer', 'real')
        THEN json_extract(coefficients_json, '$.metrics.axes.z.scale_factor') END,
    bias_x = CASE WHEN json_valid(coefficients_json)
        AND json_type(coefficients_json, '$.metrics.axes.x.bias_dps') IN ('integer', 'real')
        THEN json_extract(coefficients_json, '$.metrics.axes.x.bias_dps') END,
    bias_y = CASE WHEN json_valid(coefficients_json)
        AND json_type(coefficients_json, '$.metrics.axes.y.bias_dps') IN ('integer', 'real')
        THEN json_extract(coefficients_json, '$.metrics.axes.y.bias_dps') END,
    bias_z = CASE WHEN json_valid(coefficients_json)
        AND json_type(coefficients_json, '$.metrics.axes.z.bias_dps') IN ('integer', 'real')
        THEN json_extract(coefficients_json, '$.metrics.axes.z.bias_dps') END;
CREATE TRIGGER coefficient_sets_immutable BEFORE UPDATE ON coefficient_sets
BEGIN
    SELECT RAISE(ABORT, 'coefficient sets are immutable');
END;

-- A period (or everything), in the history's order; it also holds every column the fleet's
-- yield counts and stage-2 histogram read, so they are answered from this index alone (a
-- version's row is kilobytes of coefficient-set JSON). It replaces the index on created_at.
DROP INDEX coefficient_sets_by_created;
CREATE INDEX coefficient_sets_by_period ON coefficient_sets
    (created_at, serial, version, judged_model, station, rejected_reasons,
     rms_stage2_x, rms_stage2_y, rms_stage2_z);
-- A model's versions, and a station's (with or without a model), in the history's order.
CREATE INDEX coefficient_sets_by_model ON coefficient_sets
    (judged_model, created_at, serial, version);
CREATE INDEX coefficient_sets_by_station_model ON coefficient_sets
    (station, judged_model, created_at, serial, version);
CREATE INDEX coefficient_sets_by_station ON coefficient_sets
    (station, created_at, serial, version);
