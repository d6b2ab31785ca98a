//! The webhook sink: POSTs transitions as JSON to one receiver.
//!
//! # Payload
//!
//! Without grouping (`group_window_s = 0`), one transition per POST, the [`Transition`]
//! object itself:
//!
//! ```json
//! {"target":"span-1","rule":"deflection","kind":"abs","level":"alarm","phase":"firing",
//!  "value":5.2,"threshold":5.0,"unit":"mm","since_ms":1700000000000,"at_ms":1700000002000,
//!  "fingerprint":"3f2a9c0d1e4b5a67","idempotency_key":"3f2a9c0d1e4b5a67-1700000002000-firing-...",
//!  "unit_name":"pier3-east"}
//! ```
//!
//! With grouping, one object with every transition of the window, oldest first:
//! `{"unit_name": "...", "count": 2, "transitions": [ {...}, {...} ]}`.
//!
//! # Headers
//!
//! - `Idempotency-Key`: the transition's key; for a group, `group-` + the first 32 hex digits
//!   of SHA-256 over the transitions' keys joined by `\n` (stable across retries). Receivers
//!   that handle groups should drop duplicates by each transition's `idempotency_key`.
//! - `X-Dispwatch-Timestamp`: Unix time of this attempt, s.
//! - `X-Dispwatch-Signature` (when a secret is set): `sha256=` + lower-case hex of
//!   HMAC-SHA256(secret, timestamp + "." + body). To verify: take the raw body bytes, compute
//!   the HMAC over `X-Dispwatch-Timestamp` value, a `.`, and the body; compare in constant time;
//!   reject timestamps more than a few minutes old to stop replays.
//!
//! # Answers
//!
//! 2xx is delivered; 408, 429, 5xx, timeouts and connection errors are retried; any other
//! status (4xx, and 3xx: redirects are not followed) is rejected and not retried.

use std::time::Duration;

use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};

use super::config::WebhookConfig;
use super::fingerprint::hex;
use super::sink::DeliveryFuture;
use super::{Delivery, Sink, Transition};
use crate::secret::Secret;

/// Why a webhook sink cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum WebhookError {
    #[error("webhook '{name}': cannot read secret_file: {reason}")]
    Secret { name: String, reason: String },
    #[error("webhook '{name}': cannot build the HTTP client: {reason}")]
    Client { name: String, reason: String },
}

/// One receiver.
pub struct WebhookSink {
    id: String,
    url: String,
    secret: Option<Secret>,
    grouped: bool,
    client: reqwest::Client,
}

/// `sha256=<hex>` of HMAC-SHA256(secret, timestamp + "." + body).
pub fn signature(secret: &[u8], timestamp: &str, body: &[u8]) -> String {
    // HMAC takes keys of any length; this cannot fail.
    let mut mac = match Hmac::<Sha256>::new_from_slice(secret) {
        Ok(m) => m,
        Err(_) => return String::new(),
    };
    mac.update(timestamp.as_bytes());
    mac.update(b".");
    mac.update(body);
    format!("sha256={}", hex(&mac.finalize().into_bytes()))
}

/// The idempotency key of a delivery of `batch`.
pub fn batch_key(batch: &[Transition], grouped: bool) -> String {
    match batch {
        [one] if !grouped => one.idempotency_key.clone(),
        many => {
            let mut h = Sha256::new();
            for (i, t) in many.iter().enumerate() {
                if i > 0 {
                    h.update(b"\n");
                }
                h.update(t.idempotency_key.as_bytes());
            }
            format!("group-{}", &hex(&h.finalize())[..32])
        }
    }
}

/// The body of a delivery of `batch`.
pub fn body(batch: &[Transition], grouped: bool) -> Result<Vec<u8>, serde_json::Error> {
    match batch {
        [one] if !grouped => serde_json::to_vec(one),
        many => serde_json::to_vec(&serde_json::json!({
            "unit_name": many.first().map(|t| t.unit_name.as_str()).unwrap_or(""),
            "count": many.len(),
            "transitions": many,
        })),
    }
}

impl WebhookSink {
    /// Builds the sink of one `[[webhook]]` (reads `secret_file`).
    pub fn new(cfg: &WebhookConfig) -> Result<Self, WebhookError> {
        let secret = cfg.load_secret().map_err(|e| WebhookError::Secret {
            name: cfg.name.clone(),
            reason: e.to_string(),
        })?;
        let client = reqwest::Client::builder()
            .timeout(Duration::from_secs_f64(cfg.timeout_s))
            .connect_timeout(Duration::from_secs_f64(cfg.timeout_s))
            .redirect(reqwest::redirect::Policy::none())
            .user_agent(concat!("dispwatch/", env!("CARGO_PKG_VERSION")))
            .build()
            .map_err(|e| WebhookError::Client {
                name: cfg.name.clone(),
                reason: e.to_string(),
            })?;
        Ok(Self {
            id: format!("webhook:{}", cfg.name),
            url: cfg.url.clone(),
            secret,
            grouped: cfg.group_window_s > 0.0,
            client,
        })
    }

    async fn post(&self, batch: &[Transition]) -> Delivery {
        let body = match body(batch, self.grouped) {
            Ok(b) => b,
            Err(e) => return Delivery::Rejected(format!("cannot encode: {e}")),
        };
        let ts = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0)
            .to_string();
        let mut req = self
            .client
            .post(&self.url)
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .header("Idempotency-Key", batch_key(batch, self.grouped))
            .header("X-Dispwatch-Timestamp", &ts);
        if let Some(s) = &self.secret {
            req = req.header(
                "X-Dispwatch-Signature",
                signature(s.expose().as_bytes(), &ts, &body),
            );
        }
        match req.body(body).send().await {
            Ok(resp) => {
                let status = resp.status();
                let code = status.as_u16();
                if status.is_success() {
                    Delivery::Delivered
                } else if code == 408 || code == 429 || status.is_server_error() {
                    Delivery::Retry(format!("HTTP {code}"))
                } else {
                    Delivery::Rejected(format!("HTTP {code}"))
                }
            }
            Err(e) if e.is_timeout() => Delivery::Retry("timed out".into()),
            Err(e) if e.is_connect() => Delivery::Retry(format!("cannot connect: {e}")),
            Err(e) => Delivery::Retry(format!("request failed: {e}")),
        }
    }
}

impl Sink for WebhookSink {
    fn id(&self) -> &str {
        &self.id
    }

    fn deliver<'a>(&'a self, batch: &'a [Transition]) -> DeliveryFuture<'a> {
        Box::pin(self.post(batch))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signature_matches_an_independent_implementation() {
        // python3: hmac.new(b"Jefe", b"1700000000.what do ya want for nothing?", sha256)
        let s = signature(b"Jefe", "1700000000", b"what do ya want for nothing?");
        assert_eq!(
            s,
            "sha256=1cdd0650c8be1cb0974b1788d458b1e781206cfef59b85faafc582d2e182c57e"
        );
    }
}
