//! `gyrocal token create|list|revoke` as a user runs them.

use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_gyrocal");

fn gyrocal(database: &str, args: &[&str]) -> Output {
    Command::new(BIN)
        .arg("token")
        .args(args)
        .env("GYROCAL_DATABASE", database)
        .output()
        .expect("gyrocal runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).unwrap()
}

/// `token list`, which must succeed: the row of the token named `name`, split into its columns
/// (id, name, role, serial_prefix, created_at, revoked_at).
fn listed(database: &str, name: &str) -> Vec<String> {
    let o = gyrocal(database, &["list"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let list = stdout(&o);
    let mut lines = list.lines();
    assert_eq!(
        lines.next(),
        Some("id\tname\trole\tserial_prefix\tcreated_at\trevoked_at"),
        "{list}"
    );
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split('\t').map(str::to_string).collect::<Vec<_>>())
        .filter(|columns| columns[1] == name)
        .collect();
    assert_eq!(rows.len(), 1, "one row named {name}: {list}");
    assert_eq!(rows[0].len(), 6, "{list}");
    rows[0].clone()
}

#[test]
fn create_prints_the_token_once_on_the_last_line_list_never_shows_it_and_revoke_marks_it() {
    let dir = tempfile::TempDir::new().unwrap();
    // The database comes from GYROCAL_DATABASE, as for `serve`.
    let database = format!("sqlite://{}", dir.path().join("g.db").display());
    let o = gyrocal(
        &database,
        &[
            "create",
            "--role",
            "device",
            "--name",
            "line-1",
            "--serial-prefix",
            "GYRO-",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = stdout(&o);
    let token = out.lines().last().unwrap();
    assert!(token.starts_with("gyc_") && token.len() == 68, "{out}");
    assert_eq!(out.matches(token).count(), 1, "printed once");

    let o = gyrocal(&database, &["list"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let list = stdout(&o);
    assert!(list.contains("line-1\tdevice\tGYRO-\t"), "{list}");
    assert!(!list.contains(&token[4..]), "list never shows a token");
    let before = listed(&database, "line-1");
    assert_eq!(before[5], "-", "not revoked yet: {before:?}");
    // The stored form is the SHA-256, not the token.
    for file in std::fs::read_dir(dir.path()).unwrap() {
        let bytes = std::fs::read(file.unwrap().path()).unwrap();
        assert!(!bytes.windows(64).any(|w| w == &token.as_bytes()[4..]));
    }

    let o = gyrocal(&database, &["revoke", "line-1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout(&o).starts_with("revoked token line-1 at "), "{o:?}");
    let after = listed(&database, "line-1");
    // revoked_at is set: an RFC 3339 time, not before the creation (same format, so the
    // strings compare as the times do).
    let revoked_at = &after[5];
    assert_ne!(revoked_at, "-", "revoked_at is set: {after:?}");
    assert!(
        revoked_at.len() >= 20 && revoked_at.as_bytes()[10] == b'T',
        "{after:?}"
    );
    assert!(revoked_at.as_str() >= after[4].as_str(), "{after:?}");
    assert_eq!(after[..5], before[..5], "only revoked_at changed");
}

#[test]
fn bad_token_commands_fail_with_exit_code_2_and_a_message() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = format!("sqlite://{}", dir.path().join("g.db").display());
    for args in [
        &["revoke", "nobody"][..],
        &[
            "create",
            "--role",
            "qa",
            "--name",
            "q",
            "--serial-prefix",
            "X",
        ][..],
        &["create", "--role", "root", "--name", "r"][..],
    ] {
        let o = gyrocal(&database, args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(!o.stderr.is_empty());
    }
    assert!(
        gyrocal(&database, &["create", "--role", "qa", "--name", "q"])
            .status
            .success()
    );
    let again = gyrocal(&database, &["create", "--role", "qa", "--name", "q"]);
    assert_eq!(again.status.code(), Some(2), "a name is unique");
}
