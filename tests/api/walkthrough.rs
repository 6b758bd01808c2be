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

/// The shell block of the README's "Walk-through with curl" section, run as written (only the
/// server address is replaced) from a directory that has the repository's `data/`.
#[test]
fn readme_curl_block_runs_as_written() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md"))
        .expect("README.md");
    let section = readme
        .find("## Walk-through with curl")
        .expect("README has a walk-through section");
    let start = readme[section..].find("```sh\n").expect("a sh block") + section + 6;
    let end = readme[start..].find("```").expect("the block ends") + start;
    let block = &readme[start..end];
    assert!(block.contains("B=http://127.0.0.1:8080"), "{block}");

    let dir = tempfile::tempdir().unwrap();
    let server = ChildServer::spawn(dir.path().join("readme.db").to_str().unwrap(), &[]);
    let work = dir.path().join("work");
    std::fs::create_dir(&work).unwrap();
    std::os::unix::fs::symlink(
        concat!(env!("CARGO_MANIFEST_DIR"), "/data"),
        work.join("data"),
    )
    .unwrap();
    let script = format!(
        "set -euo pipefail\n{}",
        block.replace("B=http://127.0.0.1:8080", &format!("B={}", server.base))
    );
    let out = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .current_dir(&work)
        .output()
        .expect("run the README block with bash");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "README block failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(r#"{"accepted":2,"duplicates":0,"version":1}"#),
        "{stdout}"
    );
    assert!(stdout.contains(r#""static_plots":["#), "{stdout}");
    assert!(stdout.contains(r#""mae":"#), "{stdout}");
    assert!(stdout.contains(r#""measurements":[{"seq":1"#), "{stdout}");
    let svg = std::fs::read_to_string(work.join("map.svg")).expect("map.svg saved");
    assert!(svg.starts_with("<svg"));
    assert!(server.terminate(), "graceful exit on SIGTERM");
}
