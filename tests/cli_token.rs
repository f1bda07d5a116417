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
    let list = stdout(&o);
    assert!(list.contains("line-1\tdevice\tGYRO-\t"), "{list}");
    assert!(!list.contains(&token[4..]), "list never shows a token");
    // The stored form is the SHA-256, not the token.
    for file in std::fs::read_dir(dir.path()).unwrap() {
        let bytes = std::fs::read(file.unwrap().path()).unwrap();
        assert!(!bytes.windows(64).any(|w| w == &token.as_bytes()[4..]));
    }

    let o = gyrocal(&database, &["revoke", "line-1"]);
    assert!(o.status.success());
    let list = stdout(&gyrocal(&database, &["list"]));
    assert!(
        !list.trim_end().ends_with("\t-"),
        "revoked_at is set: {list}"
    );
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
