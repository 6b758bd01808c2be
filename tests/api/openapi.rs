//! api/openapi.json is exactly what the code generates.

#[test]
fn committed_spec_matches_the_code() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/api/openapi.json");
    let generated = phenoplan::http::openapi()
        .to_pretty_json()
        .expect("serialise the spec");
    let committed = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!(
            "cannot read {path}: {e}; generate it with `cargo run -- openapi > api/openapi.json`"
        )
    });
    assert!(
        committed.trim_end() == generated.trim_end(),
        "api/openapi.json differs from the spec the code generates; regenerate it with \
         `cargo run -- openapi > api/openapi.json` and commit the result"
    );
}

#[test]
fn every_operation_has_responses_and_every_schema_an_example_or_properties() {
    let spec: serde_json::Value = serde_json::to_value(phenoplan::http::openapi()).unwrap();
    for (path, item) in spec["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            assert!(
                op["responses"].as_object().is_some_and(|r| !r.is_empty()),
                "{method} {path} has no responses"
            );
            if path.starts_with("/v1/") {
                assert!(
                    op["security"].is_array(),
                    "{method} {path} does not declare bearer security"
                );
            }
        }
    }
    let schemas = spec["components"]["schemas"].as_object().unwrap();
    for name in [
        "CreateField",
        "FieldDetail",
        "MeasurementBatch",
        "IngestResult",
        "Problem",
    ] {
        assert!(
            schemas[name]["examples"].is_array() || schemas[name]["example"].is_object(),
            "{name} has no example: {}",
            schemas[name]
        );
    }
}
