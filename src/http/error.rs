//! The HTTP layer's one error type, rendered as `application/problem+json` (RFC 9457).
//!
//! Every handler returns `Result<_, ApiError>`; domain and store errors convert into it with
//! `From`, so no handler picks a status code by hand. Validation problems (400, 422) carry a
//! JSON pointer (RFC 6901) to the offending member of the request, e.g. `/measurements/3/value`.
//! Internal details (database messages, panics) are logged, never sent to the client.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// An RFC 9457 problem details object, as sent to clients.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "type": "urn:phenoplan:problem:validation",
    "title": "The request is not valid",
    "status": 422,
    "detail": "unknown plot id \"P-999\"",
    "pointer": "/measurements/3/plot_id"
}))]
pub struct Problem {
    /// A URI naming the kind of problem (`about:blank` when the status says it all).
    #[serde(rename = "type")]
    pub kind: String,
    /// Short, human-readable summary of the kind of problem.
    pub title: String,
    /// The HTTP status code.
    pub status: u16,
    /// What went wrong with this request, for a person.
    pub detail: String,
    /// JSON pointer to the member of the request body or query that is wrong (present only
    /// when one member is to blame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub pointer: Option<String>,
}

/// An error answered to a client as problem+json.
#[derive(Clone, Debug, PartialEq)]
pub struct ApiError {
    pub status: StatusCode,
    /// Short slug, turned into the `type` URI (`urn:phenoplan:problem:<slug>`).
    pub slug: &'static str,
    pub title: &'static str,
    pub detail: String,
    pub pointer: Option<String>,
    /// Seconds for a `Retry-After` header (503s and 507s that a client should retry).
    pub retry_after: Option<u32>,
}

impl ApiError {
    pub fn new(
        status: StatusCode,
        slug: &'static str,
        title: &'static str,
        detail: impl Into<String>,
    ) -> Self {
        Self {
            status,
            slug,
            title,
            detail: detail.into(),
            pointer: None,
            retry_after: None,
        }
    }

    /// Adds a `Retry-After: <seconds>` header.
    pub fn retry_after(mut self, seconds: u32) -> Self {
        self.retry_after = Some(seconds);
        self
    }

    /// Attach a JSON pointer to the bad member of the request.
    pub fn at(mut self, pointer: impl Into<String>) -> Self {
        self.pointer = Some(pointer.into());
        self
    }

    /// 422: the request is well-formed JSON but a value is not acceptable.
    pub fn validation(pointer: impl Into<String>, detail: impl Into<String>) -> Self {
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "validation",
            "The request is not valid",
            detail,
        )
        .at(pointer)
    }

    /// 400: the body is not JSON, or not the JSON shape this route expects.
    pub fn malformed(detail: impl Into<String>) -> Self {
        Self::new(
            StatusCode::BAD_REQUEST,
            "malformed-request",
            "The request body could not be read",
            detail,
        )
    }

    pub fn not_found(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not-found", "Not found", detail)
    }

    /// 409: the field is in a state that does not allow this request (e.g. not fitted yet).
    pub fn conflict(slug: &'static str, detail: impl Into<String>) -> Self {
        Self::new(
            StatusCode::CONFLICT,
            slug,
            "The field is not in a state that allows this",
            detail,
        )
    }

    pub fn unsupported_media_type(detail: impl Into<String>) -> Self {
        Self::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported-media-type",
            "Unsupported media type",
            detail,
        )
    }

    pub fn payload_too_large() -> Self {
        Self::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload-too-large",
            "The request body is too large",
            "the body exceeds the server's limit (see --max-body-bytes)",
        )
    }

    pub fn unauthorized(detail: impl Into<String>) -> Self {
        Self::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "Authentication required",
            detail,
        )
    }

    pub fn precondition_failed(detail: impl Into<String>) -> Self {
        Self::new(
            StatusCode::PRECONDITION_FAILED,
            "version-mismatch",
            "The field has changed",
            detail,
        )
    }

    /// 503: a dependency (the database) is not reachable; retry in a second.
    pub fn unavailable(detail: impl Into<String>) -> Self {
        Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "unavailable",
            "Service unavailable",
            detail,
        )
        .retry_after(1)
    }

    /// 503 `overloaded`: CPU-heavy work did not get its turn in time.
    pub fn overloaded(detail: impl Into<String>, retry_after: u32) -> Self {
        Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "The server is busy",
            detail,
        )
        .retry_after(retry_after)
    }

    /// 503 `shutting-down`: the server is stopping and takes no new work.
    pub fn shutting_down() -> Self {
        Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "shutting-down",
            "The server is shutting down",
            "the server is shutting down; retry against another instance or after the restart",
        )
        .retry_after(1)
    }

    /// 507 `storage-full`: the database's disk is full; nothing was stored.
    pub fn storage_full() -> Self {
        Self::new(
            StatusCode::INSUFFICIENT_STORAGE,
            "storage-full",
            "The database's storage is full",
            "the database's disk is full: nothing of this request was stored; retry once space is freed",
        )
        .retry_after(30)
    }

    /// 503 `read-only`: the database refuses writes.
    pub fn read_only() -> Self {
        Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "read-only",
            "The database is read-only",
            "the database refuses writes: nothing of this request was stored",
        )
        .retry_after(30)
    }

    /// 500: logs `detail` and answers without it.
    pub fn internal(detail: impl std::fmt::Display) -> Self {
        tracing::error!(error = %detail, "internal error");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "Internal server error",
            "the server failed to handle the request; the error has been logged",
        )
    }

    /// A problem that only restates the status (timeouts, 405, unknown routes, ...).
    pub fn from_status(status: StatusCode) -> Self {
        let (slug, title): (&'static str, &'static str) = match status {
            StatusCode::NOT_FOUND => ("not-found", "Not found"),
            StatusCode::METHOD_NOT_ALLOWED => ("method-not-allowed", "Method not allowed"),
            StatusCode::REQUEST_TIMEOUT => ("timeout", "The request took too long"),
            StatusCode::PAYLOAD_TOO_LARGE => ("payload-too-large", "The request body is too large"),
            StatusCode::UNSUPPORTED_MEDIA_TYPE => {
                ("unsupported-media-type", "Unsupported media type")
            }
            StatusCode::UNAUTHORIZED => ("unauthorized", "Authentication required"),
            StatusCode::SERVICE_UNAVAILABLE => ("unavailable", "Service unavailable"),
            s if s.is_server_error() => ("internal", "Internal server error"),
            _ => ("about:blank", "Request failed"),
        };
        let detail = match status {
            StatusCode::NOT_FOUND => "no such route".to_string(),
            StatusCode::REQUEST_TIMEOUT => {
                "the request exceeded the server's request timeout (see --request-timeout-ms)"
                    .to_string()
            }
            s => s.canonical_reason().unwrap_or("request failed").to_string(),
        };
        Self::new(status, slug, title, detail)
    }

    pub fn problem(&self) -> Problem {
        let kind = if self.slug == "about:blank" {
            self.slug.to_string()
        } else {
            format!("urn:phenoplan:problem:{}", self.slug)
        };
        Problem {
            kind,
            title: self.title.to_string(),
            status: self.status.as_u16(),
            detail: self.detail.clone(),
            pointer: self.pointer.clone(),
        }
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}: {}", self.status.as_u16(), self.slug, self.detail)
    }
}

