//! The in-process server the server benchmarks measure (`benches/server.rs`,
//! `benches/large_server.rs`): the library's own serving loop on a temp SQLite file and
//! 127.0.0.1:0, as `phenoplan serve` runs it, stopped by [`BenchServer::stop`] instead of a
//! signal.

use phenoplan::http::{AppState, Limits};

/// A running server and what it needs to stop cleanly.
pub struct BenchServer {
    /// `http://127.0.0.1:<port>`.
    pub base: String,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
    _dir: tempfile::TempDir,
}

impl BenchServer {
    /// Serves a fresh SQLite database (file `db_name` in a temp dir) with the default limits.
    pub async fn start(db_name: &str) -> BenchServer {
        let dir = tempfile::tempdir().expect("temp dir");
        let db = dir.path().join(db_name);
        let store = phenoplan::store::open(db.to_str().unwrap())
            .await
            .expect("open SQLite");
        let state = AppState::new(store, Limits::default(), None);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(phenoplan::http::run(listener, state, async {
            let _ = stopped.await;
        }));
        BenchServer {
            base,
            stop,
            task,
            _dir: dir,
        }
    }

    /// Stops the server and waits for its graceful shutdown.
    pub async fn stop(self) {
        let _ = self.stop.send(());
        self.task
            .await
            .expect("server task")
            .expect("the server shuts down");
    }
}
