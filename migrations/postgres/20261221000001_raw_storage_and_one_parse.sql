-- Two costs of an upload that PostgreSQL paid and SQLite does not (BENCHMARKS.md, "Replicas",
-- 2026-12-21: `perf record` of the backends under uploads of the standard session).
--
-- 1. TOAST compressed the session's step table (`steps_json`, some 60 KB of JSON for the
--    standard session) with pglz, at 16% of PostgreSQL's CPU time an upload, to save some 34 KB
--    of a row that also holds ~1 MB of raw bytes. `sessions.raw` holds zstd or gzip frames
--    already (src/store/codec.rs), which pglz can only try and give up on. EXTERNAL keeps both
--    out of line, uncompressed. Rows already written keep their storage; both read the same.
ALTER TABLE sessions ALTER COLUMN raw SET STORAGE EXTERNAL;
ALTER TABLE sessions ALTER COLUMN steps_json SET STORAGE EXTERNAL;

-- 2. The derived columns of a version were filled by six calls of `gyrocal_json_number`, each
--    parsing the whole coefficient set as jsonb in a subtransaction of its own (the EXCEPTION
--    block): 8% of the CPU time. The set is now parsed once; a value that is not JSON still
--    leaves the columns NULL, as before.

-- The JSON text `doc` as jsonb; NULL if it is not JSON.
CREATE FUNCTION gyrocal_jsonb_or_null(doc TEXT) RETURNS jsonb
LANGUAGE plpgsql IMMUTABLE AS $$
BEGIN
    RETURN doc::jsonb;
EXCEPTION WHEN others THEN
    RETURN NULL;
END;
$$;

-- The number at `path` of `doc`; NULL if there is none there, or one that double precision cannot
-- hold (the old function's cast failed on those). Plain SQL, with no EXCEPTION block: each such
-- block is a subtransaction, entered on every call.
CREATE FUNCTION gyrocal_jsonb_number(doc jsonb, path TEXT[]) RETURNS DOUBLE PRECISION
LANGUAGE sql IMMUTABLE AS $$
    SELECT CASE
        WHEN jsonb_typeof(value) = 'number'
            AND (value::numeric = 0
                OR abs(value::numeric) BETWEEN 2.2250738585072014e-308 AND 1.7976931348623157e308)
        THEN value::numeric::double precision
    END
    FROM (SELECT doc #> path AS value) AS at_path
$$;

CREATE OR REPLACE FUNCTION coefficient_sets_derived() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    doc jsonb := gyrocal_jsonb_or_null(NEW.coefficients_json);
BEGIN
    NEW.station := (SELECT s.station FROM sessions s WHERE s.id = NEW.session_id);
    NEW.scale_factor_x := gyrocal_jsonb_number(doc, '{metrics,axes,x,scale_factor}');
    NEW.scale_factor_y := gyrocal_jsonb_number(doc, '{metrics,axes,y,scale_factor}');
    NEW.scale_factor_z := gyrocal_jsonb_number(doc, '{metrics,axes,z,scale_factor}');
    NEW.bias_x := gyrocal_jsonb_number(doc, '{metrics,axes,x,bias_dps}');
    NEW.bias_y := gyrocal_jsonb_number(doc, '{metrics,axes,y,bias_dps}');
    NEW.bias_z := gyrocal_jsonb_number(doc, '{metrics,axes,z,bias_dps}');
    RETURN NEW;
END;
$$;
