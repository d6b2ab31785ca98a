//! `[mqtt]`: the broker, credentials, TLS files, topics and rates of the MQTT output.
//!
//! The section is optional: absent, the daemon publishes nothing. [`MqttSection::check`]
//! runs from `Config::check`, so every range error names the key and line like any other
//! config error; files (password, CA, client certificate) are read when the output starts.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::error::MqttError;
use super::topics;
use crate::secret::Secret;
use crate::section::{Checked, Problem};

/// `[mqtt]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MqttSection {
    /// Broker, `mqtt://host[:port]` (TCP, port 1883 by default) or `mqtts://host[:port]`
    /// (TLS, port 8883 by default). Required.
    pub url: String,
    /// MQTT client id; default `dispwatch-<unit>`. Must be unique on the broker: a second
    /// client with the same id disconnects the first.
    pub client_id: Option<String>,
    /// First topic level(s), e.g. `dispwatch` or `site/bridge-7`; no `+`, `#` or empty level.
    pub topic_prefix: String,
    /// QoS of the sample topic: 0 (at most once, the default) or 1 (at least once).
    /// Alarms always go with QoS 1, status with QoS 1 and retained.
    pub qos_samples: u8,
    /// User name for the broker (MQTT CONNECT); none = anonymous.
    pub username: Option<String>,
    /// Password (needs `username`). Not together with `password_file`.
    pub password: Option<Secret>,
    /// File holding the password (first line, trimmed), e.g. a systemd credential.
    pub password_file: Option<PathBuf>,
    /// PEM file of the CA certificate(s) that signed the broker's (mqtts only); default: the
    /// system's CA store.
    pub ca_file: Option<PathBuf>,
    /// PEM client certificate (chain) for mutual TLS (mqtts only; with `client_key_file`).
    pub client_cert_file: Option<PathBuf>,
    /// PEM private key of `client_cert_file` (PKCS#8, PKCS#1 or SEC1).
    pub client_key_file: Option<PathBuf>,
    /// Samples per second per target on `<target>/sample`, Hz (0 = every frame; else each
    /// target is decimated to at most this rate on the source clock).
    pub sample_rate_hz: f64,
    /// Publish a retained `<target>/latest` topic (the newest sample, at `latest_rate_hz`).
    pub retain_latest: bool,
    /// Rate of the retained `latest` topic per target, Hz.
    pub latest_rate_hz: f64,
    /// Period of the retained status message, s (also sent when the source state changes).
    pub status_interval_s: f64,
    /// MQTT keepalive, s (whole seconds, 1 to 65535): the broker fires the last will about
    /// 1.5 times this long after the unit went silent.
    pub keepalive_s: u32,
    /// Time a connection attempt may take, s.
    pub connect_timeout_s: u32,
    /// Samples waiting for the broker at most; when full the oldest is dropped and counted.
    pub queue_capacity: usize,
    /// First reconnect delay after a failure, s (doubles each failure).
    pub retry_initial_s: f64,
    /// Cap of the reconnect delay, s.
    pub retry_max_s: f64,
    /// Time an alarm delivery waits for the broker's PUBACK before it is retried, s.
    pub ack_timeout_s: f64,
}

impl Default for MqttSection {
    fn default() -> Self {
        Self {
            url: String::new(),
            client_id: None,
            topic_prefix: "dispwatch".into(),
            qos_samples: 0,
            username: None,
            password: None,
            password_file: None,
            ca_file: None,
            client_cert_file: None,
            client_key_file: None,
            sample_rate_hz: 0.0,
            retain_latest: true,
            latest_rate_hz: 1.0,
            status_interval_s: 5.0,
            keepalive_s: 30,
            connect_timeout_s: 5,
            queue_capacity: 1024,
            retry_initial_s: 0.5,
            retry_max_s: 30.0,
            ack_timeout_s: 10.0,
        }
    }
}

/// Where the broker is, parsed from `url`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BrokerUrl {
    /// `mqtts://`.
    pub tls: bool,
    /// Host name or IP address (IPv6 without brackets).
    pub host: String,
    pub port: u16,
}

