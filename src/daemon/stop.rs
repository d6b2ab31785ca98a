//! One stop signal for every task of the daemon (the shape of mini-redis's `shutdown.rs`:
//! a value every task holds and selects on, set once, seen by all).

use tokio::sync::watch;

/// Sets the stop once; every [`StopToken`] made from it sees it.
#[derive(Debug)]
pub struct Stopper {
    tx: watch::Sender<bool>,
}

/// What a task holds to learn that the daemon stops: `select!` on [`StopToken::stopped`].
#[derive(Clone, Debug)]
pub struct StopToken {
    rx: watch::Receiver<bool>,
}

impl Default for Stopper {
    fn default() -> Self {
        Self::new()
    }
}

impl Stopper {
    /// Not stopped yet.
    pub fn new() -> Self {
        Self {
            tx: watch::channel(false).0,
        }
    }

    /// A token for one more task.
    pub fn token(&self) -> StopToken {
        StopToken {
            rx: self.tx.subscribe(),
        }
    }

    /// Stops every task holding a token (idempotent).
    pub fn stop(&self) {
        self.tx.send_replace(true);
    }

    /// Whether [`Stopper::stop`] was called.
    pub fn is_stopped(&self) -> bool {
        *self.tx.borrow()
    }
}

impl StopToken {
    /// Whether the daemon is stopping.
    pub fn is_stopped(&self) -> bool {
        *self.rx.borrow()
    }

    /// Resolves once the daemon stops (at once if it already has, and also if the
    /// [`Stopper`] was dropped: nobody could stop the task any more).
    pub async fn stopped(&self) {
        let mut rx = self.rx.clone();
        let _ = rx.wait_for(|s| *s).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn every_token_sees_the_one_stop() {
        let s = Stopper::new();
        let (a, b) = (s.token(), s.token());
        assert!(!a.is_stopped());
        let waiter = tokio::spawn(async move { b.stopped().await });
        s.stop();
        waiter.await.unwrap();
        assert!(a.is_stopped() && s.is_stopped());
        // A token taken after the stop resolves at once.
        s.token().stopped().await;
    }
}
