//! Server configuration: the `serve` command line (clap, every flag also an env var) and the
//! request limits the handlers enforce.
//!
//! `Limits::default()` equals the command-line defaults, so tests and embedders get the same
//! server as `phenoplan serve`. The listen/auth rule lives here too: a non-loopback address
//! without a token is refused unless `--allow-unauthenticated` is given.

use std::net::SocketAddr;
use std::time::Duration;

use clap::{Args, ValueEnum};

/// Default of `--max-body-bytes`.
pub const DEFAULT_MAX_BODY_BYTES: usize = 32 * 1024 * 1024;
/// Default of `--max-plots`.
pub const DEFAULT_MAX_PLOTS: usize = 100_000;
/// Default of `--max-batch`.
pub const DEFAULT_MAX_BATCH: usize = 10_000;
/// Default of `--max-p`.
pub const DEFAULT_MAX_P: usize = 64;
/// Default of `--max-slack`.
pub const DEFAULT_MAX_SLACK: usize = 30;
/// Default of `--max-candidates`.
pub const DEFAULT_MAX_CANDIDATES: u64 = 50_000_000;
/// Default of `--default-candidates`.
pub const DEFAULT_PLAN_CANDIDATES: u64 = 1_000_000;
/// Default of `--max-plan-time-ms`.
pub const DEFAULT_MAX_PLAN_TIME_MS: u64 = 30_000;
/// Default of `--default-plan-time-ms`.
pub const DEFAULT_PLAN_TIME_MS: u64 = 5_000;
/// Default of `--request-timeout-ms`.
pub const DEFAULT_REQUEST_TIMEOUT_MS: u64 = 60_000;
/// Default of `--max-page`.
pub const DEFAULT_MAX_PAGE: usize = 10_000;
/// Default of `--cache-bytes`.
pub const DEFAULT_CACHE_BYTES: u64 = 1 << 30;
/// Default of `--heavy-queue-timeout-ms`.
pub const DEFAULT_HEAVY_QUEUE_TIMEOUT_MS: u64 = 5_000;
/// Default of `--header-read-timeout-ms`.
pub const DEFAULT_HEADER_READ_TIMEOUT_MS: u64 = 10_000;
/// Default of `--idle-timeout-ms`.
pub const DEFAULT_IDLE_TIMEOUT_MS: u64 = 60_000;
/// Leaves room under the usual soft limit of 1024 open files (database pool, listener, logs).
pub const DEFAULT_MAX_CONNECTIONS: usize = 512;
/// Default of `--shutdown-timeout-ms`.
pub const DEFAULT_SHUTDOWN_TIMEOUT_MS: u64 = 10_000;
/// Upper bound of `--max-connections` (the drain at shutdown counts them in a `u32`).
pub const MAX_MAX_CONNECTIONS: usize = 1_000_000;
/// Default of `--max-cells`.
pub const DEFAULT_MAX_CELLS: usize = crate::field::MAX_CELLS;
/// Default of `--max-distance`.
pub const DEFAULT_MAX_DISTANCE: usize = 2_000;
/// Default of `--max-fit-observations`.
pub const DEFAULT_MAX_FIT_OBSERVATIONS: usize = 5_000;
/// Default of `--max-plan-ttl-s` (a day).
pub const DEFAULT_MAX_PLAN_TTL_S: u64 = 86_400;
/// ttl_s of a plan that does not give one (an hour, or `--max-plan-ttl-s` when lower).
pub const DEFAULT_PLAN_TTL_S: u64 = 3_600;
/// Default of `--max-request-bytes`.
pub const DEFAULT_MAX_REQUEST_BYTES: u64 = 2 * 1024 * 1024 * 1024;

