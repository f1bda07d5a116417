-- The change feed of several replicas on one database (src/store/changes.rs): every change of a
-- device's active version and of a token is announced on the channel `gyrocal_changes`, from
-- the transaction that makes it, so PostgreSQL delivers it to every listening replica when (and
-- only if) that transaction commits. Writes of any process announce themselves this way: a
-- replica's upload or activation, `gyrocal token revoke`, an operator's psql.
--
-- Payloads: `active <generation> <serial>` and `tokens`. (Replicas also send `ping` to check that
-- their own listening connection still hears the channel.)

CREATE FUNCTION gyrocal_announce_active() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM pg_notify('gyrocal_changes', 'active ' || NEW.generation || ' ' || NEW.serial);
    RETURN NULL;
END
$$;

CREATE TRIGGER active_versions_announce AFTER INSERT OR UPDATE ON active_versions
    FOR EACH ROW EXECUTE FUNCTION gyrocal_announce_active();

CREATE FUNCTION gyrocal_announce_tokens() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM pg_notify('gyrocal_changes', 'tokens');
    RETURN NULL;
END
$$;

CREATE TRIGGER api_tokens_announce AFTER INSERT OR UPDATE OR DELETE ON api_tokens
    FOR EACH STATEMENT EXECUTE FUNCTION gyrocal_announce_tokens();
