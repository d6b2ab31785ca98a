//! The live vibration analysis: the pipeline's sample stream in, every target's spectrum and
//! modes out, every `[vibration] update_s`, on its own thread.
//!
//! ```text
//! pipeline stream --(dispwatch-modal thread: blocking_recv)--> per-target ring of the last
//!     window_s (ok samples; suspect/lost/missing are holes) --every update_s of source time-->
//!     vibration::resample + analyze per target, shared_modes across them
//!     --> watch (latest update) + broadcast (every update: WebSocket, MQTT, store, alarms)
//! ```
//!
//! The tracker never waits for it: the thread is one more subscriber of the broadcast
//! stream; when it falls behind, the stream's `Lagged` notice is counted and the missed
//! frames are holes in the rings (the grid leaves them out, it never fills them). Time is the
//! source clock (`source_time_s`), so a `pace = "fast"` replay is analysed exactly like the
//! same frames from a camera; `updated_wall_ms` is the wall clock of the last frame analysed.
//!
//! Files: [`ring`] (one target's bounded window), [`view`] (the JSON of modes, shared modes
//! and the WebSocket message).

pub mod ring;
pub mod view;

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::sync::{broadcast, watch};

use crate::pipeline::{Handle, SampleBatch, StreamItem};
use crate::track::Status;
use crate::vibration::settings::VibrationSection;
use crate::vibration::{self, Grid, Observation, SharedMode, TargetSpectrum};
use ring::TargetRing;

/// Updates the broadcast holds for a slow reader before it lags.
pub const UPDATES_CAPACITY: usize = 64;

/// What can go wrong starting the analysis.
#[derive(Debug, thiserror::Error)]
pub enum ModalError {
    #[error("cannot start the vibration analysis thread: {0}")]
    Thread(String),
}

/// Whether a target has a spectrum yet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModalState {
    /// Fewer than `window_s` of samples so far, or no analysable record (see the note).
    WarmingUp,
    /// The spectrum of the latest window.
    Ready,
}

impl ModalState {
    /// `ready` or `warming_up`.
    pub fn name(self) -> &'static str {
        match self {
            ModalState::WarmingUp => "warming_up",
            ModalState::Ready => "ready",
        }
    }
}

/// One target's result of one update.
#[derive(Clone, Debug, PartialEq)]
pub struct TargetModal {
    /// Target index (config order).
    pub target: usize,
    /// Target name.
    pub name: Arc<str>,
    /// `mm` with `[scale]`, else `px`: the unit of amplitudes (PSD: unit^2/Hz).
    pub unit: &'static str,
    pub state: ModalState,
    /// Wall clock of the last frame analysed, ms since the Unix epoch; `None` while warming
    /// up.
    pub updated_wall_ms: Option<i64>,
    /// The spectrum and modes, when ready.
    pub spectrum: Option<Arc<TargetSpectrum>>,
    /// Why the target is still warming up (e.g. no Welch segment free of holes).
    pub note: Option<String>,
    /// Samples in the window / usable (`ok`) among them.
    pub samples: usize,
    pub usable_samples: usize,
}

/// One update of every target.
#[derive(Clone, Debug, PartialEq)]
pub struct ModalUpdate {
    /// Counts updates from 0.
    pub seq: u64,
    /// Source time of the last frame analysed, s.
    pub source_time_s: f64,
    /// Wall clock of the last frame analysed, ms since the Unix epoch.
    pub wall_time_ms: i64,
    /// Configured window, s.
    pub window_s: f64,
    /// Sample rate of the grids, Hz (0 before the rate is known).
    pub rate_hz: f64,
    /// Every target, in config order.
    pub targets: Vec<TargetModal>,
    /// Modes two or more ready targets share.
    pub shared: Vec<SharedMode>,
    /// Names of the targets `shared[..].shape[i].target` indexes.
    pub shared_names: Vec<String>,
    /// Time the whole update took (every target's analysis and the shared modes), s.
    pub compute_s: f64,
}

