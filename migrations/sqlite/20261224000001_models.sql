-- Device models are registered (issue 18): an upload, or an admin's change of a device's
-- model, may name only a registered model, so that a typo or a look-alike (`MG300` for
-- `MG-300`, `LIM‐300` with U+2010 for `LIM-300`) can no longer create a model without limits
-- and escape the limits of the real one. An admin registers a model with limits
-- (PUT /api/v1/models/{model}/limits) or without (PUT /api/v1/models/{model}); a site may
-- let uploads register new models (`serve --auto-register-models`).
--
-- The row is the registration's audit: who registered the model when. A model is never
-- renamed or removed.
CREATE TABLE models (
    name           TEXT PRIMARY KEY NOT NULL,
    registered_at  TEXT NOT NULL,
    registered_by  TEXT NOT NULL
);

-- Every model in use is registered, so that upgrades keep working: each model a device names,
-- or that has (or had) limits, at the first time it was seen, by `migration`. Names are kept
-- as they were stored, even one the label rule of this release refuses (docs/operations.md,
-- "Labels"): nothing stored is rewritten.
INSERT INTO models (name, registered_at, registered_by)
    SELECT name, MIN(seen), 'migration' FROM (
        SELECT model AS name, first_seen AS seen FROM devices WHERE model IS NOT NULL
        UNION ALL SELECT model, updated_at FROM model_limits
        UNION ALL SELECT model, updated_at FROM model_limits_changes
    ) AS named
    GROUP BY name;
