-- How `sessions.raw` is compressed (src/store/codec.rs): `gzip` (a client's own gzip body, kept
-- as sent, when `client_gzip` is true; else the server's gzip of the exact bytes, as every row
-- before this migration holds) or `zstd` (the server's zstd of the exact bytes, from now on).
-- Existing rows are all gzip: the default fills them.
ALTER TABLE sessions ADD COLUMN raw_codec TEXT NOT NULL DEFAULT 'gzip'
    CHECK (raw_codec IN ('gzip', 'zstd'));