impl std::error::Error for ApiError {}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::to_vec(&self.problem()).unwrap_or_else(|_| b"{}".to_vec());
        let mut response = (self.status, body).into_response();
        let headers = response.headers_mut();
        headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        if let Some(seconds) = self.retry_after {
            headers.insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        }
        if self.status == StatusCode::UNAUTHORIZED {
            headers.insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"phenoplan\""),
            );
        }
        response
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(err: crate::store::StoreError) -> Self {
        use crate::store::StoreError;
        match err {
            StoreError::NotFound { entity, id } => {
                ApiError::not_found(format!("no {entity} with id {id:?}"))
            }
            StoreError::Stale { latest } => ApiError::new(
                StatusCode::CONFLICT,
                "conflict",
                "Conflict",
                format!("plan {latest} was committed on the field meanwhile; plan again"),
            ),
            StoreError::PlanNotActive { id, status } => ApiError::new(
                StatusCode::CONFLICT,
                "plan-not-active",
                "The plan is not active",
                format!(
                    "plan {id} is {}: only an active plan can be finished",
                    status.as_str()
                ),
            ),
            StoreError::Conflict(detail) => {
                ApiError::new(StatusCode::CONFLICT, "conflict", "Conflict", detail)
            }
            StoreError::Invalid(detail) => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "validation",
                "The request is not valid",
                detail,
            ),
            StoreError::Unavailable(_) => {
                tracing::warn!(error = %err, "store unavailable");
                ApiError::unavailable("the database is not reachable; retry later")
            }
            StoreError::Full(_) => {
                tracing::error!(error = %err, "store full");
                ApiError::storage_full()
            }
            StoreError::ReadOnly(_) => {
                tracing::error!(error = %err, "store read-only");
                ApiError::read_only()
            }
            other => ApiError::internal(other),
        }
    }
}

/// 404 `no field with id ...`.
pub fn unknown_field(id: &str) -> ApiError {
    ApiError::not_found(format!("no field with id {id:?}"))
}

/// Builds a JSON pointer from path segments, escaping `~` and `/` (RFC 6901).
pub fn pointer<I, S>(segments: I) -> String
where
    I: IntoIterator<Item = S>,
    S: std::fmt::Display,
{
    let mut out = String::new();
    for segment in segments {
        out.push('/');
        out.push_str(&segment.to_string().replace('~', "~0").replace('/', "~1"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pointer_escapes_segments() {
        assert_eq!(
            pointer(["measurements", "3", "value"]),
            "/measurements/3/value"
        );
        assert_eq!(pointer(["a/b", "c~d"]), "/a~1b/c~0d");
        assert_eq!(pointer(Vec::<String>::new()), "");
    }

    #[test]
    fn problem_has_type_title_status_detail_pointer() {
        let p = ApiError::validation("/p", "p is 99 but only 3 plots are eligible").problem();
        assert_eq!(p.kind, "urn:phenoplan:problem:validation");
        assert_eq!(p.status, 422);
        assert_eq!(p.pointer.as_deref(), Some("/p"));
        let json = serde_json::to_value(&p).unwrap();
        assert_eq!(json["type"], "urn:phenoplan:problem:validation");
    }

    #[test]
    fn unauthorized_response_has_www_authenticate() {
        let r = ApiError::unauthorized("missing bearer token").into_response();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
        assert!(r.headers().contains_key(header::WWW_AUTHENTICATE));
        assert_eq!(r.headers()[header::CONTENT_TYPE], PROBLEM_JSON);
    }
}
