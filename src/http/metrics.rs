//! Prometheus metrics, kept in process and rendered as text exposition format at `/metrics`.
//!
//! Counted here: requests by route template, method and status; request latency, plan and fit
//! durations (histograms); readings accepted and duplicates. The number of fields is read from
//! the store at scrape time, so several instances on one database report the same figure.
//! Routes are labelled by their template (`/v1/fields/{id}`), never by the raw path, and methods
//! by a fixed list, so the label set stays bounded. Connections are counted by the server loop;
//! the session cache and the heavy queue report through [`Sample`]s at scrape time.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;

/// Upper bounds (seconds) of the latency buckets.
const BUCKETS: [f64; 14] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];

#[derive(Clone, Debug, Default)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    sum: f64,
    count: u64,
}

impl Histogram {
    fn observe(&mut self, seconds: f64) {
        let seconds = if seconds.is_finite() {
            seconds.max(0.0)
        } else {
            0.0
        };
        for (bound, count) in BUCKETS.iter().zip(self.counts.iter_mut()) {
            if seconds <= *bound {
                *count += 1;
            }
        }
        self.sum += seconds;
        self.count += 1;
    }

    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        for (bound, count) in BUCKETS.iter().zip(self.counts.iter()) {
            let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"{bound}\"}} {count}");
        }
        let _ = writeln!(
            out,
            "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {}",
            self.count
        );
        let braces = if labels.is_empty() {
            String::new()
        } else {
            format!("{{{labels}}}")
        };
        let _ = writeln!(out, "{name}_sum{braces} {}", self.sum);
        let _ = writeln!(out, "{name}_count{braces} {}", self.count);
    }
}

/// All counters of one server process.
#[derive(Debug, Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, String, u16), u64>>,
    latency: Mutex<BTreeMap<String, Histogram>>,
    plan: Mutex<Histogram>,
    fit: Mutex<Histogram>,
    readings_accepted: AtomicU64,
    readings_duplicate: AtomicU64,
    plans_total: AtomicU64,
    fits_total: AtomicU64,
    connections_open: AtomicU64,
    connections_total: AtomicU64,
    connections_refused: AtomicU64,
    connections_timed_out: AtomicU64,
}

/// One sample of a gauge or counter kept elsewhere (the cache, the heavy queue), rendered with
/// the process's own counters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub name: &'static str,
    pub help: &'static str,
    /// `"gauge"` or `"counter"`.
    pub kind: &'static str,
    pub value: f64,
}

/// The HTTP methods counted under their own name; every other method is `other`.
const METHODS: [&str; 7] = ["GET", "POST", "PUT", "DELETE", "PATCH", "HEAD", "OPTIONS"];

