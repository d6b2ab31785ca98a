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
    /// 28 bytes each): 36000 is 20 min at 30 fps.
    pub history_samples: usize,
    /// Named tokens with a role, beside `token` / `token_file` (which stays, as an admin
    /// token named `token`): `[{ name = "crew", token_file = "...", role = "admin" }]`.
    /// `read` tokens see everything but may not change anything (403); the setup endpoints
    /// exist only when an admin token is configured (or for `dispwatch demo` on loopback).
    pub tokens: Vec<TokenEntry>,
}

/// What a token may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Every read endpoint, the stream and the dashboard.
    Read,
    /// Also the setup endpoints (suggest, trackability, `PUT /api/v1/targets`).
    Admin,
}

impl Role {
    /// The config spelling.
    pub fn name(self) -> &'static str {
        match self {
            Role::Read => "read",
            Role::Admin => "admin",
        }
    }
}

/// One `[server] tokens` entry.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokenEntry {
    /// Who holds it (logged and recorded with every change they make); letters, digits,
    /// `-`, `_` and `.`, 1 to 64 characters.
    pub name: String,
    /// File holding the token (first line, trimmed).
    pub token_file: PathBuf,
    /// `read` or `admin`.
    pub role: Role,
}

/// A token in effect: who holds it, the value, what it may do.
#[derive(Clone, Debug)]
pub struct Credential {
    pub name: String,
    pub secret: Secret,
    pub role: Role,
}

/// The first line of `path`, trimmed; a problem at `key` when unreadable or empty.
fn read_token_file(path: &std::path::Path, key: &str) -> Result<Secret, Problem> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Problem::new(key, format!("cannot read {}: {e}", path.display())))?;
    let token = text.lines().next().unwrap_or("").trim();
    if token.is_empty() {
        return Err(Problem::new(
            key,
            format!("{}: the token file is empty", path.display()),
        ));
    }
    Ok(Secret::new(token))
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
            tokens: Vec::new(),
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
        read_token_file(path, "server.token_file").map(Some)
    }

    /// Every token in effect: `token` / `token_file` as an admin named `token`, then each
    /// `tokens` entry (its file read now). Problems name the entry's key.
    pub fn load_credentials(&self) -> Result<Vec<Credential>, Problem> {
        let mut out = Vec::new();
        if let Some(secret) = self.load_token()? {
            out.push(Credential {
                name: "token".into(),
                secret,
                role: Role::Admin,
            });
        }
        for (i, t) in self.tokens.iter().enumerate() {
            let secret = read_token_file(&t.token_file, &format!("server.tokens[{i}].token_file"))?;
            if let Some(o) = out.iter().find(|o| o.secret == secret) {
                return Err(Problem::new(
                    format!("server.tokens[{i}].token_file"),
                    format!(
                        "holds the same token as '{}', expected a token of its own",
                        o.name
                    ),
                ));
            }
            out.push(Credential {
                name: t.name.clone(),
                secret,
                role: t.role,
            });
        }
        Ok(out)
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
        for (i, t) in self.tokens.iter().enumerate() {
            let bad_char = t
                .name
                .chars()
                .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')));
            if t.name.is_empty() || t.name.len() > 64 || bad_char.is_some() {
                return Err(Problem::new(
                    format!("server.tokens[{i}].name"),
                    format!(
                        "'{}': expected 1 to 64 letters, digits, '-', '_' or '.'",
                        t.name
                    ),
                ));
            }
            let taken = t.name == "token" && (self.token.is_some() || self.token_file.is_some());
            if taken || self.tokens[..i].iter().any(|o| o.name == t.name) {
                return Err(Problem::new(
                    format!("server.tokens[{i}].name"),
                    format!("name '{}' is used twice, expected unique names", t.name),
                ));
            }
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
    fn named_tokens_carry_their_role_and_their_problems_name_the_entry() {
        let dir = tempfile::tempdir().unwrap();
        let (a, r) = (dir.path().join("a"), dir.path().join("r"));
        std::fs::write(&a, "admin-secret\n").unwrap();
        std::fs::write(&r, "read-secret\n").unwrap();
        let entry = |name: &str, f: &std::path::Path, role| TokenEntry {
            name: name.into(),
            token_file: f.to_path_buf(),
            role,
        };
        let s = ServerSection {
            token: Some(Secret::new("main")),
            tokens: vec![
                entry("crew", &a, Role::Admin),
                entry("viewer", &r, Role::Read),
            ],
            ..Default::default()
        };
        assert!(s.check().is_ok());
        let c = s.load_credentials().unwrap();
        let got: Vec<_> = c
            .iter()
            .map(|c| (c.name.as_str(), c.role, c.secret.expose()))
            .collect();
        assert_eq!(
            got,
            [
                ("token", Role::Admin, "main"),
                ("crew", Role::Admin, "admin-secret"),
                ("viewer", Role::Read, "read-secret")
            ]
        );
        let twice = ServerSection {
            tokens: vec![entry("x", &a, Role::Admin), entry("x", &r, Role::Read)],
            ..Default::default()
        };
        assert_eq!(twice.check().unwrap_err().key, "server.tokens[1].name");
        let same = ServerSection {
            tokens: vec![entry("x", &a, Role::Admin), entry("y", &a, Role::Read)],
            ..Default::default()
        };
        assert_eq!(
            same.load_credentials().unwrap_err().key,
            "server.tokens[1].token_file"
        );
        let bad = ServerSection {
            tokens: vec![entry("a b", &a, Role::Admin)],
            ..Default::default()
        };
        assert_eq!(bad.check().unwrap_err().key, "server.tokens[0].name");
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
