//! Issue 21 item 6: the files a config names (`server.token_file`, `webhook[i].secret_file`,
//! `mqtt.password_file`, `mqtt.ca_file`) are read by `check-config` as by `run`: a missing or
//! empty one fails both with exit 78, naming the key, its line and the file.

#![allow(clippy::unwrap_used)]

mod child;

use std::path::Path;
use std::process::{Command, Output};

use child::BIN;

/// A config naming every kind of file, the files in `dir` (`token`, `secret`, `pw`, and
/// `ca.pem` when `ca`).
fn config(dir: &Path, ca: bool) -> String {
    let port = child::free_port();
    format!(
        r#"[source]
kind = "synthetic"
width_px = 320
height_px = 240

[[target]]
name = "a"
roi = [100, 100, 64, 64]

[server]
listen = "{port}"
token_file = "{d}/token"

[storage]
enabled = false

[[webhook]]
name = "ops"
url = "http://127.0.0.1:9/hook"

[[webhook]]
name = "pager"
url = "http://127.0.0.1:9/page"
secret_file = "{d}/secret"

[mqtt]
url = "mqtts://127.0.0.1:8883"
username = "cam"
password_file = "{d}/pw"
{ca}"#,
        d = dir.display(),
        ca = if ca {
            format!("ca_file = \"{}/ca.pem\"\n", dir.display())
        } else {
            String::new()
        }
    )
}

/// 1-based line of the first line of `text` starting with `key =`.
fn line_of(text: &str, key: &str) -> usize {
    text.lines()
        .position(|l| l.starts_with(&format!("{key} =")))
        .unwrap()
        + 1
}

fn dispwatch(args: &[&str], cfg: &Path) -> Output {
    Command::new(BIN)
        .args(args)
        .arg(cfg)
        .env("RUST_LOG", "error")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("STATE_DIRECTORY")
        .output()
        .unwrap()
}

fn write_good_files(dir: &Path) {
    std::fs::write(dir.join("token"), "t0ken\n").unwrap();
    std::fs::write(dir.join("secret"), "s3cret\n").unwrap();
    std::fs::write(dir.join("pw"), "pw\n").unwrap();
}

#[test]
fn check_config_reads_every_named_file_and_counts_them() {
    let dir = tempfile::tempdir().unwrap();
    write_good_files(dir.path());
    let p = dir.path().join("ok.toml");
    std::fs::write(&p, config(dir.path(), false)).unwrap();
    let out = dispwatch(&["check-config"], &p);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("3 file(s) read"), "{stdout}");
}

#[test]
fn a_missing_or_empty_file_fails_check_config_and_run_with_key_and_line() {
    // (file to break, how, key, the key's name on its line)
    let cases: [(&str, bool, &str, &str); 5] = [
        ("token", false, "server.token_file", "token_file"),
        ("token", true, "server.token_file", "token_file"),
        ("secret", false, "webhook[1].secret_file", "secret_file"),
        ("secret", true, "webhook[1].secret_file", "secret_file"),
        ("pw", true, "mqtt.password_file", "password_file"),
    ];
    for (file, empty, key, bare) in cases {
        let dir = tempfile::tempdir().unwrap();
        write_good_files(dir.path());
        let f = dir.path().join(file);
        if empty {
            std::fs::write(&f, "\n").unwrap();
        } else {
            std::fs::remove_file(&f).unwrap();
        }
        let text = config(dir.path(), false);
        let line = line_of(&text, bare);
        let p = dir.path().join("bad.toml");
        std::fs::write(&p, &text).unwrap();
        for cmd in [vec!["check-config"], vec!["run", "--config"]] {
            let out = dispwatch(&cmd, &p);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(78), "{cmd:?} {file} {empty}: {err}");
            assert!(
                err.contains(&format!("line {line}"))
                    && err.contains(&format!("`{key}`"))
                    && err.contains(&f.display().to_string()),
                "{cmd:?} {file} (empty: {empty}): expected key `{key}`, line {line} and the path: {err}"
            );
        }
    }
}

#[test]
fn every_bad_file_is_named_in_one_check() {
    let dir = tempfile::tempdir().unwrap();
    // Nothing written: all four are missing; the CA is the TLS check's own message.
    let text = config(dir.path(), true);
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, &text).unwrap();
    let out = dispwatch(&["check-config"], &p);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    for (key, bare) in [
        ("server.token_file", "token_file"),
        ("webhook[1].secret_file", "secret_file"),
        ("mqtt.password_file", "password_file"),
        ("mqtt.ca_file", "ca_file"),
    ] {
        let line = line_of(&text, bare);
        assert!(
            err.lines()
                .any(|l| l.contains(&format!("`{key}`")) && l.contains(&format!("line {line}"))),
            "expected `{key}` at line {line}: {err}"
        );
    }
    // A CA file that holds no certificate is found too.
    write_good_files(dir.path());
    std::fs::write(dir.path().join("ca.pem"), "not a certificate\n").unwrap();
    let out = dispwatch(&["check-config"], &p);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(
        err.contains("`mqtt.ca_file`")
            && err.contains(&format!("line {}", line_of(&text, "ca_file"))),
        "{err}"
    );
}