impl BrokerUrl {
    /// Parses `mqtt://host[:port]` or `mqtts://host[:port]`; the error says what is wrong.
    pub fn parse(url: &str) -> Result<Self, String> {
        let expected = "expected mqtt://host:port or mqtts://host:port";
        let (tls, rest) = if let Some(r) = url.strip_prefix("mqtts://") {
            (true, r)
        } else if let Some(r) = url.strip_prefix("mqtt://") {
            (false, r)
        } else if url.is_empty() {
            return Err(format!("no broker given, {expected}"));
        } else {
            return Err(format!(
                "'{url}' has no mqtt:// or mqtts:// scheme, {expected}"
            ));
        };
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        if rest.contains(['/', '@', '?', '#']) {
            return Err(format!(
                "'{url}' has a path, query or user part, {expected} (credentials go in username/password)"
            ));
        }
        let (host, port) = if let Some(v6) = rest.strip_prefix('[') {
            let Some((h, after)) = v6.split_once(']') else {
                return Err(format!("'{url}' has an unclosed '[', {expected}"));
            };
            (h, after.strip_prefix(':'))
        } else {
            match rest.rsplit_once(':') {
                Some((h, p)) => (h, Some(p)),
                None => (rest, None),
            }
        };
        if host.is_empty() {
            return Err(format!("'{url}' has no host, {expected}"));
        }
        let port = match port {
            None => {
                if tls {
                    8883
                } else {
                    1883
                }
            }
            Some(p) => match p.parse::<u16>() {
                Ok(p) if p > 0 => p,
                _ => return Err(format!("'{url}' has port '{p}', expected 1 to 65535")),
            },
        };
        Ok(Self {
            tls,
            host: host.to_string(),
            port,
        })
    }
}

impl std::fmt::Display for BrokerUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let scheme = if self.tls { "mqtts" } else { "mqtt" };
        if self.host.contains(':') {
            write!(f, "{scheme}://[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{scheme}://{}:{}", self.host, self.port)
        }
    }
}

