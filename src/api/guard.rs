//! Where a request may come from (issue #21, item 5): the `Host` it names and, for WebSocket
//! upgrades and any request that is not a read, the `Origin` of the page that sent it.
//!
//! A web page in the engineer's browser can open a WebSocket to a daemon on their laptop or
//! LAN (browsers do not apply CORS to WebSockets), and by DNS rebinding (a name of the
//! attacker's that resolves to 127.0.0.1) even read the REST API as "same origin". Both are
//! refused here, before authentication and CORS:
//!
//! - `Host` must be an IP literal (a rebinding needs a *name*), `localhost`, the machine's
//!   hostname (with or without `.local`), or a name in `[server] allowed_hosts`; `"*"` there
//!   turns the check off. Anything else gets 421 Misdirected Request naming the header. A
//!   request without `Host` (HTTP/1.0 tools) is not a browser's and passes.
//! - `Origin`, when present on a WebSocket upgrade or a method other than GET, HEAD and
//!   OPTIONS, must be the same origin as the request (`scheme://host[:port]` whose host and
//!   port equal the `Host` header), or listed in `[server] cors_origins` (or `*` there);
//!   otherwise 403 naming the header. Clients that are not browsers send no `Origin`.

use axum::extract::{Request, State};
use axum::http::{header, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::ApiState;

/// The names `Host` may carry besides IP literals and `[server] allowed_hosts`.
#[derive(Clone, Debug)]
pub(crate) struct HostNames {
    names: Vec<String>,
    any: bool,
}

impl HostNames {
    /// `localhost`, this machine's hostname (and `<hostname>.local`), and `configured`.
    pub(crate) fn new(configured: &[String]) -> Self {
        let mut names = vec!["localhost".to_string()];
        if let Ok(h) = std::fs::read_to_string("/proc/sys/kernel/hostname") {
            let h = h.trim().to_ascii_lowercase();
            if !h.is_empty() {
                names.push(format!("{h}.local"));
                names.push(h);
            }
        }
        names.extend(configured.iter().map(|n| n.trim().to_ascii_lowercase()));
        Self {
            any: configured.iter().any(|n| n.trim() == "*"),
            names,
        }
    }

    /// Whether `host` (the `Host` header's host part, without port) names this server.
    fn allows(&self, host: &str) -> bool {
        if self.any || host.parse::<std::net::IpAddr>().is_ok() {
            return true;
        }
        let host = host.trim_end_matches('.').to_ascii_lowercase();
        self.names.contains(&host)
    }
}

/// The host part of a `Host` value (`name`, `name:port`, `[v6]:port`, `v4:port`).
fn host_part(value: &str) -> &str {
    if let Some(rest) = value.strip_prefix('[') {
        return rest.split(']').next().unwrap_or(rest);
    }
    match value.rsplit_once(':') {
        Some((h, port)) if port.bytes().all(|b| b.is_ascii_digit()) => h,
        _ => value,
    }
}

/// `scheme://authority` of an `Origin`, the authority part (None for `null` or garbage).
fn origin_authority(origin: &str) -> Option<&str> {
    let (_, rest) = origin.split_once("://")?;
    Some(rest.split('/').next().unwrap_or(rest))
}

/// Default port of a scheme, to compare `http://h` with `Host: h:80`.
fn with_default_port(authority: &str, scheme_port: u16) -> String {
    let a = authority.to_ascii_lowercase();
    let has_port = if a.starts_with('[') {
        a.contains("]:")
    } else {
        a.contains(':')
    };
    if has_port {
        a
    } else {
        format!("{a}:{scheme_port}")
    }
}

fn same_origin(origin: &str, host: Option<&str>) -> bool {
    let (Some(auth), Some(host)) = (origin_authority(origin), host) else {
        return false;
    };
    let port = if origin.to_ascii_lowercase().starts_with("https://") {
        443
    } else {
        80
    };
    with_default_port(auth, port) == with_default_port(host, port)
}

/// The middleware (see the module doc).
pub(crate) async fn guard(State(state): State<ApiState>, req: Request, next: Next) -> Response {
    let host = match req.headers().get(header::HOST).map(|v| v.to_str()) {
        None => None,
        Some(Ok(h)) => Some(h.trim().to_string()),
        Some(Err(_)) => {
            return ApiError::MisdirectedHost {
                host: "(not text)".into(),
            }
            .into_response()
        }
    };
    if let Some(h) = &host {
        if !state.host_names().allows(host_part(h)) {
            return ApiError::MisdirectedHost {
                host: h.chars().take(100).collect(),
            }
            .into_response();
        }
    }
    let upgrade = req
        .headers()
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"));
    let read = matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if upgrade || !read {
        if let Some(o) = req.headers().get(header::ORIGIN) {
            let o = o.to_str().unwrap_or("(not text)");
            let cors = &state.server().cors_origins;
            let listed = cors.iter().any(|a| a == "*" || a.eq_ignore_ascii_case(o));
            if !listed && !same_origin(o, host.as_deref()) {
                return ApiError::ForeignOrigin {
                    origin: o.chars().take(100).collect(),
                }
                .into_response();
            }
        }
    }
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_ip_literals_and_names() {
        let n = HostNames::new(&["dispwatch.site.example".into()]);
        for ok in [
            "127.0.0.1:8080",
            "127.0.0.1",
            "[::1]:8080",
            "10.1.2.3",
            "localhost:8080",
            "LOCALHOST",
            "dispwatch.site.example:80",
            "dispwatch.site.example.",
        ] {
            assert!(n.allows(host_part(ok)), "{ok}");
        }
        for bad in [
            "evil.example",
            "evil.example:8080",
            "localhost.evil.example",
            "x",
        ] {
            assert!(!n.allows(host_part(bad)), "{bad}");
        }
        assert!(HostNames::new(&["*".into()]).allows("evil.example"));
    }

    #[test]
    fn same_origin_compares_host_and_port() {
        assert!(same_origin("http://127.0.0.1:8080", Some("127.0.0.1:8080")));
        assert!(same_origin("http://localhost", Some("localhost:80")));
        assert!(same_origin("https://h.example", Some("h.example:443")));
        assert!(!same_origin("http://evil.example", Some("127.0.0.1:8080")));
        assert!(!same_origin(
            "http://127.0.0.1:9999",
            Some("127.0.0.1:8080")
        ));
        assert!(!same_origin("null", Some("127.0.0.1:8080")));
        assert!(!same_origin("http://127.0.0.1:8080", None));
    }
}
