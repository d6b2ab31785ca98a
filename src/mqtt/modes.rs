//! Vibration mode updates to the broker: after each `[vibration]` update, one retained message
//! per target on `<prefix>/<unit>/<target>/modes`, the WebSocket's `{"type":"modes",...}`
//! object. They go through the same bounded queue as the samples (drop-oldest, counted), so a
//! slow broker never holds the analysis back.

use super::queue::Outbound;
use super::{qos, Kind, MqttOutput};
use crate::modal::ModalHandle;

impl MqttOutput {
    /// Publishes `modal`'s updates from now on, until the output stops or the analysis ends.
    pub fn follow_modes(&self, modal: &ModalHandle) {
        let mut rx = modal.subscribe();
        let mut stop = self.stop.subscribe();
        let queue = self.queue.clone();
        let topics = self.topics.clone();
        let q = qos(self.section.qos_samples);
        let task = tokio::spawn(async move {
            use tokio::sync::broadcast::error::RecvError;
            loop {
                let u = tokio::select! {
                    r = rx.recv() => match r {
                        Ok(u) => u,
                        Err(RecvError::Lagged(n)) => {
                            tracing::debug!(missed = n, "MQTT skipped vibration updates");
                            continue;
                        }
                        Err(RecvError::Closed) => break,
                    },
                    r = stop.changed() => {
                        if r.is_err() || *stop.borrow() {
                            break;
                        }
                        continue;
                    }
                };
                for m in crate::modal::view::messages(&u) {
                    let Ok(payload) = serde_json::to_vec(&m) else {
                        continue;
                    };
                    queue.push(Outbound {
                        topic: topics.modes(m.target),
                        payload,
                        qos: q,
                        retain: true,
                        kind: Kind::Modes,
                    });
                }
            }
        });
        self.tasks
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(task);
    }
}