fn range(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Checked {
    crate::section::range(&format!("mqtt.{key}"), v, lo, hi, unit)
}

fn bad(key: &str, message: impl Into<String>) -> Checked {
    Err(Problem::new(format!("mqtt.{key}"), message))
}

impl MqttSection {
    /// The broker (checked by [`MqttSection::check`]).
    pub fn broker(&self) -> Result<BrokerUrl, MqttError> {
        BrokerUrl::parse(&self.url).map_err(|reason| MqttError::Config {
            key: "mqtt.url",
            reason,
        })
    }

    /// The client id in effect for `unit`.
    pub fn client_id_for(&self, unit: &str) -> String {
        self.client_id
            .clone()
            .unwrap_or_else(|| format!("dispwatch-{unit}"))
    }

    /// Every range and cross-field rule of `[mqtt]`.
    pub fn check(&self) -> Checked {
        let url = match BrokerUrl::parse(&self.url) {
            Ok(u) => u,
            Err(m) => return bad("url", m),
        };
        if let Some(id) = &self.client_id {
            if id.is_empty() || id.len() > 128 || id.chars().any(|c| c.is_control()) {
                return bad(
                    "client_id",
                    format!("'{id}' is not usable, expected 1 to 128 printable characters"),
                );
            }
        }
        if let Err(why) = topics::check_prefix(&self.topic_prefix) {
            return bad("topic_prefix", why);
        }
        if self.qos_samples > 1 {
            return bad(
                "qos_samples",
                format!("{} is out of range, expected 0 or 1", self.qos_samples),
            );
        }
        if self.username.as_ref().is_some_and(|u| u.is_empty()) {
            return bad("username", "expected a non-empty user name");
        }
        if self.password.is_some() && self.password_file.is_some() {
            return bad(
                "password_file",
                "give either password or password_file, not both",
            );
        }
        if (self.password.is_some() || self.password_file.is_some()) && self.username.is_none() {
            let key = if self.password.is_some() {
                "password"
            } else {
                "password_file"
            };
            return bad(key, "a password needs a username");
        }
        match (&self.client_cert_file, &self.client_key_file) {
            (Some(_), None) => {
                return bad("client_cert_file", "needs client_key_file as well");
            }
            (None, Some(_)) => {
                return bad("client_key_file", "needs client_cert_file as well");
            }
            _ => {}
        }
        if !url.tls {
            for (key, set) in [
                ("ca_file", self.ca_file.is_some()),
                ("client_cert_file", self.client_cert_file.is_some()),
                ("client_key_file", self.client_key_file.is_some()),
            ] {
                if set {
                    return bad(key, "TLS files need an mqtts:// url");
                }
            }
        }
        range(
            "sample_rate_hz",
            self.sample_rate_hz,
            0.0,
            1000.0,
            " Hz (0 = every frame)",
        )?;
        range("latest_rate_hz", self.latest_rate_hz, 0.01, 100.0, " Hz")?;
        range(
            "status_interval_s",
            self.status_interval_s,
            0.5,
            3600.0,
            " s",
        )?;
        range(
            "keepalive_s",
            f64::from(self.keepalive_s),
            1.0,
            65535.0,
            " s",
        )?;
        range(
            "connect_timeout_s",
            f64::from(self.connect_timeout_s),
            1.0,
            300.0,
            " s",
        )?;
        range(
            "queue_capacity",
            self.queue_capacity as f64,
            1.0,
            1_000_000.0,
            " samples",
        )?;
        range("retry_initial_s", self.retry_initial_s, 0.01, 3600.0, " s")?;
        range(
            "retry_max_s",
            self.retry_max_s,
            self.retry_initial_s,
            3600.0,
            " s",
        )?;
        range("ack_timeout_s", self.ack_timeout_s, 0.1, 600.0, " s")?;
        Ok(())
    }

    /// The password in effect: `password`, or the first line of `password_file`.
    pub fn load_password(&self) -> Result<Option<Secret>, MqttError> {
        if let Some(p) = &self.password {
            return Ok(Some(p.clone()));
        }
        let Some(path) = &self.password_file else {
            return Ok(None);
        };
        let text = read_file("mqtt.password_file", path)?;
        let first = text.lines().next().unwrap_or("").trim();
        if first.is_empty() {
            return Err(MqttError::File {
                key: "mqtt.password_file",
                path: path.clone(),
                reason: "the password file is empty".into(),
            });
        }
        Ok(Some(Secret::new(first)))
    }
}

pub(crate) fn read_file(key: &'static str, path: &Path) -> Result<String, MqttError> {
    std::fs::read_to_string(path).map_err(|e| MqttError::File {
        key,
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Config, ConfigError};

    const BASE: &str = r#"
[source]
kind = "synthetic"
width_px = 640
height_px = 480

[[target]]
name = "a"
roi = [100, 100, 64, 64]

[mqtt]
url = "mqtt://127.0.0.1:1883"
"#;

    fn err(extra: &str) -> ConfigError {
        Config::parse(&format!("{BASE}{extra}"), "t.toml").unwrap_err()
    }

    #[test]
    fn absent_section_is_off_and_minimal_takes_defaults() {
        let no = BASE.split("[mqtt]").next().unwrap();
        assert!(Config::parse(no, "t").unwrap().mqtt.is_none());
        let c = Config::parse(BASE, "t").unwrap();
        let m = c.mqtt.unwrap();
        assert_eq!(m.topic_prefix, "dispwatch");
        assert_eq!(m.qos_samples, 0);
        assert_eq!(m.client_id_for("pier-1"), "dispwatch-pier-1");
        assert_eq!(m.broker().unwrap().port, 1883);
    }

    #[test]
    fn urls_parse_with_default_ports_and_say_what_is_wrong() {
        let u = BrokerUrl::parse("mqtts://broker.site").unwrap();
        assert_eq!(
            (u.tls, u.host.as_str(), u.port),
            (true, "broker.site", 8883)
        );
        let u = BrokerUrl::parse("mqtt://[::1]:1884").unwrap();
        assert_eq!((u.host.as_str(), u.port), ("::1", 1884));
        assert_eq!(u.to_string(), "mqtt://[::1]:1884");
        assert!(BrokerUrl::parse("tcp://h:1")
            .unwrap_err()
            .contains("scheme"));
        assert!(BrokerUrl::parse("mqtt://h:0")
            .unwrap_err()
            .contains("1 to 65535"));
        assert!(BrokerUrl::parse("mqtt://u:p@h")
            .unwrap_err()
            .contains("username"));
        assert!(BrokerUrl::parse("mqtt://:1883")
            .unwrap_err()
            .contains("no host"));
    }

    #[test]
    fn errors_name_key_line_and_range() {
        let e = Config::parse(&BASE.replace("mqtt://127.0.0.1:1883", "http://x"), "t.toml")
            .unwrap_err();
        assert_eq!(e.key(), Some("mqtt.url"), "{e}");
        assert_eq!(e.line(), Some(12), "{e}");
        let e = err("qos_samples = 2\n");
        assert_eq!(e.key(), Some("mqtt.qos_samples"), "{e}");
        assert_eq!(e.line(), Some(13), "{e}");
        assert!(e.to_string().contains("0 or 1"), "{e}");
        let e = err("keepalive_s = 0\n");
        assert!(e.to_string().contains("1 to 65535 s"), "{e}");
        let e = err("sample_rate_hz = -1\n");
        assert_eq!(e.key(), Some("mqtt.sample_rate_hz"), "{e}");
        let e = err("retry_initial_s = 5.0\nretry_max_s = 1.0\n");
        assert_eq!(e.key(), Some("mqtt.retry_max_s"), "{e}");
        assert_eq!(e.line(), Some(14), "{e}");
        let e = err("queue_capacity = 0\n");
        assert!(e.to_string().contains("samples"), "{e}");
        let e = err("retain = true\n");
        assert_eq!(e.key(), Some("mqtt.retain"), "{e}");
        assert!(e.to_string().contains("unknown field"), "{e}");
    }

    #[test]
    fn topic_prefix_and_credentials_are_checked() {
        let e = err("topic_prefix = \"site/+\"\n");
        assert_eq!(e.key(), Some("mqtt.topic_prefix"), "{e}");
        assert!(e.to_string().contains("'+'"), "{e}");
        let e = err("password = \"x\"\n");
        assert_eq!(e.key(), Some("mqtt.password"), "{e}");
        let e = err("username = \"u\"\npassword = \"x\"\npassword_file = \"/p\"\n");
        assert_eq!(e.key(), Some("mqtt.password_file"), "{e}");
        let e = err("ca_file = \"/ca.pem\"\n");
        assert!(e.to_string().contains("mqtts://"), "{e}");
        let e = Config::parse(
            &format!(
                "{}client_cert_file = \"/c.pem\"\n",
                BASE.replace("mqtt://", "mqtts://")
            ),
            "t",
        )
        .unwrap_err();
        assert_eq!(e.key(), Some("mqtt.client_cert_file"), "{e}");
        let e = err("client_id = \"\"\n");
        assert_eq!(e.key(), Some("mqtt.client_id"), "{e}");
    }

    #[test]
    fn password_comes_from_the_file_and_is_hidden() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("pw");
        std::fs::write(&f, " s3cret \nrest\n").unwrap();
        let c = Config::parse(
            &format!(
                "{BASE}username = \"cam\"\npassword_file = \"{}\"\n",
                f.display()
            ),
            "t",
        )
        .unwrap();
        let m = c.mqtt.unwrap();
        assert_eq!(m.load_password().unwrap().unwrap().expose(), "s3cret");
        let m = MqttSection {
            password: Some(Secret::new("inline")),
            ..MqttSection::default()
        };
        assert!(!format!("{m:?}").contains("inline"));
        let missing = MqttSection {
            password_file: Some(dir.path().join("nope")),
            ..MqttSection::default()
        };
        let e = missing.load_password().unwrap_err();
        assert!(e.to_string().contains("mqtt.password_file"), "{e}");
    }
}
