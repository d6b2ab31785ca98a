//! Every file in config/ parses and validates; the demo config is the embedded one.

#![allow(clippy::unwrap_used)]

use dispwatch::config::Config;

#[test]
fn every_example_config_loads() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|e| e.to_str()) == Some("toml") {
            let cfg = Config::load(&p).unwrap_or_else(|e| panic!("{e}"));
            assert!(!cfg.targets.is_empty(), "{}", p.display());
            n += 1;
        }
    }
    assert!(
        n >= 3,
        "expected the v4l2, replay and demo examples, found {n}"
    );
    let kinds: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| Config::load(&e.unwrap().path()).ok())
        .map(|c| c.source.kind().to_string())
        .collect();
    for k in ["v4l2", "replay", "synthetic"] {
        assert!(kinds.iter().any(|x| x == k), "no {k} example");
    }
}

#[test]
fn embedded_demo_is_config_demo_toml() {
    let file =
        Config::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/demo.toml"))
            .unwrap();
    assert_eq!(file, Config::demo().unwrap());
}

/// The unit file keeps the promises the daemon relies on.
#[test]
fn systemd_unit_has_notify_watchdog_restart_policy_and_hardening() {
    let unit = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd/dispwatch.service"),
    )
    .unwrap();
    let has = |line: &str| unit.lines().any(|l| l.trim() == line);
    for line in [
        "Type=notify",
        "Restart=always",
        "RestartPreventExitStatus=78",
        "SupplementaryGroups=video",
        "StateDirectory=dispwatch",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "DeviceAllow=char-video4linux rw",
        "ExecReload=/bin/kill -HUP $MAINPID",
    ] {
        assert!(has(line), "missing `{line}`");
    }
    assert!(unit.lines().any(|l| l.starts_with("WatchdogSec=")));
    assert!(unit.lines().any(|l| l.starts_with("User=")));
    assert!(
        !unit
            .lines()
            .any(|l| l.trim_start().starts_with("PrivateDevices=yes")),
        "PrivateDevices hides the cameras"
    );
}