impl ModalUpdate {
    /// The target named `name`.
    pub fn target(&self, name: &str) -> Option<&TargetModal> {
        self.targets.iter().find(|t| &*t.name == name)
    }
}

#[derive(Default)]
struct Stats {
    updates: AtomicU64,
    lagged_batches: AtomicU64,
    last_compute_ns: AtomicU64,
    max_compute_ns: AtomicU64,
}

/// Counters of the analysis (for `/metrics`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ModalStats {
    pub updates: u64,
    /// Stream batches the analysis missed (they became holes).
    pub lagged_batches: u64,
    /// Time of the last update, s.
    pub last_compute_s: f64,
    /// Longest update so far, s.
    pub max_compute_s: f64,
}

/// The running analysis.
#[derive(Clone)]
pub struct ModalHandle {
    latest: watch::Receiver<Option<Arc<ModalUpdate>>>,
    /// Taken (`None`) when the thread ends, so every subscriber then sees the end.
    updates: Arc<Mutex<Option<broadcast::Sender<Arc<ModalUpdate>>>>>,
    section: Arc<VibrationSection>,
    targets: Arc<Vec<String>>,
    stats: Arc<Stats>,
    thread: Arc<Mutex<Option<JoinHandle<()>>>>,
}

impl ModalHandle {
    /// Starts the analysis over `pipeline`'s stream (subscribed now, so it sees every batch
    /// from here on). It ends by itself when the stream ends (the pipeline stopped).
    pub fn start(section: &VibrationSection, pipeline: &Handle) -> Result<Self, ModalError> {
        let settings = pipeline.settings();
        let unit = if settings.scale.factors().is_some() {
            "mm"
        } else {
            "px"
        };
        let names: Vec<String> = pipeline.targets();
        let (latest_tx, latest) = watch::channel(None);
        let (updates, _) = broadcast::channel(UPDATES_CAPACITY);
        let handle = Self {
            latest,
            updates: Arc::new(Mutex::new(Some(updates.clone()))),
            section: Arc::new(section.clone()),
            targets: Arc::new(names.clone()),
            stats: Arc::new(Stats::default()),
            thread: Arc::new(Mutex::new(None)),
        };
        let mut runner = Runner {
            section: section.clone(),
            unit,
            names: names.iter().map(|n| Arc::<str>::from(n.as_str())).collect(),
            rings: vec![TargetRing::default(); names.len()],
            last_update_s: None,
            seq: 0,
            latest: latest_tx,
            updates,
            stats: handle.stats.clone(),
        };
        let mut sub = pipeline.subscribe();
        let senders = handle.updates.clone();
        let join = std::thread::Builder::new()
            .name("dispwatch-modal".into())
            .spawn(move || {
                while let Some(item) = sub.blocking_recv() {
                    match item {
                        StreamItem::Batch(b) => runner.push(&b),
                        StreamItem::Lagged(n) => {
                            runner.stats.lagged_batches.fetch_add(n, Relaxed);
                        }
                    }
                }
                senders.lock().unwrap_or_else(|p| p.into_inner()).take();
            })
            .map_err(|e| ModalError::Thread(e.to_string()))?;
        *handle.thread.lock().unwrap_or_else(|p| p.into_inner()) = Some(join);
        tracing::info!(
            window_s = section.window_s,
            update_s = section.update_s,
            "vibration analysis on"
        );
        Ok(handle)
    }

    /// The latest update (`None` before the first).
    pub fn latest(&self) -> Option<Arc<ModalUpdate>> {
        self.latest.borrow().clone()
    }

    /// A receiver of the latest update.
    pub fn watch(&self) -> watch::Receiver<Option<Arc<ModalUpdate>>> {
        self.latest.clone()
    }

