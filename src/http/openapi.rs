//! The OpenAPI document's frame (info, tags, the bearer security scheme). Paths and schemas
//! come from the handlers' `#[utoipa::path]` attributes through `utoipa_axum::routes!`, so the
//! router and the spec cannot disagree; `api/openapi.json` is the serialised result of
//! [`super::openapi`] (`phenoplan openapi > api/openapi.json`).

use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa::{Modify, OpenApi};

use super::error::Problem;

/// Name of the bearer security scheme referenced by every `/v1` path.
pub const BEARER: &str = "bearer";

#[derive(OpenApi)]
#[openapi(
    info(
        title = "phenoplan",
        description = "Adaptive, robot-driven crop phenotyping: one Gaussian-process model per field; \
robots post static and mobile readings and ask for the next most informative plots and the \
max-entropy path through the field's corridors.\n\n\
Errors are application/problem+json (RFC 9457) with `type`, `title`, `status`, `detail` and, for \
400/422, a JSON `pointer` to the bad member. A field without GP hyperparameters answers plan and \
predict with 409 (`urn:phenoplan:problem:not-fitted`) until `POST /v1/fields/{id}/fit` has run. \
When the server has a token, every /v1 route needs `Authorization: Bearer <token>`.",
        license(name = "MIT"),
    ),
    tags(
        (name = "fields", description = "Create, list, read and delete fields"),
        (name = "measurements", description = "Ingest and page through readings"),
        (name = "model", description = "Fit, plan, predict and the map"),
        (name = "operations", description = "Health, readiness and metrics"),
    ),
    components(schemas(Problem)),
    modifiers(&BearerScheme),
)]
pub struct ApiDoc;

struct BearerScheme;

impl Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            BEARER,
            SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
        );
    }
}
