//! What can go wrong starting the MQTT output. A broker that is down is not an error: the
//! output keeps retrying and reports it through [`super::MqttHandle`].

use std::path::PathBuf;

/// Errors of the MQTT output; every one is a configuration problem (exit code 78).
#[derive(Debug, thiserror::Error)]
pub enum MqttError {
    #[error("key `{key}`: {reason}")]
    Config { key: &'static str, reason: String },
    #[error("key `{key}`: cannot read {path}: {reason}")]
    File {
        key: &'static str,
        path: PathBuf,
        reason: String,
    },
    #[error("key `{key}`: {path}: {reason}")]
    Tls {
        key: &'static str,
        path: PathBuf,
        reason: String,
    },
    #[error("TLS setup: {reason}")]
    TlsSetup { reason: String },
}