/// Limits on what one request may ask for. Each has a flag and an env var.
#[derive(Args, Clone, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted request body, in bytes (413 above).
    #[arg(long, env = "PHENOPLAN_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    /// Most plots one field may have.
    #[arg(long, env = "PHENOPLAN_MAX_PLOTS", default_value_t = DEFAULT_MAX_PLOTS)]
    pub max_plots: usize,
    /// Most readings in one POST .../measurements batch.
    #[arg(long, env = "PHENOPLAN_MAX_BATCH", default_value_t = DEFAULT_MAX_BATCH)]
    pub max_batch: usize,
    /// Largest p (static plots per plan).
    #[arg(long, env = "PHENOPLAN_MAX_P", default_value_t = DEFAULT_MAX_P)]
    pub max_p: usize,
    /// Largest slack xi (extra path length over the shortest) a plan may ask for.
    #[arg(long, env = "PHENOPLAN_MAX_SLACK", default_value_t = DEFAULT_MAX_SLACK)]
    pub max_slack: usize,
    /// Largest max_candidates a plan may ask for.
    #[arg(long, env = "PHENOPLAN_MAX_CANDIDATES", default_value_t = DEFAULT_MAX_CANDIDATES)]
    pub max_candidates: u64,
    /// max_candidates of a plan that does not give one.
    #[arg(long, env = "PHENOPLAN_PLAN_CANDIDATES", default_value_t = DEFAULT_PLAN_CANDIDATES)]
    pub default_candidates: u64,
    /// Largest time_limit_ms a plan may ask for.
    #[arg(long, env = "PHENOPLAN_MAX_PLAN_TIME_MS", default_value_t = DEFAULT_MAX_PLAN_TIME_MS)]
    pub max_plan_time_ms: u64,
    /// time_limit_ms of a plan that does not give one.
    #[arg(long, env = "PHENOPLAN_PLAN_TIME_MS", default_value_t = DEFAULT_PLAN_TIME_MS)]
    pub default_plan_time_ms: u64,
    /// Whole-request timeout (408 after it).
    #[arg(long, env = "PHENOPLAN_REQUEST_TIMEOUT_MS", default_value_t = DEFAULT_REQUEST_TIMEOUT_MS)]
    pub request_timeout_ms: u64,
    /// Largest page of GET .../measurements.
    #[arg(long, env = "PHENOPLAN_MAX_PAGE", default_value_t = DEFAULT_MAX_PAGE)]
    pub max_page: usize,
    /// Estimated bytes of live field sessions kept in memory (least recently used evicted first;
    /// an evicted field is rebuilt from the store on its next use).
    #[arg(long, env = "PHENOPLAN_CACHE_BYTES", default_value_t = DEFAULT_CACHE_BYTES)]
    pub cache_bytes: u64,
    /// CPU-heavy requests (fit, plan, large predict or map, session rebuild) running at once
    /// (default: the number of CPU cores).
    #[arg(long, env = "PHENOPLAN_MAX_CONCURRENT_HEAVY")]
    pub max_concurrent_heavy: Option<usize>,
    /// How long a heavy request waits for its turn before a 503 with Retry-After.
    #[arg(long, env = "PHENOPLAN_HEAVY_QUEUE_TIMEOUT_MS", default_value_t = DEFAULT_HEAVY_QUEUE_TIMEOUT_MS)]
    pub heavy_queue_timeout_ms: u64,
    /// A connection must deliver a complete request head within this time of opening, or of
    /// the first byte of the head on a kept-alive connection; else it is closed.
    #[arg(long, env = "PHENOPLAN_HEADER_READ_TIMEOUT_MS", default_value_t = DEFAULT_HEADER_READ_TIMEOUT_MS)]
    pub header_read_timeout_ms: u64,
    /// A kept-alive connection with no request and no traffic for this long is closed.
    #[arg(long, env = "PHENOPLAN_IDLE_TIMEOUT_MS", default_value_t = DEFAULT_IDLE_TIMEOUT_MS)]
    pub idle_timeout_ms: u64,
    /// Open client connections at most; one more is answered 503 and closed.
    #[arg(long, env = "PHENOPLAN_MAX_CONNECTIONS", default_value_t = DEFAULT_MAX_CONNECTIONS)]
    pub max_connections: usize,
    /// Graceful shutdown (SIGTERM, Ctrl-C) waits at most this long for in-flight requests
    /// (heavy work is cancelled halfway through it), then the process exits.
    #[arg(long, env = "PHENOPLAN_SHUTDOWN_TIMEOUT_MS", default_value_t = DEFAULT_SHUTDOWN_TIMEOUT_MS)]
    pub shutdown_timeout_ms: u64,
    /// Most grid cells one field's layout may have (at most 4,194,304).
    #[arg(long, env = "PHENOPLAN_MAX_CELLS", default_value_t = DEFAULT_MAX_CELLS,
        value_parser = parse_max_cells)]
    pub max_cells: usize,
    /// Largest `distance` (moves) of a naive_static / naive_mobile plan.
    #[arg(long, env = "PHENOPLAN_MAX_DISTANCE", default_value_t = DEFAULT_MAX_DISTANCE)]
    pub max_distance: usize,
    /// Most fused observations (plots with readings) an exact fit may use (422 above; the
    /// Vecchia fit of an approximated field is bounded by its memory estimate instead).
    #[arg(long, env = "PHENOPLAN_MAX_FIT_OBSERVATIONS", default_value_t = DEFAULT_MAX_FIT_OBSERVATIONS)]
    pub max_fit_observations: usize,
    /// Largest working memory one fit, plan or predict may need, estimated before it starts
    /// (422 above).
    #[arg(long, env = "PHENOPLAN_MAX_REQUEST_BYTES", default_value_t = DEFAULT_MAX_REQUEST_BYTES)]
    pub max_request_bytes: u64,
    /// Largest ttl_s a plan may ask for: how long a robot's plan stays active (conditioning
    /// and constraining the other robots' plans) when nothing is heard from it.
    #[arg(long, env = "PHENOPLAN_MAX_PLAN_TTL_S", default_value_t = DEFAULT_MAX_PLAN_TTL_S,
        value_parser = clap::value_parser!(u64).range(1..=i64::MAX as u64))]
    pub max_plan_ttl_s: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            max_plots: DEFAULT_MAX_PLOTS,
            max_batch: DEFAULT_MAX_BATCH,
            max_p: DEFAULT_MAX_P,
            max_slack: DEFAULT_MAX_SLACK,
            max_candidates: DEFAULT_MAX_CANDIDATES,
            default_candidates: DEFAULT_PLAN_CANDIDATES,
            max_plan_time_ms: DEFAULT_MAX_PLAN_TIME_MS,
            default_plan_time_ms: DEFAULT_PLAN_TIME_MS,
            request_timeout_ms: DEFAULT_REQUEST_TIMEOUT_MS,
            max_page: DEFAULT_MAX_PAGE,
            cache_bytes: DEFAULT_CACHE_BYTES,
            max_concurrent_heavy: None,
            heavy_queue_timeout_ms: DEFAULT_HEAVY_QUEUE_TIMEOUT_MS,
            header_read_timeout_ms: DEFAULT_HEADER_READ_TIMEOUT_MS,
            idle_timeout_ms: DEFAULT_IDLE_TIMEOUT_MS,
            max_connections: DEFAULT_MAX_CONNECTIONS,
            shutdown_timeout_ms: DEFAULT_SHUTDOWN_TIMEOUT_MS,
            max_cells: DEFAULT_MAX_CELLS,
            max_distance: DEFAULT_MAX_DISTANCE,
            max_fit_observations: DEFAULT_MAX_FIT_OBSERVATIONS,
            max_request_bytes: DEFAULT_MAX_REQUEST_BYTES,
            max_plan_ttl_s: DEFAULT_MAX_PLAN_TTL_S,
        }
    }
}