    /// Every update from now on; a slow receiver gets `Lagged` and goes on. Ends (`Closed`)
    /// once the analysis has stopped.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<ModalUpdate>> {
        match self
            .updates
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
        {
            Some(tx) => tx.subscribe(),
            None => broadcast::channel(1).1,
        }
    }

    /// The `[vibration]` section in effect.
    pub fn section(&self) -> &VibrationSection {
        &self.section
    }

    /// Target names, config order.
    pub fn targets(&self) -> &[String] {
        &self.targets
    }

    /// Counters.
    pub fn stats(&self) -> ModalStats {
        let s = |ns: u64| ns as f64 * 1e-9;
        ModalStats {
            updates: self.stats.updates.load(Relaxed),
            lagged_batches: self.stats.lagged_batches.load(Relaxed),
            last_compute_s: s(self.stats.last_compute_ns.load(Relaxed)),
            max_compute_s: s(self.stats.max_compute_ns.load(Relaxed)),
        }
    }

    /// Waits up to `deadline` for the thread (it ends once the pipeline's stream has);
    /// true when it ended.
    pub fn join_blocking(&self, deadline: Duration) -> bool {
        let Some(j) = self.thread.lock().unwrap_or_else(|p| p.into_inner()).take() else {
            return true;
        };
        let end = Instant::now() + deadline;
        while !j.is_finished() {
            if Instant::now() >= end {
                *self.thread.lock().unwrap_or_else(|p| p.into_inner()) = Some(j);
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        j.join().is_ok()
    }
}

/// The analysis thread's state.
struct Runner {
    section: VibrationSection,
    unit: &'static str,
    names: Vec<Arc<str>>,
    rings: Vec<TargetRing>,
    last_update_s: Option<f64>,
    seq: u64,
    latest: watch::Sender<Option<Arc<ModalUpdate>>>,
    updates: broadcast::Sender<Arc<ModalUpdate>>,
    stats: Arc<Stats>,
}

impl Runner {
    fn push(&mut self, b: &SampleBatch) {
        let t = b.source_time_s;
        if !t.is_finite() {
            return;
        }
        let mm = self.unit == "mm";
        for s in &b.samples {
            let Some(ring) = self.rings.get_mut(s.target) else {
                continue;
            };
            let (dx, dy) = if mm {
                (s.dx_mm.unwrap_or(f64::NAN), s.dy_mm.unwrap_or(f64::NAN))
            } else {
                (s.dx_px, s.dy_px)
            };
            ring.push(
                Observation {
                    time_s: t,
                    dx,
                    dy,
                    // Suspect and lost samples never enter a spectrum (nor the alarms built
                    // on it): they are holes.
                    usable: s.status == Status::Ok && dx.is_finite() && dy.is_finite(),
                },
                self.section.window_s,
            );
        }
        match self.last_update_s {
            // Time went back (the rings started over): so does the update clock.
            Some(last) if t < last => self.last_update_s = Some(t),
            Some(last) if t - last + 1e-9 < self.section.update_s => {}
            _ => {
                self.last_update_s = Some(t);
                self.update(t, b.wall_time_ms);
            }
        }
    }

    fn update(&mut self, source_time_s: f64, wall_time_ms: i64) {
        let t0 = Instant::now();
        let rate = self.rings.iter().find_map(|r| r.rate_hz()).unwrap_or(0.0);
        let window_s = self.section.window_s;
        let mut grids: Vec<Option<Grid>> = Vec::with_capacity(self.rings.len());
        let mut targets = Vec::with_capacity(self.rings.len());
        for (i, ring) in self.rings.iter_mut().enumerate() {
            let (samples, usable_samples) = (ring.len(), ring.usable());
            // A window is full when its span reaches window_s within one sample step.
            let full = rate > 0.0 && ring.span_s() + 1.5 / rate >= window_s;
            let (result, note) = if !full {
                (None, None)
            } else {
                let params = self.section.analysis_params(rate);
                match vibration::resample(ring.as_slice(), rate, params.max_bridge_samples)
                    .and_then(|g| vibration::analyze(&g, &params).map(|s| (g, s)))
                {
                    Ok(gs) => (Some(gs), None),
                    Err(e) => (None, Some(e.to_string())),
                }
            };
            let (grid, spectrum) = match result {
                Some((g, s)) => (Some(g), Some(Arc::new(s))),
                None => (None, None),
            };
            grids.push(grid);
            targets.push(TargetModal {
                target: i,
                name: self.names[i].clone(),
                unit: self.unit,
                state: if spectrum.is_some() {
                    ModalState::Ready
                } else {
                    ModalState::WarmingUp
                },
                updated_wall_ms: spectrum.as_ref().map(|_| wall_time_ms),
                spectrum,
                note,
                samples,
                usable_samples,
            });
        }
        let (shared, shared_names) = self.shared(&grids, &targets, rate);
        let compute = t0.elapsed();
        let update = Arc::new(ModalUpdate {
            seq: self.seq,
            source_time_s,
            wall_time_ms,
            window_s,
            rate_hz: rate,
            targets,
            shared,
            shared_names,
            compute_s: compute.as_secs_f64(),
        });
        self.seq += 1;
        let ns = compute.as_nanos().min(u64::MAX as u128) as u64;
        self.stats.last_compute_ns.store(ns, Relaxed);
        self.stats.max_compute_ns.fetch_max(ns, Relaxed);
        self.stats.updates.fetch_add(1, Relaxed);
        self.latest.send_replace(Some(update.clone()));
        // No receiver is fine.
        let _ = self.updates.send(update);
    }

    /// Shared modes of the ready targets, on their common stretch of grid.
    fn shared(
        &self,
        grids: &[Option<Grid>],
        targets: &[TargetModal],
        rate: f64,
    ) -> (Vec<SharedMode>, Vec<String>) {
        let ready: Vec<(usize, &Grid, &TargetSpectrum)> = grids
            .iter()
            .zip(targets)
            .filter_map(|(g, t)| Some((t.target, g.as_ref()?, t.spectrum.as_deref()?)))
            .collect();
        if ready.len() < 2 || rate <= 0.0 {
            return (Vec::new(), Vec::new());
        }
        let start = ready.iter().map(|r| r.1.start_s).fold(f64::MIN, f64::max);
        let end = ready
            .iter()
            .map(|r| r.1.start_s + r.1.len() as f64 / rate)
            .fold(f64::MAX, f64::min);
        let len = ((end - start) * rate).floor();
        if len.is_nan() || len < 16.0 {
            return (Vec::new(), Vec::new());
        }
        let len = len as usize;
        let mut common = Vec::with_capacity(ready.len());
        for (_, g, _) in &ready {
            let off = ((start - g.start_s) * rate).round();
            // Grids of different targets come from the same frames: their points line up
            // unless one's first usable sample is off the others' grid (then no shapes).
            if (start - g.start_s - off / rate).abs() > 0.25 / rate {
                return (Vec::new(), Vec::new());
            }
            let off = off as usize;
            if off + len > g.len() {
                return (Vec::new(), Vec::new());
            }
            common.push(Grid {
                rate_hz: g.rate_hz,
                start_s: start,
                dx: g.dx[off..off + len].to_vec(),
                dy: g.dy[off..off + len].to_vec(),
                valid: g.valid[off..off + len].to_vec(),
                bridged: 0,
            });
        }
        let refs: Vec<&Grid> = common.iter().collect();
        let spectra: Vec<TargetSpectrum> = ready.iter().map(|r| r.2.clone()).collect();
        let params = self.section.analysis_params(rate);
        match vibration::shared_modes(&refs, &spectra, &params.welch) {
            Ok(m) => (
                m,
                ready.iter().map(|r| self.names[r.0].to_string()).collect(),
            ),
            Err(e) => {
                tracing::debug!(error = %e, "no shared modes this update");
                (Vec::new(), Vec::new())
            }
        }
    }
}
