//! A node run as a task of this process: started once it is ready, stopped with its report.

use anyhow::{Context, Result};
use std::future::Future;
use std::pin::Pin;
use tokio::sync::oneshot;

/// What an embedded node waits on to stop.
pub type Shutdown = Pin<Box<dyn Future<Output = ()> + Send>>;

/// A node running as a task of this process.
pub struct Embedded<R> {
    what: &'static str,
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<R>>,
}

impl<R: Send + 'static> Embedded<R> {
    /// Spawns `node(ready, shutdown)` and waits until it says it is ready (`what` names it in
    /// errors).
    ///
    /// # Errors
    /// The node failed before it was ready (its error).
    pub async fn start<F, Fut>(what: &'static str, node: F) -> Result<Embedded<R>>
    where
        F: FnOnce(oneshot::Sender<()>, Shutdown) -> Fut,
        Fut: Future<Output = Result<R>> + Send + 'static,
    {
        let (ready_tx, ready_rx) = oneshot::channel();
        let (stop, stop_rx) = oneshot::channel::<()>();
        let shutdown: Shutdown = Box::pin(async {
            let _ = stop_rx.await;
        });
        let task = tokio::spawn(node(ready_tx, shutdown));
        if ready_rx.await.is_err() {
            return Err(task
                .await
                .with_context(|| format!("{what} failed"))?
                .err()
                .unwrap_or_else(|| anyhow::anyhow!("{what} did not start")));
        }
        Ok(Embedded { what, stop, task })
    }

    /// Stops the node (it handles what it has queued first) and returns its report.
    ///
    /// # Errors
    /// The node failed.
    pub async fn stop(self) -> Result<R> {
        let _ = self.stop.send(());
        self.task
            .await
            .with_context(|| format!("{} failed", self.what))?
    }
}
