-- The PostgreSQL schema of migrations/sqlite/20261216000001_history_columns.sql: each version
-- carries the station of its session and the per-axis scale factor and bias of its coefficient
-- set in columns, so the QA history, the fleet page and the station control charts (issue 11)
-- are answered from indexes, without a join with the sessions or a read of each coefficient set.
--
-- Here the database fills them on every insert (a trigger: the same for the server, `gyrocal
-- migrate-db` and any other writer), and the rows written before are backfilled below. A scale
-- factor or bias that the stored JSON does not hold as a number stays NULL (the control chart
-- then reads that version's coefficient set, which names the corrupt row).

ALTER TABLE coefficient_sets
    ADD COLUMN station TEXT COLLATE "C",
    ADD COLUMN scale_factor_x DOUBLE PRECISION,
    ADD COLUMN scale_factor_y DOUBLE PRECISION,
    ADD COLUMN scale_factor_z DOUBLE PRECISION,
    ADD COLUMN bias_x DOUBLE PRECISION,
    ADD COLUMN bias_y DOUBLE PRECISION,
    ADD COLUMN bias_z DOUBLE PRECISION;

-- The number at `path` of the JSON text `doc`; NULL if `doc` is not JSON, or holds no number
-- there, or one outside double precision.
CREATE FUNCTION gyrocal_json_number(doc TEXT, path TEXT[]) RETURNS DOUBLE PRECISION
LANGUAGE plpgsql IMMUTABLE AS $$
DECLARE
    value jsonb;
BEGIN
    value := doc::jsonb #> path;
    IF jsonb_typeof(value) = 'number' THEN
        RETURN (value #>> '{}')::double precision;
    END IF;
    RETURN NULL;
EXCEPTION WHEN others THEN
    RETURN NULL;
END;
$$;

CREATE FUNCTION coefficient_sets_derived() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    NEW.station := (SELECT s.station FROM sessions s WHERE s.id = NEW.session_id);
    NEW.scale_factor_x := gyrocal_json_number(NEW.coefficients_json, '{metrics,axes,x,scale_factor}');
    NEW.scale_factor_y := gyrocal_json_number(NEW.coefficients_json, '{metrics,axes,y,scale_factor}');
    NEW.scale_factor_z := gyrocal_json_number(NEW.coefficients_json, '{metrics,axes,z,scale_factor}');
    NEW.bias_x := gyrocal_json_number(NEW.coefficients_json, '{metrics,axes,x,bias_dps}');
    NEW.bias_y := gyrocal_json_number(NEW.coefficients_json, '{metrics,axes,y,bias_dps}');
    NEW.bias_z := gyrocal_json_number(NEW.coefficients_json, '{metrics,axes,z,bias_dps}');
    RETURN NEW;
END;
$$;

CREATE TRIGGER coefficient_sets_derived BEFORE INSERT ON coefficient_sets
    FOR EACH ROW EXECUTE FUNCTION coefficient_sets_derived();

-- The immutability trigger is lifted for this one backfill only (the migration runs in one
-- transaction: no other write sees it lifted).
ALTER TABLE coefficient_sets DISABLE TRIGGER coefficient_sets_immutable;
UPDATE coefficient_sets c SET
    station = s.station,
    scale_factor_x = gyrocal_json_number(c.coefficients_json, '{metrics,axes,x,scale_factor}'),
    scale_factor_y = gyrocal_json_number(c.coefficients_json, '{metrics,axes,y,scale_factor}'),
    scale_factor_z = gyrocal_json_number(c.coefficients_json, '{metrics,axes,z,scale_factor}'),
    bias_x = gyrocal_json_number(c.coefficients_json, '{metrics,axes,x,bias_dps}'),
    bias_y = gyrocal_json_number(c.coefficients_json, '{metrics,axes,y,bias_dps}'),
    bias_z = gyrocal_json_number(c.coefficients_json, '{metrics,axes,z,bias_dps}')
FROM sessions s WHERE s.id = c.session_id;
ALTER TABLE coefficient_sets ENABLE TRIGGER coefficient_sets_immutable;

-- A period in the history's order, with the columns the fleet's yield counts and stage-2
-- histogram read (an index-only scan where the visibility map allows); a model's versions,
-- and a station's (with or without a model), in the history's order.
DROP INDEX coefficient_sets_by_created;
CREATE INDEX coefficient_sets_by_period ON coefficient_sets (created_at, serial, version)
    INCLUDE (judged_model, station, rejected_reasons, rms_stage2_x, rms_stage2_y, rms_stage2_z);
CREATE INDEX coefficient_sets_by_model ON coefficient_sets
    (judged_model, created_at, serial, version);
CREATE INDEX coefficient_sets_by_station_model ON coefficient_sets
    (station, judged_model, created_at, serial, version);
CREATE INDEX coefficient_sets_by_station ON coefficient_sets
    (station, created_at, serial, version);