/// `--max-cells`: 1 to [`crate::field::MAX_CELLS`].
fn parse_max_cells(s: &str) -> Result<usize, String> {
    let v: usize = s.parse().map_err(|e| format!("{e}"))?;
    if (1..=crate::field::MAX_CELLS).contains(&v) {
        Ok(v)
    } else {
        Err(format!("must be 1 to {}", crate::field::MAX_CELLS))
    }
}

impl Limits {
    /// `--request-timeout-ms` as a duration.
    pub fn request_timeout(&self) -> Duration {
        Duration::from_millis(self.request_timeout_ms)
    }

    /// Heavy requests allowed at once: `--max-concurrent-heavy`, else the number of cores.
    pub fn heavy_permits(&self) -> usize {
        self.max_concurrent_heavy.unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
        })
    }

    /// `--heavy-queue-timeout-ms` as a duration.
    pub fn heavy_queue_timeout(&self) -> Duration {
        Duration::from_millis(self.heavy_queue_timeout_ms)
    }

    /// `--header-read-timeout-ms` as a duration.
    pub fn header_read_timeout(&self) -> Duration {
        Duration::from_millis(self.header_read_timeout_ms)
    }

    /// `--idle-timeout-ms` as a duration.
    pub fn idle_timeout(&self) -> Duration {
        Duration::from_millis(self.idle_timeout_ms)
    }

    /// `--shutdown-timeout-ms` as a duration.
    pub fn shutdown_timeout(&self) -> Duration {
        Duration::from_millis(self.shutdown_timeout_ms)
    }

    /// Refuses settings the server cannot run with (zero permits, zero connections, ...).
    pub fn check(&self) -> Result<(), String> {
        if self.max_concurrent_heavy == Some(0) {
            return Err("--max-concurrent-heavy must be at least 1".into());
        }
        if !(1..=MAX_MAX_CONNECTIONS).contains(&self.max_connections) {
            return Err(format!(
                "--max-connections must be between 1 and {MAX_MAX_CONNECTIONS}, got {}",
                self.max_connections
            ));
        }
        for (flag, ms) in [
            ("--header-read-timeout-ms", self.header_read_timeout_ms),
            ("--idle-timeout-ms", self.idle_timeout_ms),
        ] {
            if ms == 0 {
                return Err(format!("{flag} must be at least 1"));
            }
        }
        Ok(())
    }
}

