//! Optional bearer token on every endpoint but health. The token comes from the
//! `Authorization: Bearer` header or, for browsers that cannot set headers on a WebSocket or
//! a page load, the `token` query parameter. It is compared in constant time and never logged.
//!
//! Several named tokens may be configured (`[server] tokens`), each `read` or `admin`; the
//! single `token` / `token_file` is an admin named `token`. The matching token's holder goes
//! into the request's extensions as a [`Caller`] (the setup endpoints record it with every
//! change); a `read` token gets 403 on anything but GET, HEAD and OPTIONS.

use axum::extract::{Request, State};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::settings::Role;
use super::ApiState;

/// Who sent a request: the name of the token it presented (`token` for the single one,
/// `anonymous` when no token is configured) and its role.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Caller {
    pub name: String,
    pub role: Role,
}

/// The holder of the token `presented`, if any configured token matches. Every configured
/// token is compared (constant time each), so the time does not say which one matched.
fn holder(state: &ApiState, presented: &str) -> Option<Caller> {
    let mut found = None;
    for c in state.credentials().iter() {
        if constant_time_eq(presented.as_bytes(), c.secret.expose().as_bytes()) && found.is_none() {
            found = Some(Caller {
                name: c.name.clone(),
                role: c.role,
            });
        }
    }
    found
}

/// Paths open without a token (probes and load balancers).
const OPEN_PATHS: &[&str] = &["/api/v1/health"];

/// `a == b` in time that depends on the lengths only, never on where the bytes differ.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let n = a.len().max(b.len());
    let mut diff: u8 = 0;
    for i in 0..n {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= x ^ y;
    }
    // `&` (not `&&`): both checks always run.
    (std::hint::black_box(diff) == 0) & (a.len() == b.len())
}

/// The token a request presents, if any.
fn presented(req: &Request) -> Option<String> {
    if let Some(v) = req.headers().get(axum::http::header::AUTHORIZATION) {
        let v = v.to_str().ok()?;
        let (scheme, token) = v.split_once(' ')?;
        return scheme
            .eq_ignore_ascii_case("bearer")
            .then(|| token.trim().to_string());
    }
    let query = req.uri().query()?;
    query.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=')?;
        (k == "token").then(|| percent_decode(v))
    })
}

/// Decodes `%XX` and `+` of a query value (tokens are usually plain, but do not trip on it).
pub(crate) fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'+' => out.push(b' '),
            b'%' if i + 2 < b.len() => match (hex(b[i + 1]), hex(b[i + 2])) {
                (Some(h), Some(l)) => {
                    out.push(h << 4 | l);
                    i += 2;
                }
                _ => out.push(b'%'),
            },
            c => out.push(c),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

fn hex(c: u8) -> Option<u8> {
    (c as char).to_digit(16).map(|d| d as u8)
}

/// Whether `req` carries a configured token (false when none is configured).
pub(crate) fn authenticated(state: &ApiState, req: &Request) -> bool {
    presented(req).is_some_and(|t| holder(state, &t).is_some())
}

/// Whether `path` is open without a token.
pub(crate) fn open_path(path: &str) -> bool {
    OPEN_PATHS.contains(&path)
}

pub(crate) async fn require(
    State(state): State<ApiState>,
    mut req: Request,
    next: Next,
) -> Response {
    if state.credentials().is_empty() {
        req.extensions_mut().insert(Caller {
            name: "anonymous".into(),
            role: Role::Admin,
        });
        return next.run(req).await;
    }
    if OPEN_PATHS.contains(&req.uri().path()) {
        return next.run(req).await;
    }
    let Some(caller) = presented(&req).and_then(|t| holder(&state, &t)) else {
        return ApiError::Unauthorized.into_response();
    };
    let read = matches!(
        *req.method(),
        axum::http::Method::GET | axum::http::Method::HEAD | axum::http::Method::OPTIONS
    );
    if caller.role == Role::Read && !read {
        return ApiError::Forbidden {
            message: format!(
                "token '{}' has role read: changes need a token with role admin",
                caller.name
            ),
        }
        .into_response();
    }
    req.extensions_mut().insert(caller);
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_time_eq_is_equality() {
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(constant_time_eq(b"", b""));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"ab"));
        assert!(!constant_time_eq(b"ab", b"abc"));
        assert!(!constant_time_eq(b"abc\0", b"abc"));
        assert!(!constant_time_eq(b"", b"a"));
    }

    #[test]
    fn percent_decoding() {
        assert_eq!(percent_decode("a%2Bb+c"), "a+b c");
        assert_eq!(percent_decode("x%"), "x%");
        assert_eq!(percent_decode("x%4"), "x%4");
        assert_eq!(percent_decode("%zz"), "%zz");
    }
}
