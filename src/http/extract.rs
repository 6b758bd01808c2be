//! Extractors and middleware that repeat across handlers: a JSON body and a query string whose
//! rejections are problem+json with a JSON pointer, and the bearer-token check for `/v1`.
//!
//! `ApiJson` insists on a JSON content type (415 otherwise), maps an oversized body to 413, a
//! body that is not JSON to 400, and JSON of the wrong shape (missing member, wrong type, number
//! out of f64 range) to 422 pointing at the member.
//!
//! [`ETag`] is the response header that carries a field version (`"7"`), the value a client
//! sends back in `If-Match`.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::{StatusCode, header, request::Parts};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::de::DeserializeOwned;
use subtle::ConstantTimeEq;

use super::dto::{PageQuery, PlansQuery, PredictBody};
use super::error::{ApiError, unknown_field};

/// A JSON request body, deserialised with a pointer to the first bad member on failure.
#[derive(Clone, Debug)]
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned + Send + 'static,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        require_json_content_type(req.headers())?;
        let bytes = read_body(req, state).await?;
        parse_object_off_workers(bytes).await.map(ApiJson)
    }
}

/// The whole request body: 413 when it exceeds the body limit, 400 when it cannot be read.
async fn read_body<S: Send + Sync>(req: Request, state: &S) -> Result<Bytes, ApiError> {
    Bytes::from_request(req, state).await.map_err(|rejection| {
        if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::payload_too_large()
        } else {
            ApiError::malformed(format!("could not read the body: {rejection}"))
        }
    })
}

/// Bodies above this many bytes are parsed on a blocking thread, not on an async worker.
const BLOCKING_PARSE_BYTES: usize = 64 * 1024;

/// [`parse_object`], on a blocking thread when the body is large (so a few megabyte-sized bodies
/// cannot stall the requests sharing the async workers).
async fn parse_object_off_workers<T: DeserializeOwned + Send + 'static>(
    bytes: Bytes,
) -> Result<T, ApiError> {
    if bytes.len() <= BLOCKING_PARSE_BYTES {
        return parse_object(&bytes);
    }
    tokio::task::spawn_blocking(move || parse_object(&bytes))
        .await
        .map_err(|e| ApiError::internal(format!("body parsing task failed: {e}")))?
}

/// Like [`ApiJson`] but an absent or empty body (no content type needed) yields `T::default()`:
/// the document marks these bodies `required: false`. A JSON `null` is not an object (422),
/// as the document says.
#[derive(Clone, Debug)]
pub struct OptionalJson<T>(pub T);

impl<S, T> FromRequest<S> for OptionalJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned + Default + Send + 'static,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let has_content_type = req.headers().contains_key(header::CONTENT_TYPE);
        let headers = req.headers().clone();
        let bytes = read_body(req, state).await?;
        if bytes.iter().all(u8::is_ascii_whitespace) {
            return Ok(OptionalJson(T::default()));
        }
        if has_content_type {
            require_json_content_type(&headers)?;
        } else {
            return Err(ApiError::unsupported_media_type(
                "a request body needs Content-Type: application/json",
            ));
        }
        parse_object_off_workers(bytes).await.map(OptionalJson)
    }
}

fn require_json_content_type(headers: &axum::http::HeaderMap) -> Result<(), ApiError> {
    let Some(value) = headers.get(header::CONTENT_TYPE) else {
        return Err(ApiError::unsupported_media_type(
            "expected Content-Type: application/json",
        ));
    };
    let essence = value
        .to_str()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    let is_json = essence == "application/json"
        || (essence.starts_with("application/") && essence.ends_with("+json"));
    if is_json {
        Ok(())
    } else {
        Err(ApiError::unsupported_media_type(format!(
            "expected Content-Type: application/json, got {essence:?}"
        )))
    }
}

/// Parses a request body, which must be a JSON object (serde would also read a struct from an
/// array of its members in order, which the document does not allow): 400 when it is not JSON,
/// 422 when it is JSON but not an object.
fn parse_object<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    if bytes.trim_ascii_start().first() != Some(&b'{') {
        parse_json::<serde::de::IgnoredAny>(bytes)?;
        return Err(ApiError::validation("", "the body must be a JSON object"));
    }
    parse_json(bytes)
}

