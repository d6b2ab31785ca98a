//! `GET /`: the dashboard, one self-contained page (no CDN, no build step).

use axum::http::header;
use axum::response::IntoResponse;

/// The page, compiled in.
pub const DASHBOARD_HTML: &str = include_str!("dashboard.html");

pub(crate) async fn page() -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        DASHBOARD_HTML,
    )
}
