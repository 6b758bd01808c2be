//! Serving HTTP/1.1 connections with the defences `axum::serve` lacks: a connection limit, a
//! header-read timeout, an idle keep-alive timeout, and a graceful drain.
//!
//! The accept loop hands each connection to hyper's HTTP/1 connection builder in its own task.
//! A semaphore bounds the open connections (`--max-connections`); one more is answered a static
//! 503 problem+json with `Retry-After` and closed at once. Each connection's bytes and requests
//! are watched: with no request in flight, a connection must deliver a complete request head
//! within `--header-read-timeout-ms` of opening (or of the head's first byte), and a kept-alive
//! connection with no traffic is closed after `--idle-timeout-ms`. A connection is never cut
//! while a request is in flight (the request timeout bounds that). At shutdown every
//! connection is told to finish its current request and close, and [`Server::drained_within`]
//! waits for them.

use std::future::Future;
use std::io;
use std::pin::{Pin, pin};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::Router;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Notify, Semaphore, watch};
use tower::ServiceExt;

use super::config::Limits;
use super::error::ApiError;
use super::metrics::Metrics;

/// "No head is being read" in [`Activity::head_since`].
const IDLE: u64 = u64::MAX;

/// What one connection is doing, shared by its socket wrapper, its requests and its watcher.
#[derive(Debug)]
struct Activity {
    origin: Instant,
    in_flight: AtomicUsize,
    /// Milliseconds after `origin` of the last byte moved or request finished.
    last_activity: AtomicU64,
    /// Milliseconds after `origin` when the request head now being read began, or [`IDLE`].
    head_since: AtomicU64,
    /// Woken when a request finishes (the watcher recomputes its deadline).
    finished: Notify,
}

impl Activity {
    fn new() -> Self {
        Self {
            origin: Instant::now(),
            in_flight: AtomicUsize::new(0),
            last_activity: AtomicU64::new(0),
            // A fresh connection is waiting for its first head.
            head_since: AtomicU64::new(0),
            finished: Notify::new(),
        }
    }

    fn now_ms(&self) -> u64 {
        self.origin.elapsed().as_millis() as u64
    }

    fn at(&self, ms: u64) -> Instant {
        self.origin + Duration::from_millis(ms)
    }

    fn on_read(&self) {
        let now = self.now_ms();
        self.last_activity.store(now, Ordering::Relaxed);
        if self.in_flight.load(Ordering::Relaxed) == 0 {
            let _ =
                self.head_since
                    .compare_exchange(IDLE, now, Ordering::Relaxed, Ordering::Relaxed);
        }
    }

    fn on_write(&self) {
        self.last_activity.store(self.now_ms(), Ordering::Relaxed);
    }

    fn begin(self: &Arc<Self>) -> RequestGuard {
        self.in_flight.fetch_add(1, Ordering::Relaxed);
        self.head_since.store(IDLE, Ordering::Relaxed);
        RequestGuard(self.clone())
    }

    /// When the connection should be closed if nothing changes (`None` while a request runs).
    fn deadline(&self, header_read: Duration, idle: Duration) -> Option<Instant> {
        if self.in_flight.load(Ordering::Relaxed) > 0 {
            return None;
        }
        match self.head_since.load(Ordering::Relaxed) {
            IDLE => Some(self.at(self.last_activity.load(Ordering::Relaxed)) + idle),
            since => Some(self.at(since) + header_read),
        }
    }
}

/// Marks a request in flight on its connection until dropped.
struct RequestGuard(Arc<Activity>);

impl Drop for RequestGuard {
    fn drop(&mut self) {
        self.0
            .last_activity
            .store(self.0.now_ms(), Ordering::Relaxed);
        self.0.in_flight.fetch_sub(1, Ordering::Relaxed);
        self.0.finished.notify_one();
    }
}

/// A TCP stream that reports its traffic to its connection's [`Activity`].
struct Watched {
    stream: TcpStream,
    activity: Arc<Activity>,
}