/// Parses `bytes` as JSON into `T`; errors carry a JSON pointer to the failing member.
///
/// An integer member may be written with a zero fraction (`3.0`), as JSON Schema's `integer`
/// allows: when serde refuses such a number, the body is read again with every integral float
/// (below 2^53 in magnitude) written as an integer.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    match parse_once(bytes) {
        Ok(value) => Ok(value),
        Err((err, pointer)) if err.to_string().starts_with("invalid type: floating point") => {
            let Some(value) = serde_json::from_slice::<serde_json::Value>(bytes)
                .ok()
                .and_then(|mut value| integral_floats_as_integers(&mut value).then_some(value))
            else {
                return Err(json_error(err, pointer));
            };
            serde_path_to_error::deserialize(value).map_err(|again| {
                let pointer = path_pointer(again.path());
                json_error(again.into_inner(), pointer)
            })
        }
        Err((err, pointer)) => Err(json_error(err, pointer)),
    }
}

/// One strict pass of serde over `bytes`; the error comes with the pointer to its member.
fn parse_once<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, (serde_json::Error, String)> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|err| {
        let pointer = path_pointer(err.path());
        (err.into_inner(), pointer)
    })?;
    de.end().map_err(|err| (err, String::new()))?;
    Ok(value)
}

/// Rewrites every float of `value` with a zero fraction and magnitude below 2^53 as an integer;
/// returns whether it rewrote any.
fn integral_floats_as_integers(value: &mut serde_json::Value) -> bool {
    use serde_json::Value;
    const EXACT: f64 = 9_007_199_254_740_992.0; // 2^53
    match value {
        Value::Number(n) => match n.as_f64() {
            Some(f) if n.is_f64() && f.fract() == 0.0 && f.abs() < EXACT => {
                *value = Value::from(f as i64);
                true
            }
            _ => false,
        },
        Value::Array(items) => items
            .iter_mut()
            .fold(false, |any, item| integral_floats_as_integers(item) | any),
        Value::Object(members) => members
            .values_mut()
            .fold(false, |any, item| integral_floats_as_integers(item) | any),
        _ => false,
    }
}

fn json_error(err: serde_json::Error, pointer: String) -> ApiError {
    use serde_json::error::Category;
    let message = err.to_string();
    let shape_error =
        matches!(err.classify(), Category::Data) || message.starts_with("number out of range");
    if shape_error {
        let detail = if message.starts_with("number out of range") {
            format!("{message} (numbers must be finite f64 values)")
        } else {
            message
        };
        ApiError::validation(pointer, detail)
    } else {
        let e = ApiError::malformed(format!("the body is not valid JSON: {message}"));
        if pointer.is_empty() { e } else { e.at(pointer) }
    }
}

fn path_pointer(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let segments: Vec<String> = path
        .iter()
        .filter_map(|segment| match segment {
            Segment::Seq { index } => Some(index.to_string()),
            Segment::Map { key } => Some(key.clone()),
            Segment::Enum { variant } => Some(variant.clone()),
            Segment::Unknown => None,
        })
        .collect();
    super::error::pointer(segments)
}

/// The strong entity tag of a field version, `"<version>"`, sent as `ETag` by the field, fit,
/// plan and predict responses; `If-Match` accepts it back (and the bare version).
pub struct ETag(pub i64);

impl axum::response::IntoResponseParts for ETag {
    type Error = std::convert::Infallible;

    fn into_response_parts(
        self,
        mut res: axum::response::ResponseParts,
    ) -> Result<axum::response::ResponseParts, Self::Error> {
        // A quoted integer is always a valid header value.
        if let Ok(value) = axum::http::HeaderValue::from_str(&format!("\"{}\"", self.0)) {
            res.headers_mut().insert(header::ETAG, value);
        }
        Ok(res)
    }
}

/// The `If-Match` header of a plan or predict request, read as the field version it names.
///
/// Extracting never fails: the header is parsed by [`IfMatch::version`], inside the handler, so a
/// request with a bad body and a bad header reports the body first, as every handler does.
pub struct IfMatch(Option<axum::http::HeaderValue>);

impl<S: Send + Sync> FromRequestParts<S> for IfMatch {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        Ok(IfMatch(parts.headers.get(header::IF_MATCH).cloned()))
    }
}

