-- Every change of a model's acceptance limits, kept: who set which limits when (model_limits
-- keeps only the limits in force). A version's judgement can then be traced to the limits that
-- were in force when it was stored. Filled by every set from now on, and here with the limits
-- in force today (their history before this migration is not known).
CREATE TABLE model_limits_changes (
    id           INTEGER PRIMARY KEY,
    model        TEXT NOT NULL,
    limits_json  TEXT NOT NULL,
    updated_at   TEXT NOT NULL,
    updated_by   TEXT NOT NULL
);
CREATE INDEX model_limits_changes_by_model ON model_limits_changes (model, id);
INSERT INTO model_limits_changes (model, limits_json, updated_at, updated_by)
    SELECT model, limits_json, updated_at, updated_by FROM model_limits ORDER BY updated_at, model;
