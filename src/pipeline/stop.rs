//! A stop flag plain threads can sleep on: every wait in the capture and tracker threads ends
//! as soon as it is raised.

use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

#[derive(Clone, Default)]
pub(crate) struct StopSignal(Arc<(Mutex<bool>, Condvar)>);

impl StopSignal {
    pub(crate) fn stop(&self) {
        *self.0 .0.lock().unwrap_or_else(|p| p.into_inner()) = true;
        self.0 .1.notify_all();
    }

    pub(crate) fn is_stopped(&self) -> bool {
        *self.0 .0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Sleeps until `deadline` or the stop; true when stopped.
    pub(crate) fn wait_until(&self, deadline: Instant) -> bool {
        let mut g = self.0 .0.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if *g {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            g = self
                .0
                 .1
                .wait_timeout(g, deadline - now)
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }

    /// Sleeps `d` or until the stop; true when stopped.
    pub(crate) fn wait(&self, d: Duration) -> bool {
        self.wait_until(Instant::now() + d)
    }
}