/// The method label of a request: one of [`METHODS`] or `other`.
fn method_label(method: &axum::http::Method) -> &'static str {
    METHODS
        .iter()
        .find(|m| **m == method.as_str())
        .copied()
        .unwrap_or("other")
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic while holding a metrics lock leaves plain counters behind: keep counting.
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Metrics {
    pub fn record_request(&self, route: &str, method: &str, status: u16, elapsed: Duration) {
        *lock(&self.requests)
            .entry((route.to_string(), method.to_string(), status))
            .or_default() += 1;
        lock(&self.latency)
            .entry(route.to_string())
            .or_default()
            .observe(elapsed.as_secs_f64());
    }

    pub fn record_plan(&self, elapsed: Duration) {
        self.plans_total.fetch_add(1, Ordering::Relaxed);
        lock(&self.plan).observe(elapsed.as_secs_f64());
    }

    pub fn record_fit(&self, elapsed: Duration) {
        self.fits_total.fetch_add(1, Ordering::Relaxed);
        lock(&self.fit).observe(elapsed.as_secs_f64());
    }

    pub fn record_connection_opened(&self) {
        self.connections_open.fetch_add(1, Ordering::Relaxed);
        self.connections_total.fetch_add(1, Ordering::Relaxed);
    }

    pub fn record_connection_closed(&self) {
        self.connections_open.fetch_sub(1, Ordering::Relaxed);
    }

    pub fn record_connection_refused(&self) {
        self.connections_refused.fetch_add(1, Ordering::Relaxed);
    }

    pub fn record_connection_timed_out(&self) {
        self.connections_timed_out.fetch_add(1, Ordering::Relaxed);
    }

    pub fn record_readings(&self, accepted: usize, duplicates: usize) {
        self.readings_accepted
            .fetch_add(accepted as u64, Ordering::Relaxed);
        self.readings_duplicate
            .fetch_add(duplicates as u64, Ordering::Relaxed);
    }

    /// Prometheus text exposition; `fields` is the current number of fields (from the store),
    /// `samples` the figures kept outside this struct.
    pub fn render(&self, fields: Option<usize>, samples: &[Sample]) -> String {
        let mut out = String::new();
        out.push_str("# HELP phenoplan_http_requests_total HTTP requests by route template, method and status.\n");
        out.push_str("# TYPE phenoplan_http_requests_total counter\n");
        for ((route, method, status), count) in lock(&self.requests).iter() {
            let _ = writeln!(
                out,
                "phenoplan_http_requests_total{{route=\"{}\",method=\"{}\",status=\"{status}\"}} {count}",
                escape(route),
                escape(method)
            );
        }
        out.push_str("# HELP phenoplan_http_request_duration_seconds HTTP request latency by route template.\n");
        out.push_str("# TYPE phenoplan_http_request_duration_seconds histogram\n");
        for (route, h) in lock(&self.latency).iter() {
            h.render(
                &mut out,
                "phenoplan_http_request_duration_seconds",
                &format!("route=\"{}\"", escape(route)),
            );
        }
        out.push_str("# HELP phenoplan_plan_duration_seconds Time spent computing plans.\n");
        out.push_str("# TYPE phenoplan_plan_duration_seconds histogram\n");
        lock(&self.plan).render(&mut out, "phenoplan_plan_duration_seconds", "");
        out.push_str("# HELP phenoplan_fit_duration_seconds Time spent fitting hyperparameters.\n");
        out.push_str("# TYPE phenoplan_fit_duration_seconds histogram\n");
        lock(&self.fit).render(&mut out, "phenoplan_fit_duration_seconds", "");
        self.render_counters(&mut out);
        let _ = writeln!(
            out,
            "# HELP phenoplan_connections_open Client connections open now.\n\
             # TYPE phenoplan_connections_open gauge\nphenoplan_connections_open {}",
            self.connections_open.load(Ordering::Relaxed)
        );
        for s in samples {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {value}",
                name = s.name,
                help = s.help,
                kind = s.kind,
                value = s.value
            );
        }
        if let Some(fields) = fields {
            let _ = writeln!(
                out,
                "# HELP phenoplan_fields Fields in the store.\n# TYPE phenoplan_fields gauge\nphenoplan_fields {fields}"
            );
        }
        out
    }

    /// The process's counters, in exposition format.
    fn render_counters(&self, out: &mut String) {
        let counters = [
            (
                "phenoplan_readings_accepted_total",
                "Readings stored by this process.",
                &self.readings_accepted,
            ),
            (
                "phenoplan_readings_duplicate_total",
                "Readings skipped as already stored (same measurement_id).",
                &self.readings_duplicate,
            ),
            (
                "phenoplan_plans_total",
                "Plans computed by this process.",
                &self.plans_total,
            ),
            (
                "phenoplan_fits_total",
                "Hyperparameter fits run by this process.",
                &self.fits_total,
            ),
            (
                "phenoplan_connections_total",
                "Client connections accepted.",
                &self.connections_total,
            ),
            (
                "phenoplan_connections_refused_total",
                "Client connections refused (503) because --max-connections were open.",
                &self.connections_refused,
            ),
            (
                "phenoplan_connections_timed_out_total",
                "Client connections closed by the header-read or idle timeout.",
                &self.connections_timed_out,
            ),
        ];
        for (name, help, value) in counters {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {}",
                value.load(Ordering::Relaxed)
            );
        }
    }
}

fn escape(label: &str) -> String {
    label
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// Middleware: counts every request under its route template and method, both from closed sets
/// (`other` for unmatched routes and unknown methods), so no client can grow the label set.
pub async fn track(
    State(metrics): State<std::sync::Arc<Metrics>>,
    request: Request,
    next: Next,
) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "other".to_string());
    let method = method_label(request.method());
    let start = Instant::now();
    let response = next.run(request).await;
    metrics.record_request(&route, method, response.status().as_u16(), start.elapsed());
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_counters_and_cumulative_buckets() {
        let m = Metrics::default();
        m.record_request("/v1/fields/{id}", "GET", 200, Duration::from_millis(3));
        m.record_request("/v1/fields/{id}", "GET", 200, Duration::from_millis(30));
        m.record_request("/v1/fields/{id}", "GET", 404, Duration::from_millis(1));
        m.record_readings(100, 2);
        m.record_plan(Duration::from_millis(4));
        let text = m.render(
            Some(7),
            &[Sample {
                name: "phenoplan_session_cache_bytes",
                help: "h",
                kind: "gauge",
                value: 1024.0,
            }],
        );
        assert!(text.contains(
            "# TYPE phenoplan_session_cache_bytes gauge\nphenoplan_session_cache_bytes 1024\n"
        ));
        assert_eq!(method_label(&axum::http::Method::GET), "GET");
        assert_eq!(
            method_label(&axum::http::Method::from_bytes(b"BREW").unwrap()),
            "other"
        );
        assert!(text.contains("phenoplan_http_requests_total{route=\"/v1/fields/{id}\",method=\"GET\",status=\"200\"} 2"));
        assert!(text.contains("phenoplan_http_requests_total{route=\"/v1/fields/{id}\",method=\"GET\",status=\"404\"} 1"));
        assert!(text.contains("phenoplan_http_request_duration_seconds_bucket{route=\"/v1/fields/{id}\",le=\"0.005\"} 2"));
        assert!(text.contains("phenoplan_http_request_duration_seconds_bucket{route=\"/v1/fields/{id}\",le=\"+Inf\"} 3"));
        assert!(text.contains("phenoplan_readings_accepted_total 100"));
        assert!(text.contains("phenoplan_readings_duplicate_total 2"));
        assert!(text.contains("phenoplan_plan_duration_seconds_count 1"));
        assert!(text.contains("phenoplan_fields 7"));
    }
}