impl IfMatch {
    /// The version the header names (`7`, `"7"` or `W/"7"`), if any (absent or `*`: none); 400
    /// `bad-if-match` otherwise.
    pub fn version(&self) -> Result<Option<i64>, ApiError> {
        let Some(value) = &self.0 else {
            return Ok(None);
        };
        let text = value.to_str().unwrap_or("").trim();
        if text == "*" {
            return Ok(None);
        }
        let text = text.strip_prefix("W/").unwrap_or(text).trim_matches('"');
        text.parse::<i64>().map(Some).map_err(|_| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                "bad-if-match",
                "Bad If-Match header",
                format!("If-Match must be a field version number, got {text:?}"),
            )
        })
    }
}

/// A query string deserialised with problem+json rejections (422 with a pointer to the parameter).
#[derive(Clone, Debug)]
pub struct ApiQuery<T>(pub T);

impl<S, T> FromRequestParts<S> for ApiQuery<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        let query = parts.uri.query().unwrap_or("");
        let de = serde_urlencoded::Deserializer::new(form_urlencoded::parse(query.as_bytes()));
        serde_path_to_error::deserialize(de)
            .map(ApiQuery)
            .map_err(|err| {
                let pointer = path_pointer(err.path());
                ApiError::validation(pointer, format!("bad query string: {}", err.into_inner()))
            })
    }
}

/// The configured bearer token (None: authentication off).
#[derive(Clone, Debug, Default)]
pub struct AuthToken(pub Option<Arc<str>>);

/// Middleware for `/v1`: with a token configured, requires `Authorization: Bearer <token>`,
/// compared in constant time; 401 problem+json with `WWW-Authenticate` otherwise.
pub async fn require_bearer(
    axum::extract::State(token): axum::extract::State<AuthToken>,
    request: Request,
    next: Next,
) -> Response {
    let Some(expected) = token.0.as_deref() else {
        return next.run(request).await;
    };
    let presented = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| {
            let (scheme, rest) = v.split_once(' ')?;
            scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim())
        });
    match presented {
        None => ApiError::unauthorized("this route needs an Authorization: Bearer <token> header")
            .into_response(),
        Some(given) if bool::from(given.as_bytes().ct_eq(expected.as_bytes())) => {
            next.run(request).await
        }
        Some(_) => ApiError::unauthorized("the bearer token is not valid").into_response(),
    }
}

/// A listing's page size and position: `limit` (default `default`, at most `max`; 422 at
/// `/limit` outside 1..=max) and the `cursor` a previous page returned (none or empty: from the
/// start; anything else this server did not issue: 422 at `/cursor`).
pub fn page_bounds(
    query: &impl PageParams,
    default: usize,
    max: usize,
) -> Result<PageBounds, ApiError> {
    let (limit, cursor) = (query.limit(), query.cursor());
    let limit = limit.unwrap_or(default.min(max));
    if limit == 0 || limit > max {
        return Err(ApiError::validation(
            "/limit",
            format!("limit must be between 1 and {max}, got {limit}"),
        ));
    }
    let after = match cursor {
        None | Some("") => 0,
        Some(c) => c.parse::<i64>().ok().filter(|s| *s >= 0).ok_or_else(|| {
            ApiError::validation(
                "/cursor",
                format!("cursor {c:?} is not one this server issued"),
            )
        })?,
    };
    Ok(PageBounds { limit, after })
}

/// The paging members of a listing's query string.
pub trait PageParams {
    /// The page size asked for.
    fn limit(&self) -> Option<usize>;
    /// The `next` of the previous page.
    fn cursor(&self) -> Option<&str>;
}

impl PageParams for PageQuery {
    fn limit(&self) -> Option<usize> {
        self.limit
    }
    fn cursor(&self) -> Option<&str> {
        self.cursor.as_deref()
    }
}

impl PageParams for PredictBody {
    fn limit(&self) -> Option<usize> {
        self.limit
    }
    fn cursor(&self) -> Option<&str> {
        self.cursor.as_deref()
    }
}

impl PageParams for PlansQuery {
    fn limit(&self) -> Option<usize> {
        self.limit
    }
    fn cursor(&self) -> Option<&str> {
        self.cursor.as_deref()
    }
}

/// One page of a listing ([`page_bounds`]): at most `limit` rows after position `after`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PageBounds {
    /// Rows on the page.
    pub limit: usize,
    /// The position the page starts after (0: from the start).
    pub after: i64,
}

impl PageBounds {
    /// How many rows to fetch: one more than the page holds, to learn whether another follows.
    pub fn fetch(&self) -> i64 {
        self.limit as i64 + 1
    }

