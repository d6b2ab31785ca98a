//! Errors as JSON bodies `{"error": "..."}` that say what the client did wrong and never
//! show internals (paths, backtraces, library messages).

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

/// What a handler can answer instead of its result.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{message}")]
    BadRequest { message: String },
    #[error("missing or wrong bearer token")]
    Unauthorized,
    #[error("{message}")]
    NotFound { message: String },
    #[error("method not allowed")]
    MethodNotAllowed,
    /// A valid token whose role does not allow the request.
    #[error("{message}")]
    Forbidden { message: String },
    #[error("request body of {length} bytes is over the limit of {limit} bytes")]
    PayloadTooLarge { length: u64, limit: usize },
    #[error("{message}")]
    Unavailable { message: String },
    /// DNS rebinding and the like (see `guard`).
    #[error("header Host: '{host}' is not a name of this server (IP addresses, localhost, this machine's hostname and [server] allowed_hosts are)")]
    MisdirectedHost { host: String },
    /// A WebSocket or write from another site's page (see `guard`).
    #[error("header Origin: '{origin}' is not this server's origin nor in [server] cors_origins")]
    ForeignOrigin { origin: String },
    /// Logged with its detail; the client only learns that something failed.
    #[error("internal error")]
    Internal { detail: String },
}

impl ApiError {
    pub(crate) fn bad_request(message: impl Into<String>) -> Self {
        ApiError::BadRequest {
            message: message.into(),
        }
    }

    pub(crate) fn not_found(what: impl Into<String>) -> Self {
        ApiError::NotFound {
            message: format!("{} not found", what.into()),
        }
    }

    pub(crate) fn unavailable(message: impl Into<String>) -> Self {
        ApiError::Unavailable {
            message: message.into(),
        }
    }

    fn status(&self) -> StatusCode {
        match self {
            ApiError::BadRequest { .. } => StatusCode::BAD_REQUEST,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::NotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::Forbidden { .. } => StatusCode::FORBIDDEN,
            ApiError::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Unavailable { .. } => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::MisdirectedHost { .. } => StatusCode::MISDIRECTED_REQUEST,
            ApiError::ForeignOrigin { .. } => StatusCode::FORBIDDEN,
            ApiError::Internal { .. } => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal { detail } = &self {
            tracing::error!(%detail, "API request failed");
        }
        let mut r = (
            self.status(),
            Json(serde_json::json!({ "error": self.to_string() })),
        )
            .into_response();
        if matches!(self, ApiError::Unauthorized) {
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        r
    }
}

pub(crate) async fn not_found() -> ApiError {
    ApiError::not_found("route")
}

pub(crate) async fn method_not_allowed() -> ApiError {
    ApiError::MethodNotAllowed
}
