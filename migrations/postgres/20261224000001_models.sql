-- The PostgreSQL schema of migrations/sqlite/20261224000001_models.sql: device models are
-- registered; every model in use is registered here, by `migration`.
CREATE TABLE models (
    name           TEXT COLLATE "C" PRIMARY KEY,
    registered_at  TEXT NOT NULL,
    registered_by  TEXT NOT NULL
);

INSERT INTO models (name, registered_at, registered_by)
    SELECT name, MIN(seen), 'migration' FROM (
        SELECT model AS name, first_seen AS seen FROM devices WHERE model IS NOT NULL
        UNION ALL SELECT model, updated_at FROM model_limits
        UNION ALL SELECT model, updated_at FROM model_limits_changes
    ) AS named
    GROUP BY name;
