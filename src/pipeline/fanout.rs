//! Fan-out of samples: `watch` for the latest sample of each target, `broadcast` for the
//! stream. A subscriber that falls behind is told how many batches it missed and the loss is
//! counted; its stream never ends silently.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use tokio::sync::{broadcast, watch};

use super::sample::{Sample, SampleBatch};
use crate::track::Frame;

/// The last frame the tracker finished, for snapshots (an `Arc` clone per frame, no copy).
#[derive(Clone, Debug)]
pub struct LatestFrame {
    pub frame_index: u64,
    pub frame: Arc<Frame>,
}

struct Slot {
    name: Arc<str>,
    tx: watch::Sender<Option<Sample>>,
}

/// Shared by the worker (publisher) and the handles (subscribers).
pub(crate) struct Fanout {
    slots: RwLock<Vec<Slot>>,
    latest: watch::Sender<Option<Arc<SampleBatch>>>,
    frame: watch::Sender<Option<LatestFrame>>,
    stream: Mutex<Option<broadcast::Sender<Arc<SampleBatch>>>>,
    capacity: usize,
    lagged: Arc<AtomicU64>,
}

impl Fanout {
    pub(crate) fn new(names: &[Arc<str>], capacity: usize) -> Self {
        let (stream, _) = broadcast::channel(capacity.max(1));
        let f = Self {
            slots: RwLock::new(Vec::new()),
            latest: watch::channel(None).0,
            frame: watch::channel(None).0,
            stream: Mutex::new(Some(stream)),
            capacity: capacity.max(1),
            lagged: Arc::new(AtomicU64::new(0)),
        };
        f.set_targets(names);
        f
    }

    /// Keeps the watch of every name that stays (its receivers stay valid), adds new ones and
    /// closes the ones that went.
    pub(crate) fn set_targets(&self, names: &[Arc<str>]) {
        let mut slots = self.slots.write().unwrap_or_else(|p| p.into_inner());
        let mut old: Vec<Slot> = std::mem::take(&mut *slots);
        for n in names {
            match old.iter().position(|s| &s.name == n) {
                Some(i) => slots.push(old.swap_remove(i)),
                None => slots.push(Slot {
                    name: n.clone(),
                    tx: watch::channel(None).0,
                }),
            }
        }
    }

    pub(crate) fn publish(&self, batch: Arc<SampleBatch>) {
        {
            let slots = self.slots.read().unwrap_or_else(|p| p.into_inner());
            for s in &batch.samples {
                // By index, confirmed by name: a batch tracked just before a reload must not
                // land in the slot of a renamed target.
                if let Some(slot) = slots.get(s.target).filter(|slot| slot.name == s.name) {
                    slot.tx.send_replace(Some(s.clone()));
                }
            }
        }
        self.latest.send_replace(Some(batch.clone()));
        if let Some(tx) = self
            .stream
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
        {
            // No receiver is fine: nobody listens yet.
            let _ = tx.send(batch);
        }
    }

    pub(crate) fn publish_frame(&self, frame: LatestFrame) {
        self.frame.send_replace(Some(frame));
    }

    pub(crate) fn latest_frame(&self) -> watch::Receiver<Option<LatestFrame>> {
        self.frame.subscribe()
    }

    /// Ends every stream (subscribers see the end after the batches already sent).
    pub(crate) fn close(&self) {
        self.stream.lock().unwrap_or_else(|p| p.into_inner()).take();
    }

    pub(crate) fn watch_target(&self, name: &str) -> Option<watch::Receiver<Option<Sample>>> {
        let slots = self.slots.read().unwrap_or_else(|p| p.into_inner());
        slots
            .iter()
            .find(|s| &*s.name == name)
            .map(|s| s.tx.subscribe())
    }

    pub(crate) fn watch_index(&self, i: usize) -> Option<watch::Receiver<Option<Sample>>> {
        let slots = self.slots.read().unwrap_or_else(|p| p.into_inner());
        slots.get(i).map(|s| s.tx.subscribe())
    }

    pub(crate) fn latest(&self) -> watch::Receiver<Option<Arc<SampleBatch>>> {
        self.latest.subscribe()
    }

    pub(crate) fn subscribe(&self) -> Subscriber {
        let rx = match self
            .stream
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
        {
            Some(tx) => tx.subscribe(),
            // Closed already: a receiver whose sender is gone ends at once.
            None => broadcast::channel(1).1,
        };
        Subscriber {
            rx,
            lagged: self.lagged.clone(),
        }
    }

    pub(crate) fn lagged(&self) -> u64 {
        self.lagged.load(Ordering::Relaxed)
    }

    pub(crate) fn capacity(&self) -> usize {
        self.capacity
    }
}

/// What a subscriber receives.
#[derive(Clone, Debug)]
pub enum StreamItem {
    Batch(Arc<SampleBatch>),
    /// This many batches were overwritten before this subscriber read them (counted in
    /// [`super::Counters::lagged`]); the stream goes on with the oldest batch still kept.
    Lagged(u64),
}

/// A stream of sample batches.
pub struct Subscriber {
    rx: broadcast::Receiver<Arc<SampleBatch>>,
    lagged: Arc<AtomicU64>,
}

impl Subscriber {
    /// The next batch or lag notice; `None` once the pipeline has stopped and the stream is
    /// drained.
    pub async fn recv(&mut self) -> Option<StreamItem> {
        match self.rx.recv().await {
            Ok(b) => Some(StreamItem::Batch(b)),
            Err(broadcast::error::RecvError::Lagged(n)) => {
                self.lagged.fetch_add(n, Ordering::Relaxed);
                Some(StreamItem::Lagged(n))
            }
            Err(broadcast::error::RecvError::Closed) => None,
        }
    }

    /// As [`Subscriber::recv`], for plain threads (never call it on an async worker).
    pub fn blocking_recv(&mut self) -> Option<StreamItem> {
        match self.rx.blocking_recv() {
            Ok(b) => Some(StreamItem::Batch(b)),
            Err(broadcast::error::RecvError::Lagged(n)) => {
                self.lagged.fetch_add(n, Ordering::Relaxed);
                Some(StreamItem::Lagged(n))
            }
            Err(broadcast::error::RecvError::Closed) => None,
        }
    }

    /// The next item if one is ready now; `Err(())` when the stream has ended.
    #[allow(clippy::result_unit_err)]
    pub fn try_recv(&mut self) -> Result<Option<StreamItem>, ()> {
        match self.rx.try_recv() {
            Ok(b) => Ok(Some(StreamItem::Batch(b))),
            Err(broadcast::error::TryRecvError::Lagged(n)) => {
                self.lagged.fetch_add(n, Ordering::Relaxed);
                Ok(Some(StreamItem::Lagged(n)))
            }
            Err(broadcast::error::TryRecvError::Empty) => Ok(None),
            Err(broadcast::error::TryRecvError::Closed) => Err(()),
        }
    }
}
