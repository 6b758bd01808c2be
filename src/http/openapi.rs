//! The OpenAPI document: its frame (info, tags, the bearer security scheme) and [`finish`], the
//! pass that adds what every operation shares. Paths and schemas come from the handlers'
//! `#[utoipa::path]` attributes through `utoipa_axum::routes!`, so the router and the spec
//! cannot disagree; `api/openapi.json` is the serialised result of [`super::openapi`]
//! (`phenoplan openapi > api/openapi.json`).
//!
//! [`finish`] makes the contract exact where the attributes cannot, and writes once what many
//! operations share: bearer security is optional (`[{bearer: []}, {}]`, auth is off by default)
//! and 401 is documented on every `/v1` operation; every operation on a field documents 404
//! (unknown field) unless it has its own; every operation taking `If-Match` documents 400 (not
//! JSON, or not a version) and 412; every operation with a body documents 400, 413, 415 and 422; every operation has a
//! `default` problem+json response for the statuses any request can meet (408, 500, 503, ...);
//! the fit and predict bodies are `required: false`; the 201 of create-field links to the
//! operations on the new field's id, and the 200 of plan to those on the new plan.

use utoipa::openapi::content::ContentBuilder;
use utoipa::openapi::link::LinkBuilder;
use utoipa::openapi::path::{Operation, ParameterIn};
use utoipa::openapi::response::{Response, ResponseBuilder};
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityRequirement, SecurityScheme};
use utoipa::openapi::{Ref, RefOr, Required};
use utoipa::{Modify, OpenApi};

use super::dto::{MapLayer, MapScale, PlanListStatus};
use super::error::{PROBLEM_JSON, Problem};

/// Name of the bearer security scheme referenced by every `/v1` path.
pub const BEARER: &str = "bearer";

/// Operations whose JSON body may be left out (or sent empty, or `null`).
const OPTIONAL_BODIES: [&str; 2] = ["fit", "predict"];

/// The operations on a field's id that create-field's 201 links to (operationId, link name).
const FIELD_LINKS: [(&str, &str); 10] = [
    ("get_field", "GetField"),
    ("list_plans", "ListPlans"),
    ("list_robots", "ListRobots"),
    ("delete_field", "DeleteField"),
    ("post_measurements", "PostMeasurements"),
    ("list_measurements", "ListMeasurements"),
    ("fit", "Fit"),
    ("plan", "Plan"),
    ("predict", "Predict"),
    ("map_svg", "MapSvg"),
];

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
Field, fit, plan and predict responses carry the field version as a strong `ETag` (`\"7\"`); \
plan and predict take it back in `If-Match` (412 when the field has moved on). \
When the server has a token, every /v1 route needs `Authorization: Bearer <token>` (401 otherwise). \
The bounds in the schemas are the server's defaults; an operator can lower or raise them \
(`phenoplan serve --help`), and a request beyond the configured limit is a 422.",
        license(name = "MIT"),
    ),
    tags(
        (name = "fields", description = "Create, list, read and delete fields"),
        (name = "measurements", description = "Ingest and page through readings"),
        (name = "model", description = "Fit, plan, predict and the map"),
        (name = "plans", description = "Robots' plans: their lifecycle and pending observations"),
        (name = "operations", description = "Health, readiness and metrics"),
    ),
    components(schemas(Problem, MapLayer, MapScale, PlanListStatus)),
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

/// Adds the shared responses, optional security, optional bodies and links (see the module doc)
/// to the document the routes produced.
pub fn finish(mut api: utoipa::openapi::OpenApi) -> utoipa::openapi::OpenApi {
    for (path, item) in api.paths.paths.iter_mut() {
        let operations = [
            &mut item.get,
            &mut item.put,
            &mut item.post,
            &mut item.delete,
            &mut item.patch,
        ];
        for operation in operations.into_iter().flatten() {
            finish_operation(operation, path);
        }
    }
    api
}

