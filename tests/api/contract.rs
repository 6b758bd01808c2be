//! The OpenAPI contract, checked with real tools: every `$ref` resolves and
//! openapi-spec-validator accepts api/openapi.json; a Python client generated from it by
//! openapi-python-client (no warning allowed) drives the whole loop against a real server;
//! openapi-typescript and @hey-api/openapi-ts generate and `tsc --strict` passes
//! (scripts/ts-clients.sh). The tools come from scripts/pyenv.sh and scripts/ts-clients.sh,
//! which cache them under target/ and fail with a clear message when the package registry cannot
//! be reached. Also: the schemas' bounds are the server's default limits.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::helpers::ChildServer;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn spec() -> Value {
    serde_json::to_value(phenoplan::http::openapi()).expect("the spec serialises")
}

/// Runs `command`, killing it after `limit`; panics with its output when it fails.
fn run(mut command: Command, what: &str, limit: Duration) -> Output {
    let stdout = tempfile::tempfile().expect("temp file");
    let stderr = tempfile::tempfile().expect("temp file");
    let mut child = command
        .stdin(Stdio::null())
        .stdout(stdout.try_clone().expect("dup"))
        .stderr(stderr.try_clone().expect("dup"))
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait for the child") {
            break status;
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let read = |mut file: std::fs::File| {
        use std::io::{Read, Seek};
        let mut text = Vec::new();
        file.rewind().expect("rewind");
        file.read_to_end(&mut text).expect("read output");
        text
    };
    let output = Output {
        status,
        stdout: read(stdout),
        stderr: read(stderr),
    };
    assert!(
        output.status.success(),
        "{what} failed ({}):\n--- stdout\n{}\n--- stderr\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// The venv of scripts/pyenv.sh (made on first use; a few minutes at most).
fn pyenv() -> PathBuf {
    let mut command = Command::new("bash");
    command.arg(format!("{ROOT}/scripts/pyenv.sh"));
    let out = run(
        command,
        "scripts/pyenv.sh (it needs PyPI to install the pinned Python tools)",
        Duration::from_secs(600),
    );
    let path = String::from_utf8_lossy(&out.stdout).trim().to_string();
    PathBuf::from(path)
}

fn collect_refs<'a>(value: &'a Value, at: String, out: &mut Vec<(String, &'a str)>) {
    match value {
        Value::Object(map) => {
            for (key, child) in map {
                if key == "$ref"
                    && let Some(target) = child.as_str()
                {
                    out.push((at.clone(), target));
                } else {
                    collect_refs(child, format!("{at}/{key}"), out);
                }
            }
        }
        Value::Array(items) => {
            for (i, child) in items.iter().enumerate() {
                collect_refs(child, format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
}

#[test]
fn every_ref_resolves() {
    let spec = spec();
    let mut refs = Vec::new();
    collect_refs(&spec, String::new(), &mut refs);
    assert!(refs.len() > 20, "the spec uses components: {}", refs.len());
    for (at, target) in refs {
        let pointer = target
            .strip_prefix('#')
            .unwrap_or_else(|| panic!("{at}: $ref {target} is not local"));
        assert!(
            spec.pointer(pointer).is_some(),
            "{at}: $ref {target} names nothing in the document"
        );
    }
}

#[test]
fn openapi_spec_validator_accepts_the_document() {
    let venv = pyenv();
    let mut command = Command::new(venv.join("bin/openapi-spec-validator"));
    command.arg(format!("{ROOT}/api/openapi.json"));
    let out = run(command, "openapi-spec-validator", Duration::from_secs(120));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("OK"), "{stdout}");
}

#[test]
fn every_operation_documents_auth_errors_and_optional_security() {
    let spec = spec();
    for (path, item) in spec["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            let responses = op["responses"].as_object().unwrap();
            assert!(
                responses.contains_key("default"),
                "{method} {path}: no default"
            );
            if path.starts_with("/v1/") {
                assert!(responses.contains_key("401"), "{method} {path}: no 401");
                assert_eq!(
                    op["security"],
                    serde_json::json!([{"bearer": []}, {}]),
                    "{method} {path}"
                );
            }
            if op.get("requestBody").is_some() {
                for status in ["400", "413", "415", "422"] {
                    assert!(
                        responses.contains_key(status),
                        "{method} {path}: no {status}"
                    );
                }
            }
        }
    }
    for op in ["fit", "predict"] {
        let body = &spec["paths"][format!("/v1/fields/{{id}}/{op}")]["post"]["requestBody"];
        assert_eq!(body["required"], false, "{op}: {body}");
        let schema = &body["content"]["application/json"]["schema"];
        assert!(
            schema["$ref"].is_string(),
            "{op} body is one schema: {schema}"
        );
    }
}

#[test]
fn schema_bounds_are_the_server_defaults() {
    use phenoplan::http::config::*;
    let spec = spec();
    let schemas = &spec["components"]["schemas"];
    let plan = &schemas["PlanBody"]["properties"];
    assert_eq!(plan["p"]["maximum"], DEFAULT_MAX_P as u64);
    assert_eq!(plan["p"]["minimum"], 1);
    assert_eq!(plan["slack"]["maximum"], DEFAULT_MAX_SLACK as u64);
    assert_eq!(plan["slack"]["minimum"], 0);
    assert_eq!(plan["max_candidates"]["maximum"], DEFAULT_MAX_CANDIDATES);
    assert_eq!(plan["time_limit_ms"]["maximum"], DEFAULT_MAX_PLAN_TIME_MS);
    let create = &schemas["CreateField"]["properties"];
    assert_eq!(create["plots"]["maxItems"], DEFAULT_MAX_PLOTS as u64);
    // The GP's accepted ranges (create-field checks them, fit results stay inside them).
    let gp = &schemas["GpBody"]["properties"];
    let (low, high) = phenoplan::gp::OUTPUTSCALE_RANGE;
    assert_eq!(gp["outputscale"]["minimum"].as_f64(), Some(low));
    assert_eq!(gp["outputscale"]["maximum"].as_f64(), Some(high));
    let (low, high) = phenoplan::gp::LENGTHSCALE_RANGE;
    assert_eq!(gp["lengthscales"]["items"]["minimum"].as_f64(), Some(low));
    assert_eq!(gp["lengthscales"]["items"]["maximum"].as_f64(), Some(high));
    // A nugget is a number or one per trait, each a `NuggetValue`.
    assert_eq!(gp["nugget"]["$ref"], "#/components/schemas/NuggetBody");
    let nugget = &schemas["NuggetValue"];
    assert_eq!(nugget["minimum"].as_f64(), Some(0.0));
    assert_eq!(nugget["maximum"].as_f64(), Some(phenoplan::gp::MAX_NUGGET));
    let forms = &schemas["NuggetBody"]["oneOf"];
    assert_eq!(forms[0]["$ref"], "#/components/schemas/NuggetValue");
    assert_eq!(
        forms[1]["items"]["$ref"],
        "#/components/schemas/NuggetValue"
    );
    let batch = &schemas["MeasurementBatch"]["properties"];
    assert_eq!(batch["measurements"]["maxItems"], DEFAULT_MAX_BATCH as u64);
    let value = &schemas["MeasurementBody"]["properties"]["value"];
    assert_eq!(
        value["maximum"].as_f64(),
        Some(phenoplan::fusion::MAX_ABS_VALUE)
    );
    assert_eq!(
        phenoplan::http::SCHEMA_MAX_ABS,
        phenoplan::fusion::MAX_ABS_VALUE
    );
    let id = &schemas["MeasurementBody"]["properties"]["plot_id"];
    assert_eq!(id["maxLength"], phenoplan::fusion::MAX_ID_LEN as u64);
    let std = &schemas["MeasurementBody"]["properties"]["std"];
    assert_eq!(std["exclusiveMinimum"], 0.0);
    let params = spec["paths"]["/v1/fields/{id}/measurements"]["get"]["parameters"]
        .as_array()
        .unwrap();
    let limit = params.iter().find(|p| p["name"] == "limit").unwrap();
    assert_eq!(limit["schema"]["maximum"], DEFAULT_MAX_PAGE as u64);
    let pose = &schemas["PoseBody"]["properties"]["cell"];
    assert_eq!(
        (pose["minItems"].clone(), pose["maxItems"].clone()),
        (2.into(), 2.into())
    );
}

/// Generates the Python client into `dir` and returns the generator's output.
fn generate_python_client(venv: &Path, dir: &Path) -> String {
    let mut command = Command::new(venv.join("bin/openapi-python-client"));
    command
        .args(["generate", "--meta", "none", "--overwrite"])
        .arg("--path")
        .arg(format!("{ROOT}/api/openapi.json"))
        .arg("--config")
        .arg(format!(
            "{ROOT}/tests/api/clients/openapi-python-client.yaml"
        ))
        .arg("--output-path")
        .arg(dir.join("phenoplan_client"));
    let out = run(
        command,
        "openapi-python-client generate",
        Duration::from_secs(300),
    );
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn a_generated_python_client_drives_the_whole_loop() {
    let venv = pyenv();
    let work = tempfile::tempdir().expect("temp dir");
    let log = generate_python_client(&venv, work.path());
    assert!(
        !log.to_lowercase().contains("warning") && !log.to_lowercase().contains("error"),
        "openapi-python-client warned about the document:\n{log}"
    );
    let db = work.path().join("client.db");
    let token = "contract-test-token";
    let server = ChildServer::spawn(db.to_str().unwrap(), &["--auth-token", token]);
    let mut command = Command::new(venv.join("bin/python"));
    command
        .arg(format!("{ROOT}/tests/api/clients/drive_loop.py"))
        .arg(&server.base)
        .arg(token)
        .env("PYTHONPATH", work.path())
        .env("PYTHONDONTWRITEBYTECODE", "1");
    let out = run(
        command,
        "the generated client's loop",
        Duration::from_secs(300),
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("loop done"), "{stdout}");
    assert!(server.terminate(), "graceful exit on SIGTERM");
}

#[test]
fn typescript_clients_generate_and_type_check_strictly() {
    let mut command = Command::new("bash");
    command.arg(format!("{ROOT}/scripts/ts-clients.sh"));
    let out = run(
        command,
        "scripts/ts-clients.sh (it needs node 20 and the npm registry)",
        Duration::from_secs(600),
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("tsc --strict --noEmit passed"), "{stdout}");
}
