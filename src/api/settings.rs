//! `[server]`: the HTTP API's section of the config, checked here.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::Deserialize;

use crate::secret::Secret;
use crate::section::{range, Checked, Problem};

/// `[server]`: the HTTP API.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerSection {
    /// Address of the HTTP API (127.0.0.1 by default; binding elsewhere is a choice).
    pub listen: SocketAddr,
    /// Bearer token every endpoint but health requires; none = no authentication.
    pub token: Option<Secret>,
    /// File holding the token (first line, trimmed), e.g. a systemd credential
    /// (`$CREDENTIALS_DIRECTORY/dispwatch-token`). Not together with `token`.
    pub token_file: Option<PathBuf>,
    /// Open HTTP connections at most (1 to 65536); more wait to be accepted.
    pub max_connections: usize,
    /// Open connections per client IP address at most (1 to 65536); a new one beyond it
    /// closes that address's connection idle the longest, or is refused.
    pub max_connections_per_client: usize,
    /// Connections kept for `/api/v1/health` and requests with the token (0 to 4096, at most
    /// an eighth of `max_connections`): once only these are left, new connections serve
    /// nothing else (503).
    pub reserve_connections: usize,
    /// Near the connection cap, a connection idle this long (no request yet, or keep-alive
    /// between requests) is closed to make room for a new one, s (0.05 to 3600).
    pub crowded_idle_s: f64,
    /// WebSocket stream clients at most (1 to 4096); more get 503.
    pub max_ws_clients: usize,
    /// Time a request may take before it gets 503, s (WebSocket streams are not bound by it).
    pub request_timeout_s: f64,
    /// Time a client has to send a request's whole head (request line and headers), s; a
    /// client that trickles or sends nothing is disconnected then (0.1 to 3600).
    pub header_read_timeout_s: f64,
    /// A stream client behind (lagging) longer than this is closed, s.
    pub ws_max_behind_s: f64,
    /// Kernel send buffer per connection, bytes (4096 to 16777216): what a client that stops
    /// reading can hide before it counts as behind.
    pub send_buffer_bytes: u32,
    /// Origins allowed by CORS (`https://host:port`, or `*`); empty = CORS off. Also the
    /// foreign origins allowed to open the WebSocket stream.
    pub cors_origins: Vec<String>,
    /// Names the `Host` header may carry besides IP addresses, `localhost` and this
    /// machine's hostname (e.g. a DNS name of the unit); `["*"]` = any (check off).
    pub allowed_hosts: Vec<String>,
    /// Samples kept per target in the API's in-memory history window (100 to 10_000_000;
    /// about 56 bytes each): 36000 is 20 min at 30 fps.
    pub history_samples: usize,
}

impl Default for ServerSection {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token: None,
            token_file: None,
            max_connections: 256,
            max_connections_per_client: 64,
            reserve_connections: 16,
            crowded_idle_s: 1.0,
            max_ws_clients: 32,
            request_timeout_s: 10.0,
            header_read_timeout_s: 10.0,
            ws_max_behind_s: 5.0,
            send_buffer_bytes: 128 * 1024,
            cors_origins: Vec::new(),
            allowed_hosts: Vec::new(),
            history_samples: 36_000,
        }
    }
}

impl ServerSection {
    /// The token in effect: `token`, or the first line of `token_file`; `None` without either.
    /// A file that cannot be read or is empty is a problem at `server.token_file`.
    pub fn load_token(&self) -> Result<Option<Secret>, Problem> {
        if let Some(t) = &self.token {
            return Ok(Some(t.clone()));
        }
        let Some(path) = &self.token_file else {
            return Ok(None);
        };
        let text = std::fs::read_to_string(path).map_err(|e| {
            Problem::new(
                "server.token_file",
                format!("cannot read {}: {e}", path.display()),
            )
        })?;
        let token = text.lines().next().unwrap_or("").trim();
        if token.is_empty() {
            return Err(Problem::new(
                "server.token_file",
                format!("{}: the token file is empty", path.display()),
            ));
        }
        Ok(Some(Secret::new(token)))
    }