    /// The page of `rows` (fetched with [`PageBounds::fetch`]) and the `next` cursor: the
    /// position of its last row when more follow, else `None`.
    pub fn split<T>(
        &self,
        mut rows: Vec<T>,
        position: impl Fn(&T) -> i64,
    ) -> (Vec<T>, Option<String>) {
        let more = rows.len() > self.limit;
        rows.truncate(self.limit);
        let next = more
            .then(|| rows.last().map(|r| position(r).to_string()))
            .flatten();
        (rows, next)
    }
}

/// 404 for a field id from a path that holds a control character: no field has one (ids are
/// generated), and PostgreSQL could not even compare it.
pub fn check_field_id(id: &str) -> Result<(), ApiError> {
    if crate::fusion::has_control(id) {
        return Err(unknown_field(id));
    }
    Ok(())
}

/// 422 at `pointer` unless `robot` is 1 to [`crate::store::MAX_ROBOT_ID_LEN`] characters without control
/// characters.
pub fn check_robot_id(robot: &str, pointer: &str) -> Result<(), ApiError> {
    if crate::fusion::is_label(robot) && robot.chars().count() <= crate::store::MAX_ROBOT_ID_LEN {
        return Ok(());
    }
    Err(ApiError::validation(
        pointer,
        format!(
            "robot_id must be 1 to {} characters without control characters, got {}",
            crate::store::MAX_ROBOT_ID_LEN,
            robot.chars().count()
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Batch {
        measurements: Vec<Item>,
    }
    #[derive(Debug, Deserialize)]
    #[allow(dead_code)]
    struct Item {
        plot_id: String,
        value: f64,
    }

    #[test]
    fn wrong_type_points_at_member() {
        let body = br#"{"measurements":[{"plot_id":"a","value":1},{"plot_id":"b","value":"x"}]}"#;
        let err = parse_json::<Batch>(body).unwrap_err();
        assert_eq!(err.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(err.pointer.as_deref(), Some("/measurements/1/value"));
    }

    #[test]
    fn huge_number_is_422_at_member() {
        let body = br#"{"measurements":[{"plot_id":"a","value":1e400}]}"#;
        let err = parse_json::<Batch>(body).unwrap_err();
        assert_eq!(err.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(err.pointer.as_deref(), Some("/measurements/0/value"));
    }

    #[test]
    fn syntax_error_is_400() {
        let err = parse_json::<Batch>(br#"{"measurements": [}"#).unwrap_err();
        assert_eq!(err.status, StatusCode::BAD_REQUEST);
        let err = parse_json::<Batch>(br#"{"measurements": []} trailing"#).unwrap_err();
        assert_eq!(err.status, StatusCode::BAD_REQUEST);
    }

    #[test]
    fn a_body_must_be_an_object() {
        let err = parse_object::<Item>(br#"["a", 1]"#).unwrap_err();
        assert_eq!(err.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(err.pointer.as_deref(), Some(""));
        let err = parse_object::<Item>(b"[}").unwrap_err();
        assert_eq!(err.status, StatusCode::BAD_REQUEST);
        let item = parse_object::<Item>(br#" {"plot_id": "a", "value": 1}"#).unwrap();
        assert_eq!(item.value, 1.0);
    }

    #[derive(Debug, Deserialize)]
    struct Counts {
        restarts: usize,
        seed: Option<u64>,
        value: f64,
    }

    #[test]
    fn integers_may_have_a_zero_fraction() {
        let c = parse_json::<Counts>(br#"{"restarts": 3.0, "seed": 7e3, "value": 2.0}"#).unwrap();
        assert_eq!((c.restarts, c.seed, c.value), (3, Some(7000), 2.0));
        let err = parse_json::<Counts>(br#"{"restarts": 3.5, "value": 1}"#).unwrap_err();
        assert_eq!(err.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(err.pointer.as_deref(), Some("/restarts"));
        let err = parse_json::<Counts>(br#"{"restarts": -2.0, "value": 1}"#).unwrap_err();
        assert_eq!(err.pointer.as_deref(), Some("/restarts"));
    }

    #[test]
    fn missing_member_is_422() {
        let err = parse_json::<Batch>(br#"{"measurements":[{"value":2}]}"#).unwrap_err();
        assert_eq!(err.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert!(err.detail.contains("plot_id"), "{}", err.detail);
        assert_eq!(err.pointer.as_deref(), Some("/measurements/0"));
    }
}