impl AsyncRead for Watched {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let polled = Pin::new(&mut self.stream).poll_read(cx, buf);
        if matches!(polled, Poll::Ready(Ok(()))) && buf.filled().len() > before {
            self.activity.on_read();
        }
        polled
    }
}

impl AsyncWrite for Watched {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<io::Result<usize>> {
        let polled = Pin::new(&mut self.stream).poll_write(cx, data);
        if matches!(polled, Poll::Ready(Ok(n)) if n > 0) {
            self.activity.on_write();
        }
        polled
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let polled = Pin::new(&mut self.stream).poll_write_vectored(cx, bufs);
        if matches!(polled, Poll::Ready(Ok(n)) if n > 0) {
            self.activity.on_write();
        }
        polled
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}

/// The connection side of the server: limits, timeouts, and the drain at shutdown.
pub struct Server {
    connections: Arc<Semaphore>,
    max_connections: usize,
    header_read: Duration,
    idle: Duration,
    metrics: Arc<Metrics>,
    /// Sent `true` when the server starts shutting down.
    stopping: watch::Sender<bool>,
    /// The raw answer to a connection over the limit.
    refusal: Vec<u8>,
}

impl Server {
    pub fn new(limits: &Limits, metrics: Arc<Metrics>) -> Self {
        let max_connections = limits.max_connections.max(1);
        Self {
            connections: Arc::new(Semaphore::new(max_connections)),
            max_connections,
            header_read: limits.header_read_timeout(),
            idle: limits.idle_timeout(),
            metrics,
            stopping: watch::channel(false).0,
            refusal: refusal(max_connections),
        }
    }

