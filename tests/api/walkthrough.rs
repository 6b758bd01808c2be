//! scripts/walkthrough.sh (the README's curl walk-through) runs as written against a fresh
//! server (the real binary, a temp SQLite file).

use std::process::Command;

use crate::helpers::ChildServer;

#[test]
fn readme_walkthrough_runs_against_a_fresh_server() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("walk.db");
    let server = ChildServer::spawn(db.to_str().unwrap(), &[]);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/walkthrough.sh");
    let out = Command::new("bash")
        .arg(script)
        .arg(&server.base)
        .env("TMPDIR", dir.path())
        .env_remove("PHENOPLAN_AUTH_TOKEN")
        .output()
        .expect("run bash scripts/walkthrough.sh");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "walkthrough failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    assert!(
        stdout.contains(r#""accepted":5,"duplicates":0"#),
        "{stdout}"
    );
    assert!(
        stdout.contains(r#""accepted":0,"duplicates":5"#),
        "{stdout}"
    );
    assert!(stdout.contains(r#""static_plots":["#), "{stdout}");
    assert!(
        stdout.contains(r#""predictions":[{"plot_id":"2-1""#),
        "{stdout}"
    );
    assert!(stdout.contains(r#""mae":"#), "{stdout}");
    assert!(stdout.contains("done: field"), "{stdout}");
    let svg = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(Result::ok)
        .find(|e| e.file_name().to_string_lossy().ends_with(".svg"))
        .expect("the map was saved");
    let svg = std::fs::read_to_string(svg.path()).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("<polyline"));
    assert!(server.terminate(), "graceful exit on SIGTERM");
}