/// How log lines are written to stderr.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line (for log collectors).
    Json,
}

/// `phenoplan serve`.
#[derive(Args, Clone, Debug)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "PHENOPLAN_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// SQLite path (`phenoplan.db`, `sqlite://...`) or `postgres://...` URL.
    #[arg(long, env = "DATABASE_URL", default_value = "phenoplan.db")]
    pub database: String,
    /// Bearer token every /v1 route requires (unset: no authentication).
    #[arg(long, env = "PHENOPLAN_AUTH_TOKEN", hide_env_values = true)]
    pub auth_token: Option<String>,
    /// Allow listening on a non-loopback address without --auth-token.
    #[arg(long, env = "PHENOPLAN_ALLOW_UNAUTHENTICATED")]
    pub allow_unauthenticated: bool,
    /// What one request may ask for.
    #[command(flatten)]
    pub limits: Limits,
}

impl ServeArgs {
    /// The token, with an empty string meaning "none" (so `PHENOPLAN_AUTH_TOKEN=` disables auth).
    pub fn token(&self) -> Option<&str> {
        self.auth_token.as_deref().filter(|t| !t.is_empty())
    }

    /// Refuses a configuration that would expose an unauthenticated API beyond this machine.
    pub fn check_exposure(&self) -> Result<(), String> {
        if self.token().is_none() && !self.listen.ip().is_loopback() && !self.allow_unauthenticated
        {
            return Err(format!(
                "refusing to listen on {} without authentication: set --auth-token / PHENOPLAN_AUTH_TOKEN, \
                 or pass --allow-unauthenticated on a trusted network",
                self.listen
            ));
        }
        self.limits.check()?;
        if self.limits.request_timeout_ms <= self.limits.max_plan_time_ms {
            return Err(format!(
                "--request-timeout-ms ({}) must exceed --max-plan-time-ms ({}) so a plan can finish",
                self.limits.request_timeout_ms, self.limits.max_plan_time_ms
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    #[test]
    fn defaults_match_limits_default() {
        let cli = Cli::try_parse_from(["x"]).unwrap();
        assert_eq!(cli.serve.limits, Limits::default());
        assert_eq!(cli.serve.listen.to_string(), "127.0.0.1:8080");
        assert_eq!(cli.serve.database, "phenoplan.db");
        assert!(Limits::default().max_slack >= 15);
        assert!(Limits::default().max_candidates >= 1_000_000);
        assert!(Limits::default().max_plan_time_ms >= 10_000);
    }

    #[test]
    fn public_listen_needs_token_or_explicit_opt_out() {
        let open = Cli::try_parse_from(["x", "--listen", "0.0.0.0:8080"])
            .unwrap()
            .serve;
        assert!(open.check_exposure().unwrap_err().contains("--auth-token"));
        let token =
            Cli::try_parse_from(["x", "--listen", "0.0.0.0:8080", "--auth-token", "s3cret"])
                .unwrap()
                .serve;
        assert!(token.check_exposure().is_ok());
        let opted =
            Cli::try_parse_from(["x", "--listen", "0.0.0.0:8080", "--allow-unauthenticated"])
                .unwrap()
                .serve;
        assert!(opted.check_exposure().is_ok());
        let local = Cli::try_parse_from(["x"]).unwrap().serve;
        assert!(local.check_exposure().is_ok());
    }
}
