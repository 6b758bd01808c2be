//! The README's curl walk-through against a fresh server (the real binary, a temp SQLite file):
//! scripts/walkthrough.sh runs as written, and the README's shell block runs as written and
//! prints the sample outputs the README shows after each command.

use std::process::Command;

use serde_json::{Value, json};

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
/// server address is replaced) from a directory that has the repository's `data/`; every sample
/// output in the block (`#    -> {...}`) must be what its command printed: each member given
/// with a value is compared (numbers to the printed precision, arrays ending in `...` by their
/// first elements), members shown as `..` only have to be there.
#[test]
fn readme_curl_block_prints_its_sample_outputs() {
    let block = readme_sh_block("## Walk-through with curl");
    assert!(block.contains("B=http://127.0.0.1:8080"), "{block}");
    let samples = sample_outputs(&block);
    assert_eq!(samples.len(), 3, "measurements, plan, predict: {samples:?}");
    let mut run = run_readme_block(&block, "readme.db");
    let (printed, stdout) = (std::mem::take(&mut run.printed), run.stdout.clone());
    assert_eq!(
        printed.len(),
        4,
        "measurements, plan, predict, page:\n{stdout}"
    );
    let mut next = 0;
    for sample in &samples {
        let pattern = Pattern::parse(sample);
        let Pattern::Object(members) = &pattern else {
            panic!("a sample output is an object: {sample}")
        };
        let key = &members[0].0;
        let offset = printed[next..]
            .iter()
            .position(|v| v.get(key).is_some())
            .unwrap_or_else(|| panic!("no output after #{next} has `{key}`:\n{stdout}"));
        let actual = &printed[next + offset];
        next += offset + 1;
        if let Err(e) = pattern.check(actual, "") {
            panic!(
                "README sample output\n  {sample}\ndoes not match what was printed\n  {actual}\n{e}"
            );
        }
    }
    assert_eq!(printed[3]["measurements"][0]["seq"], 1, "{stdout}");
    let svg = std::fs::read_to_string(run.work.join("map.svg")).expect("map.svg saved");
    assert!(svg.starts_with("<svg"));
    assert!(run.server.terminate(), "graceful exit on SIGTERM");
}

/// The sample outputs of a shell block: each `#    -> ` comment with its continuation lines
/// (`#        ...`), joined.
fn sample_outputs(block: &str) -> Vec<String> {
    let mut samples: Vec<String> = Vec::new();
    let mut open = false;
    for line in block.lines() {
        if let Some(rest) = line.strip_prefix("#    -> ") {
            samples.push(rest.trim().to_string());
            open = true;
        } else if let (true, Some(rest)) = (open, line.strip_prefix("#        ")) {
            samples
                .last_mut()
                .expect("open sample")
                .push_str(rest.trim());
        } else {
            open = false;
        }
    }
    samples
}

#[test]
fn sample_output_patterns_compare_what_they_show() {
    let p =
        Pattern::parse(r#"{"a":1,"b":[[0,0],...],"c":2.40,"d":..,"e":["x"],"f":[{"g":true},...]}"#);
    let good = json!({"a": 1, "b": [[0, 0], [0, 1]], "c": 2.404, "d": null, "e": ["x"], "f": [{"g": true, "h": 0}]});
    p.check(&good, "").expect("matches");
    for (bad, what) in [
        (
            json!({"a": 2, "b": [[0, 0]], "c": 2.4, "d": 1, "e": ["x"], "f": [{"g": true}]}),
            "/a",
        ),
        (
            json!({"a": 1, "b": [[0, 1]], "c": 2.4, "d": 1, "e": ["x"], "f": [{"g": true}]}),
            "/b/0/1",
        ),
        (
            json!({"a": 1, "b": [[0, 0]], "c": 2.41, "d": 1, "e": ["x"], "f": [{"g": true}]}),
            "/c",
        ),
        (
            json!({"a": 1, "b": [[0, 0]], "c": 2.4, "e": ["x"], "f": [{"g": true}]}),
            "/d",
        ),
        (
            json!({"a": 1, "b": [[0, 0]], "c": 2.4, "d": 1, "e": ["x", "y"], "f": [{"g": true}]}),
            "/e",
        ),
        (
            json!({"a": 1, "b": [[0, 0]], "c": 2.4, "d": 1, "e": ["x"], "f": []}),
            "/f",
        ),
    ] {
        let e = p.check(&bad, "").expect_err(what);
        assert!(e.starts_with(what), "{what}: {e}");
    }
}

/// A README sample output: JSON in which `..` stands for any value and a trailing `...` in an
/// array for the elements not shown.
#[derive(Debug)]
enum Pattern {
    Any,
    /// A number with the count of decimals it was printed with.
    Number(f64, usize),
    Exact(Value),
    /// The elements shown; `true` when more may follow (`...`).
    Array(Vec<Pattern>, bool),
    Object(Vec<(String, Pattern)>),
}

impl Pattern {
    fn parse(text: &str) -> Pattern {
        let mut parser = PatternParser {
            s: text.as_bytes(),
            i: 0,
            last: 0,
        };
        let p = parser.value();
        parser.skip_ws();
        assert_eq!(parser.i, text.len(), "trailing text in the sample: {text}");
        p
    }

    /// Ok when `actual` shows what the pattern shows; else the JSON pointer of the first
    /// difference and what differs.
    fn check(&self, actual: &Value, at: &str) -> Result<(), String> {
        let fail = |what: String| Err(format!("{}: {what}", if at.is_empty() { "/" } else { at }));
        match self {
            Pattern::Any => Ok(()),
            Pattern::Number(n, decimals) => match actual.as_f64() {
                Some(a) if (a - n).abs() <= 0.5 * 10f64.powi(-(*decimals as i32)) + 1e-9 => Ok(()),
                _ => fail(format!(
                    "README shows {n} ({decimals} decimals), printed {actual}"
                )),
            },
            Pattern::Exact(v) if v == actual => Ok(()),
            Pattern::Exact(v) => fail(format!("README shows {v}, printed {actual}")),
            Pattern::Array(items, more) => {
                let Some(a) = actual.as_array() else {
                    return fail(format!("printed {actual}, not an array"));
                };
                if a.len() < items.len() || (!more && a.len() != items.len()) {
                    return fail(format!(
                        "README shows {} elements, printed {}",
                        items.len(),
                        a.len()
                    ));
                }
                for (k, (p, v)) in items.iter().zip(a).enumerate() {
                    p.check(v, &format!("{at}/{k}"))?;
                }
                Ok(())
            }
            Pattern::Object(members) => {
                for (key, p) in members {
                    match actual.get(key) {
                        Some(v) => p.check(v, &format!("{at}/{key}"))?,
                        None => return Err(format!("{at}/{key}: not printed")),
                    }
                }
                Ok(())
            }
        }
    }
}

/// Recursive descent over a sample output (ASCII JSON plus `..` and `...`).
struct PatternParser<'a> {
    s: &'a [u8],
    i: usize,
    /// Where the last scalar began (for the digits a number was printed with).
    last: usize,
}