    /// Every range and the token keys of `[server]` (the file itself is read at start).
    pub fn check(&self) -> Checked {
        if self.token.is_some() && self.token_file.is_some() {
            return Err(Problem::new(
                "server.token_file",
                "give either token or token_file, not both",
            ));
        }
        if self
            .token
            .as_ref()
            .is_some_and(|t| t.expose().trim().is_empty())
        {
            return Err(Problem::new("server.token", "expected a non-empty token"));
        }
        if let Some(bad) = self.allowed_hosts.iter().find(|h| {
            h.trim().is_empty() || h.contains(['/', ':', ' ']) || (h.contains('*') && *h != "*")
        }) {
            return Err(Problem::new(
                "server.allowed_hosts",
                format!("'{bad}': expected a host name without scheme or port (e.g. \"unit-7.site.example\"), or \"*\" for any"),
            ));
        }
        range(
            "server.max_connections",
            self.max_connections as f64,
            1.0,
            65536.0,
            " connections",
        )?;
        range(
            "server.max_connections_per_client",
            self.max_connections_per_client as f64,
            1.0,
            65536.0,
            " connections",
        )?;
        range(
            "server.reserve_connections",
            self.reserve_connections as f64,
            0.0,
            4096.0,
            " connections",
        )?;
        range(
            "server.crowded_idle_s",
            self.crowded_idle_s,
            0.05,
            3600.0,
            " s",
        )?;
        range(
            "server.max_ws_clients",
            self.max_ws_clients as f64,
            1.0,
            4096.0,
            " clients",
        )?;
        range(
            "server.request_timeout_s",
            self.request_timeout_s,
            0.1,
            3600.0,
            " s",
        )?;
        range(
            "server.header_read_timeout_s",
            self.header_read_timeout_s,
            0.1,
            3600.0,
            " s",
        )?;
        range(
            "server.send_buffer_bytes",
            f64::from(self.send_buffer_bytes),
            4096.0,
            16_777_216.0,
            " bytes",
        )?;
        range(
            "server.ws_max_behind_s",
            self.ws_max_behind_s,
            0.1,
            3600.0,
            " s",
        )?;
        range(
            "server.history_samples",
            self.history_samples as f64,
            100.0,
            10_000_000.0,
            " samples per target",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_file_is_read_and_its_problems_name_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("tok");
        std::fs::write(&f, "  from-file  \nignored\n").unwrap();
        let s = ServerSection {
            token_file: Some(f.clone()),
            ..Default::default()
        };
        assert_eq!(s.load_token().unwrap().unwrap().expose(), "from-file");
        assert!(ServerSection::default().load_token().unwrap().is_none());
        std::fs::write(&f, "\n").unwrap();
        let e = s.load_token().unwrap_err();
        assert_eq!(e.key, "server.token_file");
        assert!(e.message.contains("empty"), "{e}");
        let gone = ServerSection {
            token_file: Some(dir.path().join("missing")),
            ..Default::default()
        };
        assert_eq!(gone.load_token().unwrap_err().key, "server.token_file");
        let zero = ServerSection {
            max_connections: 0,
            ..Default::default()
        };
        assert_eq!(zero.check().unwrap_err().key, "server.max_connections");
    }

    #[test]
    fn allowed_hosts_are_bare_names_or_a_lone_star() {
        let with = |h: &[&str]| ServerSection {
            allowed_hosts: h.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        };
        assert!(with(&["unit-7.site.example", "*"]).check().is_ok());
        for bad in ["http://a", "a:8080", "", "*.example", "a b"] {
            let e = with(&[bad]).check().unwrap_err();
            assert_eq!(e.key, "server.allowed_hosts", "{bad}");
            assert!(e.message.contains("host name"), "{e}");
        }
        let idle = ServerSection {
            crowded_idle_s: 0.0,
            ..Default::default()
        };
        assert_eq!(idle.check().unwrap_err().key, "server.crowded_idle_s");
    }
}
