use crate::config::{Config, ConfigError};

const BASE: &str = r#"
[source]
kind = "synthetic"
width_px = 640
height_px = 480

[scale]
mm_per_px = 0.5

[[target]]
name = "a"
roi = [100, 100, 64, 64]
"#;

fn err(extra: &str) -> ConfigError {
    Config::parse(&format!("{BASE}{extra}"), "t.toml").unwrap_err()
}

#[test]
fn rules_webhooks_and_outbox_parse() {
    let c = Config::parse(
        &format!(
            "{BASE}
[[alarm]]
id = \"d\"
kind = \"abs\"
target = \"a\"
warning = {{ trigger_mm = 1.0, clear_mm = 0.5 }}
alarm = {{ trigger_mm = 2.0, clear_mm = 1.5 }}
fire_hold_s = 1.0

[[alarm]]
id = \"camera\"
kind = \"source_lost\"
alarm = {{ trigger_s = 5.0 }}

[[webhook]]
name = \"ops\"
url = \"http://127.0.0.1:9/x\"
secret = \"k\"

[outbox]
capacity = 5
"
        ),
        "t",
    )
    .unwrap();
    assert_eq!(c.alarms.len(), 2);
    assert_eq!(c.webhooks[0].timeout_s, 5.0);
    assert_eq!(c.outbox.capacity, 5);
    assert_eq!(c.outbox.max_s, 300.0);
    assert!(!format!("{c:?}").contains("\"k\""), "secrets stay hidden");
}

#[test]
fn errors_name_the_key_the_line_and_the_range() {
    // Line 13 is `[[alarm]]`, the level on line 17.
    let rule = "\n[[alarm]]\nid = \"d\"\nkind = \"abs\"\ntarget = \"a\"\n";
    let e = err(&format!(
        "{rule}alarm = {{ trigger_mm = 2.0, clear_mm = 3.0 }}\n"
    ));
    assert_eq!(e.key(), Some("alarm[0].alarm.clear_mm"), "{e}");
    assert_eq!(e.line(), Some(18), "{e}");
    assert!(e.to_string().contains("expected 0 to below 2"), "{e}");

    let e = err(&format!(
        "{rule}alarm = {{ trigger_mm_s = 2.0, clear_mm_s = 1.0 }}\n"
    ));
    assert_eq!(e.key(), Some("alarm[0].alarm.trigger_mm_s"), "{e}");
    assert!(e.to_string().contains("trigger_mm / clear_mm"), "{e}");

    let e = err(&format!(
        "{rule}alarm = {{ trigger_mm = 2.0, clear_mm = 1.0 }}\nfire_hold_s = -1\n"
    ));
    assert_eq!(e.key(), Some("alarm[0].fire_hold_s"), "{e}");
    assert_eq!(e.line(), Some(19), "{e}");

    let e = err(&format!(
        "{rule}alarm = {{ trigger_mm = 2.0, clear_mm = 1.0 }}\nhold_s = 1\n"
    ));
    assert_eq!(e.key(), Some("alarm[0].hold_s"), "{e}");
    assert!(e.to_string().contains("unknown field"), "{e}");

    let e = err("\n[[alarm]]\nid = \"d\"\nkind = \"abs\"\ntarget = \"zz\"\nalarm = { trigger_mm = 2.0, clear_mm = 1.0 }\n");
    assert_eq!(e.key(), Some("alarm[0].target"), "{e}");

    let e = err("\n[[alarm]]\nid = \"c\"\nkind = \"source_lost\"\ntarget = \"a\"\nalarm = { trigger_s = 2.0 }\n");
    assert_eq!(e.key(), Some("alarm[0].target"), "{e}");

    let e = err("\n[[alarm]]\nid = \"c\"\nkind = \"reference_motion\"\nalarm = { trigger_px = 2.0, clear_px = 1.0 }\n");
    assert_eq!(e.key(), Some("alarm[0].kind"), "{e}");

    let e = err("\n[[webhook]]\nname = \"a\"\nurl = \"ftp://x/y/z/w\"\n");
    assert_eq!(e.key(), Some("webhook[0].url"), "{e}");
    let e = err("\n[outbox]\ncapacity = 0\n");
    assert_eq!(e.key(), Some("outbox.capacity"), "{e}");
    assert!(e.to_string().contains("1 to 1000000"), "{e}");
}

#[test]
fn mm_rules_need_a_scale_px_rules_do_not() {
    let no_scale = BASE.replace("[scale]\nmm_per_px = 0.5\n", "");
    let rule = "\n[[alarm]]\nid = \"d\"\nkind = \"abs\"\ntarget = \"a\"\n";
    let e = Config::parse(
        &format!("{no_scale}{rule}alarm = {{ trigger_mm = 2.0, clear_mm = 1.0 }}\n"),
        "t",
    )
    .unwrap_err();
    assert_eq!(e.key(), Some("alarm[0].alarm.trigger_mm"), "{e}");
    assert!(
        e.to_string().contains("[scale]") && e.to_string().contains("_px"),
        "{e}"
    );
    Config::parse(
        &format!("{no_scale}{rule}alarm = {{ trigger_px = 4.0, clear_px = 2.0 }}\n"),
        "t",
    )
    .unwrap();
}

#[test]
fn warning_must_be_nearer_to_zero_than_alarm() {
    let e = err("\n[[alarm]]\nid = \"d\"\nkind = \"abs\"\ntarget = \"a\"\nwarning = { trigger_mm = 3.0, clear_mm = 1.0 }\nalarm = { trigger_mm = 2.0, clear_mm = 1.0 }\n");
    assert_eq!(e.key(), Some("alarm[0].warning"), "{e}");
}