impl PatternParser<'_> {
    fn skip_ws(&mut self) {
        while self.s.get(self.i).is_some_and(u8::is_ascii_whitespace) {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> u8 {
        self.skip_ws();
        *self
            .s
            .get(self.i)
            .unwrap_or_else(|| panic!("sample ends early: {}", self.text()))
    }

    fn text(&self) -> String {
        String::from_utf8_lossy(self.s).into_owned()
    }

    fn eat(&mut self, c: u8) {
        assert_eq!(
            self.peek(),
            c,
            "expected `{}` at {} in {}",
            c as char,
            self.i,
            self.text()
        );
        self.i += 1;
    }

    fn dots(&mut self) -> usize {
        let n = self.s[self.i..].iter().take_while(|&&c| c == b'.').count();
        self.i += n;
        n
    }

    /// A JSON string, number, boolean or null (serde_json reads it).
    fn scalar(&mut self) -> Value {
        self.skip_ws();
        self.last = self.i;
        let mut values =
            serde_json::Deserializer::from_slice(&self.s[self.i..]).into_iter::<Value>();
        let v = values
            .next()
            .and_then(Result::ok)
            .unwrap_or_else(|| panic!("no JSON value at {} in {}", self.i, self.text()));
        self.i += values.byte_offset();
        v
    }

    fn value(&mut self) -> Pattern {
        match self.peek() {
            b'.' => {
                assert_eq!(self.dots(), 2, "`..` stands for a value: {}", self.text());
                Pattern::Any
            }
            b'{' => {
                self.eat(b'{');
                let mut members = Vec::new();
                while self.peek() != b'}' {
                    let Value::String(key) = self.scalar() else {
                        panic!("object keys are strings: {}", self.text())
                    };
                    self.eat(b':');
                    members.push((key, self.value()));
                    if self.peek() == b',' {
                        self.eat(b',');
                    }
                }
                self.eat(b'}');
                Pattern::Object(members)
            }
            b'[' => {
                self.eat(b'[');
                let (mut items, mut more) = (Vec::new(), false);
                while self.peek() != b']' {
                    if self.s[self.i..].starts_with(b"...") {
                        self.dots();
                        more = true;
                    } else {
                        items.push(self.value());
                    }
                    if self.peek() == b',' {
                        self.eat(b',');
                    }
                }
                self.eat(b']');
                Pattern::Array(items, more)
            }
            _ => match self.scalar() {
                Value::Number(n) => {
                    let shown = String::from_utf8_lossy(&self.s[self.last..self.i]).into_owned();
                    let decimals = shown.split_once('.').map_or(0, |(_, d)| d.len());
                    Pattern::Number(n.as_f64().expect("finite"), decimals)
                }
                v => Pattern::Exact(v),
            },
        }
    }
}

/// The first ```sh block after the README heading `section`.
pub fn readme_sh_block(section: &str) -> String {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md"))
        .expect("README.md");
    let at = readme
        .find(section)
        .unwrap_or_else(|| panic!("README has no section {section:?}"));
    let start = readme[at..].find("```sh\n").expect("a sh block") + at + 6;
    let end = readme[start..].find("```").expect("the block ends") + start;
    readme[start..end].to_string()
}

/// A README block that ran ([`run_readme_block`]).
pub struct ReadmeRun {
    /// The JSON bodies it printed, one after another.
    pub printed: Vec<Value>,
    /// Its standard output.
    pub stdout: String,
    /// The directory it ran in (what it saved is there).
    pub work: std::path::PathBuf,
    /// The server it ran against, still running.
    pub server: ChildServer,
    _dir: tempfile::TempDir,
}

/// Runs a README shell block as written (only `B=http://127.0.0.1:8080` replaced by a fresh
/// server's address: the real binary on SQLite file `database` in a temp dir), from a directory
/// where `data/` is the repository's.
pub fn run_readme_block(block: &str, database: &str) -> ReadmeRun {
    let dir = tempfile::tempdir().unwrap();
    let server = ChildServer::spawn(dir.path().join(database).to_str().unwrap(), &[]);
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
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "README block failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: Vec<Value> = serde_json::Deserializer::from_str(&stdout)
        .into_iter::<Value>()
        .collect::<Result<_, _>>()
        .unwrap_or_else(|e| panic!("the block's output is not a JSON sequence ({e}):\n{stdout}"));
    ReadmeRun {
        printed,
        stdout,
        work,
        server,
        _dir: dir,
    }
}
