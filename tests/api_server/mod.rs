//! The HTTP API of an in-process pipeline, served on a real socket on 127.0.0.1:0 (the OS picks
//! the port, so tests never collide), with a graceful stop.

#![allow(dead_code, clippy::unwrap_used)]

use std::net::SocketAddr;
use std::time::Duration;

use dispwatch::api::{self, ApiState};
use tokio::net::TcpListener;
use tokio::sync::oneshot;

/// `api::serve` of one [`ApiState`] on its own task.
pub struct ApiServer {
    /// Where it listens.
    pub addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

impl ApiServer {
    /// Binds 127.0.0.1:0 and serves `state` until [`ApiServer::stop`].
    pub async fn start(state: ApiState) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(api::serve(listener, state, async move {
            let _ = rx.await;
        }));
        Self {
            addr,
            stop: Some(tx),
            task,
        }
    }

    /// `http://<addr>`.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Tells the server to stop (WebSocket streams are closed with 1001) without waiting;
    /// [`ApiServer::stop`] then waits for it.
    pub fn begin_stop(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
    }

    /// Stops accepting, lets open requests finish and waits for the server task (panics when
    /// it does not end within `patience` or ended with an error).
    pub async fn stop(mut self, patience: Duration) {
        self.begin_stop();
        match tokio::time::timeout(patience, &mut self.task).await {
            Ok(r) => r.unwrap().unwrap(),
            Err(_) => panic!("the API server did not stop within {patience:?}"),
        }
    }
}