fn finish_operation(operation: &mut Operation, path: &str) {
    let id = operation.operation_id.clone().unwrap_or_default();
    if path.starts_with("/v1/fields/{id}") {
        add_problem(operation, "404", "Unknown field");
    }
    let if_match = operation.parameters.iter().flatten().any(|p| {
        matches!(p, RefOr::T(p) if p.name == "If-Match" && p.parameter_in == ParameterIn::Header)
    });
    if if_match {
        add_problem(operation, "400", "Not JSON, or If-Match is not a version");
        add_problem(operation, "412", "If-Match names another version");
    }
    if path.starts_with("/v1/") {
        operation.security = Some(vec![
            SecurityRequirement::new::<_, [&str; 0], &str>(BEARER, []),
            SecurityRequirement::default(),
        ]);
        add_problem(
            operation,
            "401",
            "The server has a token and the request has no valid `Authorization: Bearer <token>` \
             (urn:phenoplan:problem:unauthorized)",
        );
    }
    if let Some(RefOr::T(body)) = &mut operation.request_body {
        if OPTIONAL_BODIES.contains(&id.as_str()) {
            body.required = Some(Required::False);
        } else {
            body.required = Some(Required::True);
        }
        add_problem(operation, "400", "The body is not JSON");
        add_problem(
            operation,
            "413",
            "The body is larger than the server's --max-body-bytes",
        );
        add_problem(
            operation,
            "415",
            "A body without `Content-Type: application/json`",
        );
        add_problem(
            operation,
            "422",
            "The body is JSON of the wrong shape; `pointer` names the member",
        );
    }
    add_problem(
        operation,
        "default",
        "Any other error, as problem+json: 400 an unreadable path or query, 408 the request \
         took longer than the server's --request-timeout-ms, 500 an internal error, 503 the \
         database is not reachable",
    );
    if id == "plan" {
        link_plan(operation);
    }
    if id == "create_field"
        && let Some(RefOr::T(created)) = operation.responses.responses.get_mut("201")
    {
        for (operation_id, name) in FIELD_LINKS {
            let link = LinkBuilder::new()
                .operation_id(operation_id)
                .parameter("id", "$response.body#/id")
                .description(format!(
                    "`{operation_id}` on the new field: its `id` is the 201 body's `id`"
                ))
                .build();
            created.links.insert(name.to_string(), RefOr::T(link));
        }
    }
}

/// The operations on a new plan that plan's 200 links to (operationId, link name).
const PLAN_LINKS: [(&str, &str); 3] = [
    ("get_plan", "GetPlan"),
    ("finish_plan_done", "FinishPlan"),
    ("abandon_plan", "AbandonPlan"),
];

/// Links the 200 of `plan` to the operations on the plan it made (its field from the request
/// path, its id from the body).
fn link_plan(operation: &mut Operation) {
    let Some(RefOr::T(planned)) = operation.responses.responses.get_mut("200") else {
        return;
    };
    for (operation_id, name) in PLAN_LINKS {
        let link = LinkBuilder::new()
            .operation_id(operation_id)
            .parameter("id", "$request.path.id")
            .parameter("plan_id", "$response.body#/plan_id")
            .description(format!(
                "`{operation_id}` on the new plan: the field of the request, the 200 body's `plan_id`"
            ))
            .build();
        planned.links.insert(name.to_string(), RefOr::T(link));
    }
}

/// Documents `status` as a problem+json response unless the operation already does.
fn add_problem(operation: &mut Operation, status: &str, description: &str) {
    operation
        .responses
        .responses
        .entry(status.to_string())
        .or_insert_with(|| RefOr::T(problem_response(description)));
}

fn problem_response(description: &str) -> Response {
    ResponseBuilder::new()
        .description(description)
        .content(
            PROBLEM_JSON,
            ContentBuilder::new()
                .schema(Some(Ref::from_schema_name("Problem")))
                .build(),
        )
        .build()
}