    /// Accepts connections on `listener` and serves `app` on them until `shutdown` completes;
    /// then tells every connection to finish its current request and close, and returns.
    pub async fn accept_until(
        &self,
        listener: TcpListener,
        app: Router,
        shutdown: impl Future<Output = ()>,
    ) {
        let mut shutdown = pin!(shutdown);
        loop {
            let accepted = tokio::select! {
                () = &mut shutdown => break,
                accepted = listener.accept() => accepted,
            };
            match accepted {
                Ok((stream, _peer)) => self.admit(stream, &app),
                Err(e) if is_per_connection(&e) => {}
                Err(e) => {
                    // Out of file descriptors or similar: back off instead of spinning.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        }
        drop(listener);
        let _ = self.stopping.send(true);
    }

    /// Waits at most `timeout` for every connection to close; true if they all did.
    pub async fn drained_within(&self, timeout: Duration) -> bool {
        let all = u32::try_from(self.max_connections).unwrap_or(u32::MAX);
        match tokio::time::timeout(timeout, self.connections.acquire_many(all)).await {
            Ok(Ok(permits)) => {
                // Keep them: no connection is served after the drain.
                permits.forget();
                true
            }
            Ok(Err(_)) => true,
            Err(_) => false,
        }
    }

    /// Connections open now.
    pub fn open_connections(&self) -> usize {
        self.max_connections
            .saturating_sub(self.connections.available_permits())
    }

    fn admit(&self, stream: TcpStream, app: &Router) {
        let Ok(permit) = self.connections.clone().try_acquire_owned() else {
            self.metrics.record_connection_refused();
            refuse(stream, &self.refusal);
            return;
        };
        self.metrics.record_connection_opened();
        let _ = stream.set_nodelay(true);
        let activity = Arc::new(Activity::new());
        let io = TokioIo::new(Watched {
            stream,
            activity: activity.clone(),
        });
        let service = {
            let activity = activity.clone();
            let app = app.clone();
            hyper::service::service_fn(move |request: hyper::Request<hyper::body::Incoming>| {
                let guard = activity.begin();
                let app = app.clone();
                async move {
                    let response = app.oneshot(request.map(axum::body::Body::new)).await;
                    drop(guard);
                    response
                }
            })
        };
        let mut builder = http1::Builder::new();
        builder
            .timer(TokioTimer::new())
            .keep_alive(true)
            // hyper's own timer runs from the end of one response to the next head: a
            // backstop behind the watcher below, which separates idle from slow heads.
            .header_read_timeout(self.header_read + self.idle);
        let (header_read, idle) = (self.header_read, self.idle);
        let mut stopping = self.stopping.subscribe();
        let metrics = self.metrics.clone();
        tokio::spawn(async move {
            let _permit = permit;
            let mut conn = pin!(builder.serve_connection(io, service));
            let mut draining = *stopping.borrow();
            if draining {
                conn.as_mut().graceful_shutdown();
            }
            loop {
                let deadline = activity.deadline(header_read, idle);
                let expired = async {
                    match deadline {
                        Some(at) => tokio::time::sleep_until(at.into()).await,
                        None => std::future::pending().await,
                    }
                };
                tokio::select! {
                    result = conn.as_mut() => {
                        if let Err(e) = result {
                            tracing::debug!(error = %e, "connection ended with an error");
                        }
                        break;
                    }
                    () = activity.finished.notified() => {}
                    () = expired => {
                        let now = activity.deadline(header_read, idle);
                        if now.is_some_and(|at| at <= Instant::now()) {
                            metrics.record_connection_timed_out();
                            tracing::debug!("closing a connection: header-read or idle timeout");
                            break;
                        }
                    }
                    changed = stopping.changed(), if !draining => {
                        draining = true;
                        if changed.is_ok() {
                            conn.as_mut().graceful_shutdown();
                        }
                    }
                }
            }
            metrics.record_connection_closed();
        });
    }
}

/// Accept errors that concern only the one connection (the listener is fine).
fn is_per_connection(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::Interrupted
    )
}

/// The 503 problem+json sent, in one write, to a connection over the limit.
fn refusal(max_connections: usize) -> Vec<u8> {
    let problem = ApiError::new(
        axum::http::StatusCode::SERVICE_UNAVAILABLE,
        "too-many-connections",
        "Too many connections",
        format!(
            "the server already has {max_connections} open connections (see --max-connections); \
             retry later"
        ),
    )
    .problem();
    let body = serde_json::to_string(&problem).unwrap_or_else(|_| "{}".to_string());
    format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/problem+json\r\n\
         retry-after: 1\r\nconnection: close\r\ncontent-length: {}\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// Answers `stream` with `refusal` without waiting for anything, then closes it.
fn refuse(stream: TcpStream, refusal: &[u8]) {
    // Read what the client already sent (so closing does not reset the connection before the
    // answer arrives), write the answer into the empty send buffer, close.
    let mut scratch = [0u8; 4096];
    let _ = stream.try_read(&mut scratch);
    let _ = stream.try_write(refusal);
    drop(stream);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_follow_heads_requests_and_idleness() {
        let (head, idle) = (Duration::from_millis(500), Duration::from_millis(2000));
        let activity = Arc::new(Activity::new());
        // A fresh connection must send its head within the header-read timeout.
        let fresh = activity.deadline(head, idle).unwrap();
        assert_eq!(fresh, activity.at(0) + head);
        // No deadline while a request runs.
        let guard = activity.begin();
        assert_eq!(activity.deadline(head, idle), None);
        drop(guard);
        // After the answer the connection is idle: the idle timeout from the last activity.
        let after = activity.deadline(head, idle).unwrap();
        let last = activity.at(activity.last_activity.load(Ordering::Relaxed));
        assert_eq!(after, last + idle);
        // The first byte of the next head starts the header-read timeout; more bytes do not
        // move it.
        activity.on_read();
        let since = activity.head_since.load(Ordering::Relaxed);
        assert_ne!(since, IDLE);
        activity.on_read();
        assert_eq!(activity.head_since.load(Ordering::Relaxed), since);
        assert_eq!(
            activity.deadline(head, idle),
            Some(activity.at(since) + head)
        );
    }

    #[test]
    fn the_refusal_is_a_complete_problem_response() {
        let text = String::from_utf8(refusal(7)).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 503 "));
        assert!(head.contains(&format!("content-length: {}", body.len())));
        let problem: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(
            problem["type"],
            "urn:phenoplan:problem:too-many-connections"
        );
        assert_eq!(problem["status"], 503);
    }
}
